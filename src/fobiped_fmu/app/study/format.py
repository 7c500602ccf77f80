"""The study file format: a study (TOML file or dict, docs/sweep.md has every key and unit) ->
a validated :class:`Study`.

A study names a base scenario, the overrides every run gets (``[set]``), its axes (``[cases.AXIS]``
levels, ``[grid]`` value lists, ``[random]`` seeded samples), the metric groups of its table and
its ``[[plot]]`` figures. Every key of ``[set]``, ``[grid]`` and ``[random]`` is a scenario
override name (``"<section>.<key>"`` or a top-level key such as ``disturbance_scale``);
:class:`StudyError` names the key and the bad value.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from fobiped_fmu.errors import StudyError
from fobiped_fmu.files import folder_name_problem
from fobiped_fmu.resources import named_file, studies_dir
from fobiped_fmu.scenario.file import SECTIONS, TOP_KEYS, check_keys, read_toml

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


def list_studies() -> list[str]:
    """Names (file stems) of the study files in :func:`studies_dir`."""
    d = studies_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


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


def _serr(where: str, msg: str) -> StudyError:
    return StudyError(f"{where}: {msg}")


def _check_keys(where: str, table: dict, valid) -> None:
    check_keys(where, table, valid, StudyError)


def _check_override_name(where: str, key: str) -> None:
    """A grid/random/set key must be a scenario override name ("section.key" or a top-level key)."""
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
    why = folder_name_problem(name)   # the default results folder is results/sweep/<name>
    if why:
        raise _serr("name", why + ("" if why.startswith("a non-empty") else ": the results folder is named after it"))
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
    data = read_toml(path, StudyError, "study")   # read as safely as a scenario: regular file, size, nesting
    try:
        return _study_from_dict(data, str(path.resolve()))
    except StudyError as exc:
        raise StudyError(f"{path.name}: {exc}") from None
