"""A study's table: its columns, ``sweep.csv`` (written row by row, read back typed), the rows a
resumed study keeps, and :class:`SweepTable`.

Columns, in order: ``run``, ``key`` (:func:`fobiped_fmu.app.study.expand.run_key`), the parameter
columns (case axes, grid keys, random keys, in the study's order), ``scenario``, ``robot``,
``status``, ``error``, the metrics of the study's groups for the closed-loop runs (``rmse_<i>``
rad, ``est_err_<i>`` N m, ``chat_rms_dtau_<i>`` N m per sample and ``chat_hf_<i>`` fraction,
``peak_tau_<i>`` N m, ``n_impacts``, ``fallen``, ``stop_time`` s; i over the robot's controlled
joints), the FOPID metrics when a run is a ``fopid_sweep``, then ``wall_time_s`` (the whole run in
the worker), ``sim_time_s`` (its stepping loop) and ``worker``. Empty cell = not available.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from fobiped_fmu.blocks.catalogue import ROBOTS

from fobiped_fmu.app.study.expand import RunSpec
from fobiped_fmu.app.study.format import FOPID_METRICS, STATUSES, TAIL_COLUMNS, Study


def _channels(runs: list[RunSpec]) -> int:
    m = 0
    for r in runs:
        sc = r.scenario
        if sc is not None and sc.experiment == "closed_loop":
            m = max(m, ROBOTS[sc.robot].m) if sc.robot in ROBOTS else m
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


def base_row(r: RunSpec) -> dict:
    """The cells of a run known before it runs: index, key, parameters, scenario and robot."""
    row = {"run": r.index, "key": r.key, **r.params}
    if r.scenario is not None:
        row["scenario"], row["robot"] = r.scenario.name, (r.scenario.robot if r.scenario.experiment ==
                                                           "closed_loop" else "")
    return row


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


def finished_rows(csv_path: Path, runs: list[RunSpec]) -> list[dict]:
    """The rows of an earlier ``sweep.csv`` that a resumed study keeps: one per run whose key it
    holds, except ``killed`` rows (a worker death may be transient), relabelled with the run's
    index and parameters in this study."""
    keys = {r.key for r in runs}
    done: dict[str, list] = {}
    for row in read_table(csv_path)[1]:
        k = str(row.get("key"))
        if k in keys and row.get("status") != "killed":
            done.setdefault(k, []).append(row)
    kept = []
    for r in runs:
        if done.get(r.key):
            row = dict(done[r.key].pop(0))
            row.update({"run": r.index, **r.params})
            kept.append(row)
    return kept


def earlier_table(csv_path: Path, count_killed: bool = True) -> int:
    """How many rows the ``sweep.csv`` at csv_path holds (0: none, or no such file; without the
    ``killed`` ones unless count_killed); a file that is not a table with a header counts as rows (it
    is not ours to discard)."""
    if not csv_path.exists() and not csv_path.is_symlink():
        return 0
    try:
        header, rows = read_table(csv_path)
    except (OSError, UnicodeDecodeError, csv.Error):
        return 1
    if not (header and header[:2] == ["run", "key"]):
        return max(1, len(rows))
    return len([r for r in rows if count_killed or r.get("status") != "killed"])


def set_aside(csv_path: Path) -> Path:
    """Rename csv_path to ``sweep.<its mtime, UTC>.csv`` beside it (``-2``, ``-3``, ... when that name
    is taken; never over another file); returns the new path."""
    import time
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(csv_path.lstat().st_mtime))
    for n in range(1, 1000):
        new = csv_path.with_name(f"{csv_path.stem}.{stamp}{'' if n == 1 else f'-{n}'}{csv_path.suffix}")
        try:
            os.link(csv_path, new, follow_symlinks=False)   # fails when the name is taken
        except FileExistsError:
            continue
        except OSError:   # no hard links on this file system
            if new.exists() or new.is_symlink():
                continue
            os.rename(csv_path, new)
            return new
        os.unlink(csv_path)
        return new
    raise FileExistsError(f"{csv_path}: no free name to keep it under")


class TableWriter:
    """sweep.csv written row by row (append + flush), the header and the kept rows first."""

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


# ------------------------------------------------------------------- the values figures and summary use
def is_number(v) -> bool:
    """A number that is not a bool."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def plotted_value(row: dict, col: str, params=()):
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
    return float(v) if is_number(v) else v


def mean_by(rows, keys, col) -> dict:
    """{tuple(values of keys): mean of col} over the rows with a value."""
    acc: dict = {}
    for r in rows:
        v = plotted_value(r, col)
        if v is None or not is_number(v) or math.isnan(v):   # inf kept: e.g. never settled
            continue
        k = tuple(r.get(c) for c in keys)
        acc.setdefault(k, []).append(float(v))
    return {k: sum(vs) / len(vs) for k, vs in acc.items()}


def levels(rows, col) -> list:
    """The values of col in the rows, each once: sorted, or in order of appearance when they do not sort."""
    vals = []
    for r in rows:
        v = r.get(col)
        if v not in vals:
            vals.append(v)
    try:
        return sorted(vals)
    except TypeError:
        return vals
