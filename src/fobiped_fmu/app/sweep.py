"""Parameter studies on Dask: a study file -> many ordinary :func:`fobiped_fmu.run` calls -> one table.

    import fobiped_fmu
    table = fobiped_fmu.sweep("two_link_robustness", out_dir="results/sweep/two_link_robustness")
    table.rows[0]["rmse_1"], table.column("fallen")

``sweep(study, client=None, out_dir=None, workers=None, scheduler=None, resume=False,
keep_runs=False, fmu_dir=None, echo=None, plots=True) -> SweepTable``

* ``study``: a name in :func:`studies_dir` (``studies/`` or ``$FOBIPED_STUDIES``), a path to a TOML
  file, or a dict in the same format (docs/sweep.md has every key and unit).
* where the runs go: ``client`` (a ``distributed.Client`` the caller owns), else ``scheduler``
  (``"tcp://host:8786"``, a running cluster), else a ``LocalCluster`` of ``workers`` worker
  *processes* (default: the machine's cores), one thread each: an FMU is loaded per process,
  never by two threads of one process. The LocalCluster's scheduler runs with
  ``distributed.scheduler.allowed-failures = 0``, so a run that kills its worker (a segfault in
  an FMU, SIGKILL, out of memory) becomes a ``killed`` row at once instead of being retried on
  the next worker; the nanny restarts the worker and the study goes on. An external scheduler
  keeps its own setting (start it with ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=0``); the
  sweep warns when it is larger. The client keeps at most one run per worker thread in flight
  (and submits the next as one finishes), so a worker never holds a queued run that its death
  would take down with the running one (measured: without this, the scheduler sent two runs to
  one worker and both became ``killed``).
* every run is resolved on the client (base scenario -> study ``[set]`` -> case -> grid -> random
  values); a run whose scenario is invalid is a row with status ``invalid`` and its reason, never
  sent. The FMUs the runs need are built once on the client before anything is sent (workers on
  other machines need them built there: ``fobiped build``).
* in a worker: FMUs missing or stale there are built first under a machine-wide lock (one worker
  process builds, the others wait and find them fresh), then the ordinary ``fobiped_fmu.run`` (or ``reference.run_fopid_sweep`` for a
  ``fopid_sweep`` scenario: one alpha per run). Status: ``ok``; ``fallen`` (the robot fell);
  ``nan`` (a non-finite value in the results); ``error`` (the run raised: the exception's type
  and message); ``invalid``; ``killed`` (the worker process died during the run).
* ``DIR/sweep.csv`` gets one row per run as it finishes (appended and flushed): ``run``, ``key``
  (a hash of the run's full resolved scenario, reference flag included), the parameter columns
  (case axes, grid keys, random keys, in the study's order), ``scenario``, ``robot``, ``status``,
  ``error``, the metrics (``rmse_<i>`` rad, ``est_err_<i>`` N m, ``chat_rms_dtau_<i>`` N m per
  sample and ``chat_hf_<i>`` fraction when the run's summary has ``chattering``, ``peak_tau_<i>``
  N m, ``n_impacts``, ``fallen``, ``stop_time`` s), ``wall_time_s`` (the whole run in the worker),
  ``sim_time_s`` (its stepping loop) and ``worker``. Empty cell = not available.
* ``resume=True`` keeps the rows of ``DIR/sweep.csv`` whose key is one of this study's runs
  (except ``killed`` rows, which may be transient: they run again), drops the others and runs only
  the missing ones; a changed study therefore recomputes exactly its changed runs.
* ``keep_runs=True`` writes each run's own results folder to ``DIR/runs/<run>_<key>/``
  (results.csv, summary.json, plots; on the worker's filesystem).
* at the end: the study's ``[[plot]]`` figures (``DIR/<kind>_<y>_vs_<x>.png``, matplotlib Agg)
  and ``DIR/summary.md`` (status counts, the plotted means as tables, and for each line plot the
  largest x up to which every run of a curve stayed ``ok``).

Test hook (tests only): with ``FOBIPED_SWEEP_TEST_KILL="KEY=VALUE"`` in a worker's environment, a
run whose overrides set KEY to VALUE (as written by ``str``) kills its own worker process with
SIGKILL before running.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import sys
import time
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.scenario.file import check_keys
from fobiped_fmu.resources import named_file, studies_dir  # $FOBIPED_STUDIES, else the shipped studies (re-exported)

STUDY_KEYS = ("name", "description", "scenario", "reference", "set", "grid", "cases", "random", "metrics",
              "plot")
RANDOM_KEYS = ("samples", "seed", "uniform", "choice")
METRIC_GROUPS = ("rmse", "estimator_error", "chattering", "peak_tau", "impacts", "fallen")
PLOT_KINDS = ("line", "heatmap", "bar", "scatter")
PLOT_KEYS = {"line": ("kind", "x", "y", "by", "logy", "title"),
             "heatmap": ("kind", "x", "y", "value", "by", "title"),
             "bar": ("kind", "y", "by", "title"),
             "scatter": ("kind", "x", "y", "by", "title")}
FOPID_METRICS = ("settling_time", "undershoot", "steady_error", "final_error")
STATUSES = ("ok", "fallen", "nan", "error", "invalid", "killed")
META_COLUMNS = ("run", "key", "scenario", "robot", "status", "error")
TAIL_COLUMNS = ("wall_time_s", "sim_time_s", "worker")
TEST_KILL_ENV = "FOBIPED_SWEEP_TEST_KILL"


class StudyError(ScenarioError):
    """A study file or dict is malformed (names the key and the bad value)."""


def list_studies() -> list[str]:
    """Names (file stems) of the study files in :func:`studies_dir`."""
    d = studies_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


# ----------------------------------------------------------------------------------------- study
@dataclass
class Study:
    """A validated study (see docs/sweep.md)."""

    name: str
    description: str
    scenario: str | dict | None
    reference: bool
    set: dict
    grid: dict
    cases: dict
    random: dict
    metrics: tuple
    plots: list
    source: str | None = None

    @property
    def base_dir(self) -> Path:
        return Path(self.source).parent if self.source else Path.cwd()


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


def _serr(where: str, msg: str) -> StudyError:
    return StudyError(f"{where}: {msg}")


def _check_keys(where: str, table: dict, valid) -> None:
    check_keys(where, table, valid, StudyError)


def _check_override_name(where: str, key: str) -> None:
    """A grid/random/set key must be a scenario override name ("section.key" or a top-level key)."""
    from fobiped_fmu.scenario.file import SECTIONS, TOP_KEYS
    parts = str(key).split(".")
    if len(parts) == 1:
        if key not in TOP_KEYS or key in SECTIONS or key in ("name", "variants"):
            raise _serr(where, f"{key!r} is not a scenario override: use '<section>.<key>' (sections: "
                               f"{', '.join(SECTIONS)}) or a top-level key "
                               f"({', '.join(k for k in TOP_KEYS if k not in SECTIONS and k not in ('name', 'variants'))})")
    elif len(parts) != 2 or parts[0] not in SECTIONS:
        raise _serr(where, f"{key!r} is not a scenario override: expected '<section>.<key>' with a "
                           f"section in {', '.join(SECTIONS)}")


def _nonempty_list(where: str, v) -> list:
    if not isinstance(v, list) or not v:
        raise _serr(where, f"expected a non-empty list of values, got {v!r}")
    return v


def _study_from_dict(d: dict, source: str | None = None) -> Study:
    if not isinstance(d, dict):
        raise StudyError(f"a study must be a table/dict, got {type(d).__name__}")
    _check_keys("study", d, STUDY_KEYS)
    name = d.get("name")
    if not isinstance(name, str) or not name:
        raise _serr("name", f"a non-empty string is required, got {name!r}")
    desc = d.get("description", "")
    if not isinstance(desc, str):
        raise _serr("description", f"expected a string, got {desc!r}")
    scen = d.get("scenario")
    if scen is not None and not isinstance(scen, (str, dict)):
        raise _serr("scenario", f"expected a scenario name, a path or a table, got {scen!r}")
    ref = d.get("reference", False)
    if not isinstance(ref, bool):
        raise _serr("reference", f"expected true/false, got {ref!r}")
    sets = d.get("set", {})
    if not isinstance(sets, dict):
        raise _serr("set", f"expected a table of overrides, got {sets!r}")
    for k in sets:
        _check_override_name(f"set.{k}", k)
    grid = d.get("grid", {})
    if not isinstance(grid, dict):
        raise _serr("grid", f"expected a table KEY = [values], got {grid!r}")
    for k, v in grid.items():
        _check_override_name(f"grid.{k}", k)
        _nonempty_list(f"grid.{k}", v)
    cases = d.get("cases", {})
    if not isinstance(cases, dict):
        raise _serr("cases", f"expected tables [cases.AXIS] of LEVEL = {{overrides}}, got {cases!r}")
    for axis, levels in cases.items():
        if not isinstance(levels, dict) or not levels:
            raise _serr(f"cases.{axis}", f"expected a non-empty table LEVEL = {{overrides}}, got {levels!r}")
        for lvl, ov in levels.items():
            if not isinstance(ov, dict):
                raise _serr(f"cases.{axis}.{lvl}", f"expected a table of overrides, got {ov!r}")
            for k in ov:
                if k == "scenario":
                    if not isinstance(ov[k], (str, dict)):
                        raise _serr(f"cases.{axis}.{lvl}.scenario", f"expected a name, a path or a table, got {ov[k]!r}")
                    continue
                _check_override_name(f"cases.{axis}.{lvl}.{k}", k)
    rnd = d.get("random", {})
    if not isinstance(rnd, dict):
        raise _serr("random", f"expected a table, got {rnd!r}")
    _check_keys("random", rnd, RANDOM_KEYS)
    if rnd:
        samples = rnd.get("samples")
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise _serr("random.samples", f"expected an integer >= 1, got {samples!r}")
        seed = rnd.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise _serr("random.seed", f"expected an integer >= 0, got {seed!r}")
        for k, v in rnd.get("uniform", {}).items():
            _check_override_name(f"random.uniform.{k}", k)
            if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                                and math.isfinite(x) for x in v) and v[1] >= v[0]):
                raise _serr(f"random.uniform.{k}", f"expected [low, high] with low <= high, got {v!r}")
        for k, v in rnd.get("choice", {}).items():
            _check_override_name(f"random.choice.{k}", k)
            _nonempty_list(f"random.choice.{k}", v)
        if not rnd.get("uniform") and not rnd.get("choice"):
            raise _serr("random", "needs [random.uniform] and/or [random.choice] keys to sample")
    axes = list(cases) + list(grid) + list(rnd.get("uniform", {})) + list(rnd.get("choice", {}))
    dup = {a for a in axes if axes.count(a) > 1}
    if dup:
        raise _serr("study", f"{', '.join(sorted(dup))} given as more than one axis (cases, grid, random)")
    clash = [a for a in axes if a in META_COLUMNS + TAIL_COLUMNS]
    if clash:
        raise _serr("study", f"axis name(s) {', '.join(clash)} clash with the table's own columns")
    metrics = d.get("metrics", list(METRIC_GROUPS))
    if not isinstance(metrics, list) or any(m not in METRIC_GROUPS for m in metrics):
        raise _serr("metrics", f"expected a list out of {METRIC_GROUPS}, got {metrics!r}")
    plots = d.get("plot", [])
    if not isinstance(plots, list):
        raise _serr("plot", f"expected an array of tables [[plot]], got {plots!r}")
    for i, p in enumerate(plots):
        where = f"plot[{i}]"
        if not isinstance(p, dict):
            raise _serr(where, f"expected a table, got {p!r}")
        kind = p.get("kind")
        if kind not in PLOT_KINDS:
            raise _serr(f"{where}.kind", f"{kind!r} is not one of {PLOT_KINDS}")
        _check_keys(where, p, PLOT_KEYS[kind])
        need = {"line": ("x", "y"), "heatmap": ("x", "y", "value"), "bar": ("y", "by"), "scatter": ("x", "y")}[kind]
        for k in need:
            if not isinstance(p.get(k), str) or not p.get(k):
                raise _serr(f"{where}.{k}", f"a column name is required, got {p.get(k)!r}")
    if scen is None:
        for axis, levels in cases.items():
            if all("scenario" in ov for ov in levels.values()):
                break
        else:
            raise _serr("scenario", "a base scenario is required (or every level of one [cases] axis names one)")
    return Study(name=name, description=desc, scenario=scen, reference=ref, set=dict(sets), grid=dict(grid),
                 cases={a: dict(l) for a, l in cases.items()}, random=dict(rnd), metrics=tuple(metrics),
                 plots=[dict(p) for p in plots], source=source)


def load_study(spec) -> Study:
    """A Study from a path, a name in :func:`studies_dir`, a dict or a Study."""
    if isinstance(spec, Study):
        return spec
    if isinstance(spec, dict):
        return _study_from_dict(spec)
    text = os.fspath(spec)
    path = named_file(text, studies_dir(), list_studies, "study", StudyError)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path.name}: invalid TOML: {exc}") from None
    try:
        return _study_from_dict(data, str(path.resolve()))
    except StudyError as exc:
        raise StudyError(f"{path.name}: {exc}") from None


def _load_base(study: Study, spec):
    """The base Scenario named by a study (a scenario name, NAME:VARIANT, a path relative to the
    study file, or a table)."""
    from fobiped_fmu.scenario.file import load_scenario
    if isinstance(spec, dict):
        return load_scenario(spec)
    p = study.base_dir / spec
    return load_scenario(p if p.suffix == ".toml" and p.exists() else spec)


def _hash(sc_raw: dict, reference: bool) -> str:
    text = json.dumps({"scenario": sc_raw, "reference": reference}, sort_keys=True, default=repr,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def expand(study: Study) -> list[RunSpec]:
    """Every run of the study, resolved: cases x grid x random samples (in that nesting order).

    Random values are drawn from numpy's PCG64 with the study's seed (the same on every machine)."""
    import numpy as np
    from fobiped_fmu.scenario.file import overridden, load_scenario

    case_axes = list(study.cases.items())
    case_combos = list(itertools.product(*[list(levels.items()) for _, levels in case_axes])) or [()]
    grid_keys = list(study.grid)
    grid_combos = list(itertools.product(*[study.grid[k] for k in grid_keys])) or [()]
    samples: list[dict] = [{}]
    if study.random:
        rng = np.random.default_rng(study.random.get("seed", 0))
        uni, cho = study.random.get("uniform", {}), study.random.get("choice", {})
        samples = []
        for _ in range(study.random["samples"]):
            s = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in uni.items()}
            for k, values in cho.items():
                s[k] = values[int(rng.integers(len(values)))]
            samples.append(s)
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
                bases[bkey] = _load_base(study, base_spec)
            except ScenarioError as exc:
                raise _serr("scenario", f"{base_spec!r}: {exc}") from None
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
                r = RunSpec(index=len(runs), params=p, base=base_spec, overrides=ov)
                try:
                    r.scenario = load_scenario(base, ov)
                    r.key = _hash(r.scenario.raw, study.reference)
                except ScenarioError as exc:
                    r.error = f"ScenarioError: {' '.join(str(exc).split())}"
                    try:
                        r.key = _hash(overridden(base.raw, ov), study.reference)
                    except ScenarioError:
                        r.key = _hash({"base": base.raw, "overrides": ov}, study.reference)
                runs.append(r)
    return runs


# ----------------------------------------------------------------------------------------- columns
def _channels(runs: list[RunSpec]) -> int:
    from fobiped_fmu.blocks.robots import DESCRIPTIONS
    m = 0
    for r in runs:
        sc = r.scenario
        if sc is not None and sc.experiment == "closed_loop":
            from fobiped_fmu.blocks.robots import get_robot
            m = max(m, get_robot(sc.robot).m) if sc.robot in DESCRIPTIONS else m
    return m


def table_columns(study: Study, runs: list[RunSpec]) -> list[str]:
    """The CSV header of a study: meta, parameters, metrics, tail (see the module docstring)."""
    params: list[str] = []
    for r in runs:
        for k in r.params:
            if k not in params:
                params.append(k)
    cols = ["run", "key", *params, "scenario", "robot", "status", "error"]
    m = _channels(runs)
    groups = set(study.metrics)
    if m:
        if "rmse" in groups:
            cols += [f"rmse_{i}" for i in range(1, m + 1)]
        if "estimator_error" in groups:
            cols += [f"est_err_{i}" for i in range(1, m + 1)]
        if "chattering" in groups:
            cols += [f"chat_rms_dtau_{i}" for i in range(1, m + 1)] + [f"chat_hf_{i}" for i in range(1, m + 1)]
        if "peak_tau" in groups:
            cols += [f"peak_tau_{i}" for i in range(1, m + 1)]
        if "impacts" in groups:
            cols.append("n_impacts")
        if "fallen" in groups:
            cols += ["fallen", "stop_time"]
    if any(r.scenario is not None and r.scenario.experiment == "fopid_sweep" for r in runs):
        cols += [c for c in FOPID_METRICS if c not in cols]
    return cols + list(TAIL_COLUMNS)


def _metrics_from_summary(s: dict) -> dict:
    """Table cells from a run's summary (api.run's result.summary)."""
    out: dict = {}
    for name, col in (("rmse", "rmse"), ("estimator_error_rms", "est_err"), ("peak_tau", "peak_tau")):
        for ch, v in (s.get(name) or {}).items():
            out[f"{col}_{ch}"] = v
    chat = s.get("chattering") or {}
    for ch, v in (chat.get("rms_dtau") or {}).items():
        out[f"chat_rms_dtau_{ch}"] = v
    for ch, v in (chat.get("hf_fraction") or {}).items():
        out[f"chat_hf_{ch}"] = v
    out["n_impacts"] = s.get("n_impacts")
    out["fallen"] = bool(s.get("fallen", False))
    out["stop_time"] = s.get("stop_time")
    out["sim_time_s"] = s.get("wall_time_s")
    return out


# ----------------------------------------------------------------------------------------- worker
def _worker_name() -> str:
    try:
        from distributed import get_worker
        return str(get_worker().address)
    except Exception:  # noqa: BLE001 - not inside a dask worker (direct call)
        import socket
        return f"{socket.gethostname()}:{os.getpid()}"


# A worker process spawned by a process that has run FMUs inherits its sys.path (multiprocessing's
# spawn passes it on), with the FMUs' extracted resources/ folders in front: each holds a bundled
# copy of fobiped_fmu, which the worker would then import instead of the installed package
# (measured: sys.path gains one <tmp>/fmuN/resources entry per FMU of a run; in the full test suite
# a worker imported the copy of an FMU an earlier test had extracted and failed on its fmus/ path).
# This preload runs first in every LocalCluster worker: it drops FMU resources/ folders and every
# entry that holds another fobiped_fmu than the client's.
_CLEAN_SYS_PATH = """
import os, sys
KEEP = {keep!r}
def _bad(p):
    q = os.path.normpath(p or os.getcwd())
    if os.path.basename(q) == "resources" and (not os.path.isdir(q) or os.path.isfile(
            os.path.join(os.path.dirname(q), "modelDescription.xml"))):
        return True
    return os.path.isdir(os.path.join(q, "fobiped_fmu")) and os.path.realpath(q) != KEEP
