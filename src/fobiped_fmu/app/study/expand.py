"""A study's runs, resolved on the client: cases x grid x random samples -> one :class:`RunSpec` each.

Every run is resolved in the order base scenario -> study ``[set]`` -> case -> grid -> random
values; its ``key`` hashes the run's full resolved scenario with the reference flag, so a study
that changes a value, the base scenario or ``[set]`` gets new keys for exactly the runs it changed
(what ``resume`` relies on). A run whose scenario is invalid keeps its reason in ``error``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from typing import Any

from fobiped_fmu.errors import ScenarioError, StudyError
from fobiped_fmu.scenario.file import load_scenario, overridden

from fobiped_fmu.app.study.format import Study


@dataclass
class RunSpec:
    """One run of a study: its parameter values (for the table), overrides and resolved scenario."""

    index: int
    params: dict
    base: Any
    overrides: dict
    key: str = ""
    scenario: Any = None       # the resolved Scenario, None when invalid
    error: str = ""            # why the scenario is invalid


def load_base(study: Study, spec):
    """The base Scenario named by a study (a scenario name, NAME:VARIANT, a path relative to the
    study file, or a table)."""
    if isinstance(spec, dict):
        return load_scenario(spec)
    p = study.base_dir / spec
    return load_scenario(p if p.suffix == ".toml" and p.exists() else spec)


def run_key(sc_raw: dict, reference: bool) -> str:
    """The hash of a run: its resolved scenario (as a dict) and whether it runs the reference loop."""
    text = json.dumps({"scenario": sc_raw, "reference": reference}, sort_keys=True, default=repr,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def random_samples(study: Study) -> list[dict]:
    """The ``[random]`` samples, {key: value} each: numpy's PCG64 with the study's seed (the same on
    every machine), uniform keys first, then the choice keys, one sample after the other."""
    if not study.random:
        return [{}]
    import numpy as np

    rng = np.random.default_rng(study.random.get("seed", 0))
    uni, cho = study.random.get("uniform", {}), study.random.get("choice", {})
    samples = []
    for _ in range(study.random["samples"]):
        s = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in uni.items()}
        for k, values in cho.items():
            s[k] = values[int(rng.integers(len(values)))]
        samples.append(s)
    return samples


def expand(study: Study) -> list[RunSpec]:
    """Every run of the study, resolved: cases x grid x random samples (in that nesting order)."""
    case_axes = list(study.cases.items())
    case_combos = list(itertools.product(*[list(levels.items()) for _, levels in case_axes])) or [()]
    grid_keys = list(study.grid)
    grid_combos = list(itertools.product(*[study.grid[k] for k in grid_keys])) or [()]
    samples = random_samples(study)
    bases: dict[str, Any] = {}
    runs: list[RunSpec] = []
    for combo in case_combos:
        base_spec = study.scenario
        case_ov: dict = {}
        params: dict = {}
        for (axis, _), (level, ov) in zip(case_axes, combo):
            params[axis] = level
            for k, v in ov.items():
                if k == "scenario":
                    base_spec = v
                else:
                    case_ov[k] = v
        bkey = json.dumps(base_spec, sort_keys=True)
        if bkey not in bases:
            try:
                bases[bkey] = load_base(study, base_spec)
            except ScenarioError as exc:
                raise StudyError(f"scenario: {base_spec!r}: {exc}") from None
        base = bases[bkey]
        for gvals in grid_combos:
            for s in samples:
                p = dict(params)
                ov = dict(study.set)
                ov.update(case_ov)
                for k, v in zip(grid_keys, gvals):
                    p[k] = v
                    ov[k] = v
                for k, v in s.items():
                    p[k] = v
                    ov[k] = v
                if base.experiment == "fopid_sweep" and isinstance(ov.get("sweep.alpha"), (int, float)):
                    ov["sweep.alpha"] = [ov["sweep.alpha"]]   # one alpha per run
                runs.append(_resolved(RunSpec(index=len(runs), params=p, base=base_spec, overrides=ov), base,
                                      study.reference))
    return runs


def _resolved(r: RunSpec, base, reference: bool) -> RunSpec:
    """r with its scenario and key, or its error and the key of what it asked for."""
    try:
        r.scenario = load_scenario(base, r.overrides)
        r.key = run_key(r.scenario.raw, reference)
    except ScenarioError as exc:
        r.error = f"ScenarioError: {' '.join(str(exc).split())}"
        try:
            r.key = run_key(overridden(base.raw, r.overrides), reference)
        except ScenarioError:
            r.key = run_key({"base": base.raw, "overrides": r.overrides}, reference)
    return r