sys.path[:] = [p for p in sys.path if not _bad(p)]
"""


def _clean_sys_path_preload() -> str:
    return _CLEAN_SYS_PATH.format(keep=os.path.realpath(str(Path(__file__).resolve().parents[2])))


def _drop_stale_fmu_paths() -> None:
    """Remove the resources/ folders of FMUs that no longer exist from sys.path (every run of an
    FMU adds some; a long-lived worker would collect thousands)."""
    sys.path[:] = [p for p in sys.path if not (os.path.basename(os.path.normpath(p)) == "resources"
                                               and not os.path.isdir(p))]


def _test_kill_hook(overrides: dict) -> None:
    spec = os.environ.get(TEST_KILL_ENV)
    if not spec or "=" not in spec:
        return
    key, value = spec.split("=", 1)
    if key in overrides and str(overrides[key]) == value:
        import signal
        os.kill(os.getpid(), signal.SIGKILL)


def run_one(task: dict) -> dict:
    """Run one study run (in a worker): ``task`` = {"scenario", "overrides", "reference", "out_dir",
    "fmu_dir"}; returns the row's result cells (status, error, metrics, wall time, worker).
    Never raises for a failing run: the exception becomes ``status = "error"`` with its message."""
    t0 = time.perf_counter()
    _drop_stale_fmu_paths()
    cells: dict = {"worker": _worker_name()}
    _test_kill_hook(task.get("overrides", {}))
    sc = task["scenario"]
    try:
        if sc.experiment == "fopid_sweep":
            from fobiped_fmu.loop.reference import run_fopid_sweep
            out = run_fopid_sweep(sc)
            if len(out["rows"]) != 1:
                raise ScenarioError(f"a fopid_sweep run takes one alpha (sweep.alpha = {sc.sweep['alpha']!r}); "
                                    "put the alphas on a study axis")
            row = out["rows"][0]
            cells.update({k: row[k] for k in FOPID_METRICS})
            finite = all(math.isfinite(float(v)) for v in out["traces"][row["alpha"]])
            cells["status"], cells["error"] = ("ok", "") if finite else ("nan", "non-finite error trace")
        else:
            from fobiped_fmu.app.api import run
            if not task.get("reference"):   # FMUs missing/stale on this machine: one process builds
                _ensure_fmus_locked(_fmus_of(sc), task.get("fmu_dir"))
            res = run(sc, reference=bool(task.get("reference")), out_dir=task.get("out_dir"),
                      fmu_dir=task.get("fmu_dir"))
            s = res.summary
            cells.update(_metrics_from_summary(s))
            if not s.get("finite", True):
                cells["status"], cells["error"] = "nan", "non-finite values in the results"
            elif s.get("fallen"):
                st = s.get("stop_time")
                why = s.get("fall_reason") or ""
                cells["status"] = "fallen"
                cells["error"] = ("fell" + (f" at t = {st:g} s" if isinstance(st, (int, float)) else "")
                                  + (f" ({why})" if why else ""))
            else:
                cells["status"], cells["error"] = "ok", ""
    except Exception as exc:  # noqa: BLE001 - every failure of a run is a row, the study goes on
        cells["status"] = "error"
        cells["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500]
    cells["wall_time_s"] = time.perf_counter() - t0
    return cells


# ----------------------------------------------------------------------------------------- table
def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else repr(v))
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return str(v)


def _parse(text: str):
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


@dataclass
class SweepTable:
    """The study's table: ``rows`` (dicts, typed values; None = empty cell), ``columns``, and the
    files written (``csv``, ``summary``, ``plots``)."""

    study: str
    columns: list
    rows: list
    params: list = field(default_factory=list)   # the parameter (axis) columns
    csv: Path | None = None
    summary: Path | None = None
    plots: list = field(default_factory=list)

    def column(self, name: str):
        import numpy as np
        vals = [r.get(name) for r in self.rows]
        if all(v is None or isinstance(v, (int, float)) for v in vals):
            return np.array([math.nan if v is None else float(v) for v in vals])
        return np.array(vals, dtype=object)

    def counts(self) -> dict:
        out = {s: 0 for s in STATUSES}
        for r in self.rows:
            out[r.get("status") or "error"] = out.get(r.get("status") or "error", 0) + 1
        return out

    def __len__(self) -> int:
        return len(self.rows)


def read_table(path: str | Path) -> tuple[list[str], list[dict]]:
    """(columns, rows) of a sweep.csv, values typed (numbers, true/false, None for empty cells)."""
    with Path(path).open(newline="") as fh:
        rd = csv.reader(fh)
        header = next(rd, None)
        if not header:
            return [], []
        # a line cut short (the process stopped while writing it) is not a finished row
        rows = [{h: _parse(v) for h, v in zip(header, line)} for line in rd if len(line) == len(header)]
    return header, rows


class _Writer:
    """sweep.csv written row by row (append + flush), the header once."""

    def __init__(self, path: Path, columns: list[str], keep_rows: list[dict]):
        self.path, self.columns = path, columns
        tmp = path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(columns)
            for r in keep_rows:
                w.writerow([_cell(r.get(c)) for c in columns])
        os.replace(tmp, path)
        self.fh = path.open("a", newline="")
        self.w = csv.writer(self.fh)

    def write(self, row: dict) -> None:
        self.w.writerow([_cell(row.get(c)) for c in self.columns])
        self.fh.flush()

    def close(self) -> None:
        self.fh.close()


# ----------------------------------------------------------------------------------------- driver
def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


def _fmus_of(sc) -> list[str]:
    """The FMU names a closed-loop scenario runs on (as api.run builds them)."""
    from fobiped_fmu.loop.fmu_system import fmu_names
    nm = fmu_names(sc)
    if sc.plant_form == "me":
        from fobiped_fmu.fmi.fmi3 import me_fmu_for
        nm["plant"] = me_fmu_for(sc.robot)
    return list(nm.values())


def _ensure_fmus_locked(names: list[str], fmu_dir, echo=None) -> None:
    """api.ensure_fmus under an exclusive lock (a file in the temporary folder, one per FMU folder):
    worker processes of one machine never build into the same folder at once (the first builds,
    the others then find the FMUs fresh)."""
    import fcntl
    import tempfile

    from fobiped_fmu.app.api import default_fmu_dir, ensure_fmus
    d = Path(fmu_dir) if fmu_dir else default_fmu_dir()
    tag = hashlib.sha256(str(d.resolve()).encode()).hexdigest()[:16]
    with open(Path(tempfile.gettempdir()) / f"fobiped-fmu-build-{tag}.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            ensure_fmus(names, d, echo=echo)
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _ensure_study_fmus(runs: list[RunSpec], reference: bool, fmu_dir, echo) -> None:
    if reference:
        return
    names: list[str] = []
    for r in runs:
        sc = r.scenario
        if sc is None or sc.experiment != "closed_loop":
            continue
        names += [n for n in _fmus_of(sc) if n not in names]
    if names:
        _ensure_fmus_locked(names, fmu_dir, echo=echo)


def local_cluster(workers: int | None = None, silence_logs: int | None = None):
    """A LocalCluster of worker processes, one thread each, on 127.0.0.1, whose scheduler has
    allowed-failures 0 (a run that kills its worker is not retried) and worker-saturation 1.0."""
    import logging

    import dask
    from distributed import LocalCluster
    n = int(workers or os.cpu_count() or 1)
    if n < 1:
        raise ValueError(f"workers = {n}: need at least 1")
    with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                          "distributed.scheduler.worker-saturation": 1.0}):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address="127.0.0.1:0", scheduler_port=0, preload=[_clean_sys_path_preload()],
                            silence_logs=logging.ERROR if silence_logs is None else silence_logs)


def sweep(study, client=None, out_dir: str | Path | None = None, workers: int | None = None,
          scheduler: str | None = None, resume: bool = False, keep_runs: bool = False,
          fmu_dir: str | Path | None = None, echo=None, plots: bool = True) -> SweepTable:
    """Run a study on Dask; see the module docstring. Returns the table (also in DIR/sweep.csv)."""
    say = echo if echo is not None else (lambda line: None)
    st = load_study(study)
    runs = expand(st)
    if all(r.error for r in runs):
        raise StudyError(f"study {st.name!r}: every run is invalid; the first: {runs[0].error}")
    out = Path(out_dir) if out_dir is not None else Path("results") / "sweep" / st.name
    out.mkdir(parents=True, exist_ok=True)
    columns = table_columns(st, runs)
    csv_path = out / "sweep.csv"
    keys = {r.key for r in runs}
    done: dict[str, list] = {}
    if resume and csv_path.exists():
        _, old = read_table(csv_path)
        for row in old:
            k = str(row.get("key"))
            if k in keys and row.get("status") != "killed":
                done.setdefault(k, []).append(row)
    elif csv_path.exists():
        say(f"{csv_path} exists: starting afresh (--resume keeps its finished rows)")
    kept, kept_idx = [], set()
    for r in runs:
        if done.get(r.key):
            row = dict(done[r.key].pop(0))
            row.update({"run": r.index, **r.params})     # the index and labels in this study
            kept.append(row)
            kept_idx.add(r.index)
    if resume:
        say(f"resume: {len(kept)} of {len(runs)} runs already finished in {csv_path}; {len(runs) - len(kept)} to run")
    todo = [r for r in runs if r.index not in kept_idx]
    rows: list[dict] = list(kept)
    writer = _Writer(csv_path, columns, kept)

    def base_row(r: RunSpec) -> dict:
        row = {"run": r.index, "key": r.key, **r.params}
        if r.scenario is not None:
            row["scenario"], row["robot"] = r.scenario.name, (r.scenario.robot if r.scenario.experiment ==
                                                               "closed_loop" else "")
        return row

    failures = 0
    t_start = time.perf_counter()
    try:
        for r in [r for r in todo if r.error]:
            row = base_row(r)
            row.update(status="invalid", error=r.error)
            writer.write(row)
            rows.append(row)
            failures += 1
        send = [r for r in todo if not r.error]
        if failures:
            say(f"{failures} run(s) invalid (recorded, not sent); first: {next(r for r in todo if r.error).error}")
        if send:
            _ensure_study_fmus(send, st.reference, fmu_dir, say)
            failures += _execute(st, send, client, scheduler, workers, out, keep_runs, fmu_dir, base_row, writer,
                                 rows, say, len(runs) - len(send), len(runs), failures)
    finally:
        writer.close()
    rows.sort(key=lambda row: int(row["run"]))
    say(f"study {st.name}: {len(rows)} rows in {csv_path} ({_fmt_s(time.perf_counter() - t_start)})")
    table = SweepTable(study=st.name, columns=columns, rows=rows, csv=csv_path,
                       params=[c for r in runs for c in r.params if c not in ()])
    table.params = list(dict.fromkeys(table.params))
    if plots:
        table.plots = draw_plots(st, table, out)
        table.summary = write_summary(st, table, out)
    return table


def _execute(st, send, client, scheduler, workers, out, keep_runs, fmu_dir, base_row, writer, rows, say,
             n_before, n_total, failures0) -> int:
    from distributed import Client, as_completed
    from distributed.scheduler import KilledWorker

    own_cluster = own_client = None
    try:
        if client is None:
            if scheduler:
                client = own_client = Client(scheduler, timeout=30)
                try:
                    af = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
                    if af and af > 0:
                        say(f"warning: the scheduler retries a run that kills its worker {af} time(s) "
                            "(start it with DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=0)")
                except Exception:  # noqa: BLE001 - information only
                    pass
                nw = len(client.scheduler_info().get("workers", {}))
                say(f"scheduler {scheduler}: {nw} worker(s)")
            else:
                own_cluster = local_cluster(workers)
                client = own_client = Client(own_cluster)
                link = own_cluster.dashboard_link
                nw = len(own_cluster.workers)
                say(f"LocalCluster: {nw} worker process(es), 1 thread each; dashboard: {link}")
        tasks = {}
        token = uuid.uuid4().hex[:8]
        queue = list(reversed(send))
        n_total_send = len(send)

        def submit_next(ac=None):
            # at most one run per worker thread in flight: a worker never holds a queued run that its
            # death would take down with the running one (the scheduler sends small task groups to
            # the workers at once, whatever worker-saturation says)
            try:
                cap = max(1, sum(client.nthreads().values()))
            except Exception:  # noqa: BLE001 - scheduler busy: keep what is in flight
                cap = 1
            new = []
            while queue and len(tasks) < cap:
                r = queue.pop()
                task = {"scenario": r.scenario, "overrides": r.overrides, "reference": st.reference,
                        "fmu_dir": str(fmu_dir) if fmu_dir else None,
                        "out_dir": str(out / "runs" / f"{r.index:04d}_{r.key}") if keep_runs else None}
                fut = client.submit(run_one, task, key=f"fobiped-run-{token}-{r.index}-{r.key}", pure=False,
                                    retries=0)
                tasks[fut.key] = r
                new.append(fut)
            if ac is not None:
                for fut in new:
                    ac.add(fut)
            return new

        ac = as_completed(submit_next())
        failures = 0
        t0 = time.perf_counter()
        last_say = 0.0
        n = 0
        for fut in ac:
            r = tasks.pop(fut.key)
            row = base_row(r)
            try:
                row.update(fut.result())
            except KilledWorker as exc:
                lw = getattr(exc, "last_worker", None)
                where = getattr(lw, "address", None) or str(lw or "")
                row.update(status="killed", error="KilledWorker: the worker process died during this run"
                                                  + (f" ({where})" if where else ""), worker=where)
            except Exception as exc:  # noqa: BLE001 - a scheduling/communication failure of this run
                row.update(status="error", error=f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500])
            fut.release()
            submit_next(ac)
            writer.write(row)
            rows.append(row)
            n += 1
            if row.get("status") != "ok":
                failures += 1
            now = time.perf_counter()
            if now - last_say >= 1.0 or n == n_total_send or row.get("status") != "ok":
                last_say = now
                el = now - t0
                eta = el / n * (n_total_send - n)
                bad = "" if row.get("status") == "ok" else f"  run {r.index}: {row['status']}: {row.get('error', '')}"
                say(f"[{n_before + n}/{n_total}] {failures0 + failures} not ok, {_fmt_s(el)} elapsed, "
                    f"ETA {_fmt_s(eta)}{bad}")
        return failures
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()


# ----------------------------------------------------------------------------------------- plots
def _numeric(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _value(row: dict, col: str, params=()):
    """A row's value of col for plotting: derived 'failed' = status != ok; bools as 0/1; None if
    not available. Metrics of runs that did not finish ok are not used (only fallen/failed are);
    parameter columns (params) are used as they are."""
    if col in params:
        return row.get(col)
    if col == "failed":
        return 0.0 if row.get("status") == "ok" else 1.0
    if col == "fallen":
        st = row.get("status")
        if st in ("ok", "fallen"):
            return 1.0 if st == "fallen" else 0.0
        return None
    v = row.get(col)
    if isinstance(v, bool):
        return float(v)
    if col in ("status", "error"):
        return v
    if row.get("status") != "ok":
        return None
    return float(v) if _numeric(v) else v


def _mean_by(rows, keys, col):
    """{tuple(values of keys): mean of col} over the rows with a value."""
    acc: dict = {}
    for r in rows:
        v = _value(r, col)
        if v is None or not _numeric(v) or math.isnan(v):   # inf kept: e.g. never settled
            continue
        k = tuple(r.get(c) for c in keys)
        acc.setdefault(k, []).append(float(v))
    return {k: sum(vs) / len(vs) for k, vs in acc.items()}


def _levels(rows, col):
    vals = []
    for r in rows:
        v = r.get(col)
        if v not in vals:
            vals.append(v)
    try:
        return sorted(vals)
    except TypeError:
        return vals


def _label(col: str) -> str:
    units = {"rmse": "rad", "est_err": "N m", "peak_tau": "N m", "chat_rms_dtau": "N m/sample", "wall_time_s": "s",
             "sim_time_s": "s", "stop_time": "s", "settling_time": "s", "plant.kappa": "-",
             "disturbance_scale": "x", "disturbance_phase": "rad"}
    for k, u in units.items():
        if col == k or col.startswith(k + "_"):
            return f"{col} [{u}]"
    if col in ("fallen", "failed"):
        return f"{col} (fraction of runs)"
    return col


def _plot_name(p: dict) -> str:
    y = p.get("value") or p.get("y")
    x = p.get("x") or p.get("by")
    safe = lambda s: "".join(ch if ch.isalnum() else "_" for ch in str(s))  # noqa: E731
    return f"{p['kind']}_{safe(y)}_vs_{safe(x)}" + (f"_by_{safe(p['by'])}" if p.get("by") and p.get("x") else "")


def draw_plots(st: Study, table: SweepTable, out: Path) -> list[Path]:
    """The study's [[plot]] figures as PNGs in out (matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = table.rows
    paths = []
    for p in st.plots:
        kind, by = p["kind"], p.get("by")
        for c in (p.get("x"), p.get("y"), p.get("value"), by):
            if c and c not in table.columns and c != "failed":
                raise StudyError(f"plot {p}: no column {c!r} in the table (columns: {', '.join(table.columns)})")
        groups = _levels(rows, by) if by else [None]
        title = p.get("title") or f"{st.name}"
        if kind == "heatmap":
            fig, axs = plt.subplots(1, len(groups), figsize=(4.2 * len(groups) + 0.8, 3.8), squeeze=False)
            xs, ys = _levels(rows, p["x"]), _levels(rows, p["y"])
            vmin, vmax = (0.0, 1.0) if p["value"] in ("fallen", "failed") else (None, None)
            im = None
            for ax, g in zip(axs[0], groups):
                sub = [r for r in rows if by is None or r.get(by) == g]
                mean = _mean_by(sub, [p["x"], p["y"]], p["value"])
                z = np.full((len(ys), len(xs)), np.nan)
                for (xv, yv), v in mean.items():
                    z[ys.index(yv), xs.index(xv)] = v
                im = ax.imshow(z, origin="lower", aspect="auto", cmap="RdYlGn_r" if vmin == 0.0 else "viridis",
                               vmin=vmin, vmax=vmax)
                ax.set_xticks(range(len(xs)), [f"{v:g}" if _numeric(v) else str(v) for v in xs], fontsize=7)
                ax.set_yticks(range(len(ys)), [f"{v:g}" if _numeric(v) else str(v) for v in ys], fontsize=7)
                ax.set_xlabel(_label(p["x"]))
                if ax is axs[0][0]:
                    ax.set_ylabel(_label(p["y"]))
                ax.set_title(f"{by} = {g}" if by else _label(p["value"]), fontsize=9)
            fig.colorbar(im, ax=list(axs[0]), label=_label(p["value"]))
            fig.suptitle(title, fontsize=10)
        else:
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            if kind == "line":
                for g in groups:
                    sub = [r for r in rows if by is None or r.get(by) == g]
                    mean = _mean_by(sub, [p["x"]], p["y"])
                    xs = [x for x in _levels(sub, p["x"]) if (x,) in mean]
                    ax.plot(xs, [mean[(x,)] for x in xs], "o-", label=f"{by} = {g}" if by else None)
                if p.get("logy"):
                    ax.set_yscale("log")
                ax.set_xlabel(_label(p["x"]))
                ax.set_ylabel(_label(p["y"]) + " (mean over the other axes, runs ok)")
            elif kind == "bar":
                mean = _mean_by(rows, [by], p["y"])
                ax.bar([str(g) for g in groups], [mean.get((g,), np.nan) for g in groups])
                ax.set_xlabel(by)
                ax.set_ylabel(_label(p["y"]))
            else:  # scatter
                for g in groups:
                    sub = [r for r in rows if (by is None or r.get(by) == g)]
                    pts = [(_value(r, p["x"], table.params), _value(r, p["y"], table.params)) for r in sub]
                    pts = [(a, b) for a, b in pts if _numeric(a) and _numeric(b)]
                    if pts:
                        ax.scatter(*zip(*pts), s=14, label=f"{by} = {g}" if by else None)
                ax.set_xlabel(_label(p["x"]))
                ax.set_ylabel(_label(p["y"]))
            if by and kind != "bar":
                ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
            ax.set_title(title, fontsize=10)
        path = out / f"{_plot_name(p)}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths


def holds_up_to(rows: list[dict], x: str, by: str | None) -> dict:
    """{level of by: the largest x such that every run at that x and at every smaller x was ok
    (None: it failed already at the smallest x)}."""
    out = {}
    for g in (_levels(rows, by) if by else [None]):
        sub = [r for r in rows if by is None or r.get(by) == g]
        best = None
        for xv in _levels(sub, x):
            if all(r.get("status") == "ok" for r in sub if r.get(x) == xv):
                best = xv
            else:
                break
        out[g] = best
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_summary(st: Study, table: SweepTable, out: Path) -> Path:
    """DIR/summary.md: status counts, the plotted means, and the 'holds up to' table of line plots."""
    rows = table.rows
    c = table.counts()
    wall = [r.get("wall_time_s") for r in rows if _numeric(r.get("wall_time_s"))]
    lines = [f"# Study {st.name}", ""]
    if st.description:
        lines += [" ".join(st.description.split()), ""]
    lines += [f"{len(rows)} runs: " + ", ".join(f"{k} {v}" for k, v in c.items() if v) +
              (f"; run time in the workers {sum(wall):.1f} s in all, {max(wall):.1f} s the longest" if wall else ""),
              "", f"Table: `{table.csv.name if table.csv else 'sweep.csv'}`. Metrics are means over the runs "
              "that finished ok (fall rates over the runs that finished ok or fell).", ""]
    bad = [r for r in rows if r.get("status") not in ("ok", "fallen")]
    shown: set = set()
    for p in st.plots:
        kind, by = p["kind"], p.get("by")
        if kind in ("line", "heatmap", "bar"):
            y = p.get("value") or p["y"]
            lines.append(f"## {y} by {', '.join(k for k in (p.get('x'), p.get('y') if kind == 'heatmap' else None, by) if k)}")
            lines.append("")
            if kind == "bar":
                mean = _mean_by(rows, [by], y)
                lines += [f"| {by} | {y} |", "|---|---|"] + [f"| {g} | {_fmt(mean.get((g,)))} |"
                                                           for g in _levels(rows, by)]
            elif kind == "line":
                groups = _levels(rows, by) if by else [None]
                xs = _levels(rows, p["x"])
                means = {g: _mean_by([r for r in rows if by is None or r.get(by) == g], [p["x"]], y) for g in groups}
                lines += [f"| {p['x']} | " + " | ".join(f"{by} = {g}" if by else y for g in groups) + " |",
                          "|---" * (len(groups) + 1) + "|"]
                lines += [f"| {_fmt(x)} | " + " | ".join(_fmt(means[g].get((x,))) for g in groups) + " |" for x in xs]
                if all(_numeric(x) for x in xs) and (p["x"], by) not in shown:
                    shown.add((p["x"], by))
                    hu = holds_up_to(rows, p["x"], by)
                    lines += ["", f"Every run ok (over all the other axes) up to {p['x']} =", ""]
                    lines += [f"- {by + ' = ' + str(g) if by else 'all'}: {_fmt(v)}" for g, v in hu.items()]
            else:
                groups = _levels(rows, by) if by else [None]
                xs, ys = _levels(rows, p["x"]), _levels(rows, p["y"])
                for g in groups:
                    sub = [r for r in rows if by is None or r.get(by) == g]
                    mean = _mean_by(sub, [p["x"], p["y"]], p["value"])
                    lines += [f"{by} = {g}:" if by else "", "",
                              f"| {p['y']} \\ {p['x']} | " + " | ".join(_fmt(x) for x in xs) + " |",
                              "|---" * (len(xs) + 1) + "|"]
                    lines += [f"| {_fmt(yv)} | " + " | ".join(_fmt(mean.get((xv, yv))) for xv in xs) + " |"
                              for yv in ys]
                    lines.append("")
            lines.append("")
    if bad:
        lines += ["## Runs that failed", "", "| run | status | error |", "|---|---|---|"]
        lines += [f"| {r['run']} | {r.get('status')} | {str(r.get('error') or '')[:160]} |" for r in bad[:50]]
        if len(bad) > 50:
            lines.append(f"| ... | {len(bad) - 50} more | |")
        lines.append("")
    if table.plots:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in table.plots] + [""]
    path = out / "summary.md"
    path.write_text("\n".join(lines))
    return path


__all__ = ["sweep", "load_study", "expand", "studies_dir", "list_studies", "Study", "RunSpec", "SweepTable",
           "StudyError", "run_one", "read_table", "table_columns", "local_cluster", "draw_plots", "write_summary",
           "holds_up_to"]
