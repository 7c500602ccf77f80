"""What a worker process does with one run of a study: :func:`run_one`.

FMUs missing or stale on the worker's machine are built first under a machine-wide lock (one
worker process builds, the others wait and find them fresh), then the ordinary
:func:`fobiped_fmu.run` (or ``reference.run_fopid_sweep`` for a ``fopid_sweep`` scenario: one
alpha per run). The run's status: ``ok``; ``fallen`` (the robot fell); ``nan`` (a non-finite value
in the results); ``error`` (the run raised: the exception's type and message). The client adds
``invalid`` (never sent) and ``killed`` (the worker process died during the run).
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import time
from pathlib import Path

from fobiped_fmu.errors import ScenarioError

from fobiped_fmu.app.study.format import FOPID_METRICS


def fmus_of(sc) -> list[str]:
    """The FMU names a closed-loop scenario runs on (as api.run builds them)."""
    from fobiped_fmu.loop.fmu_system import fmu_names   # the ME plant too, for plant_form = "me"
    return list(fmu_names(sc).values())


def ensure_fmus_locked(names: list[str], fmu_dir, echo=None, kind: str = "python") -> None:
    """api.ensure_fmus (of ``kind``: python | native) under an exclusive lock (a file in the
    temporary folder, one per FMU folder): worker processes of one machine never build into the
    same folder at once (the first builds, the others then find the FMUs fresh)."""
    import fcntl
    import tempfile

    from fobiped_fmu.app.api import default_fmu_dir, ensure_fmus
    d = Path(fmu_dir) if fmu_dir else default_fmu_dir()
    tag = hashlib.sha256(str(d.resolve()).encode()).hexdigest()[:16]
    with open(Path(tempfile.gettempdir()) / f"fobiped-fmu-build-{tag}.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            ensure_fmus(names, d, echo=echo, kind=kind)
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def metrics_from_summary(s: dict) -> dict:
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


def _worker_name() -> str:
    try:
        from distributed import get_worker
        return str(get_worker().address)
    except Exception:  # noqa: BLE001 - not inside a dask worker (direct call)
        import socket
        return f"{socket.gethostname()}:{os.getpid()}"


def _drop_stale_fmu_paths() -> None:
    """Remove the resources/ folders of FMUs that no longer exist from sys.path (every run of an
    FMU adds some; a long-lived worker would collect thousands)."""
    sys.path[:] = [p for p in sys.path if not (os.path.basename(os.path.normpath(p)) == "resources"
                                               and not os.path.isdir(p))]


def _fopid_cells(sc) -> dict:
    from fobiped_fmu.loop.reference import run_fopid_sweep
    out = run_fopid_sweep(sc)
    if len(out["rows"]) != 1:
        raise ScenarioError(f"a fopid_sweep run takes one alpha (sweep.alpha = {sc.sweep['alpha']!r}); "
                            "put the alphas on a study axis")
    row = out["rows"][0]
    cells = {k: row[k] for k in FOPID_METRICS}
    finite = all(math.isfinite(float(v)) for v in out["traces"][row["alpha"]])
    cells["status"], cells["error"] = ("ok", "") if finite else ("nan", "non-finite error trace")
    return cells


def _closed_loop_cells(sc, task: dict) -> dict:
    from fobiped_fmu.app.api import run
    from fobiped_fmu.fmi.build import run_kind
    kind = run_kind(task.get("fmus"), sc.plant_form)   # the client resolved it (Dispatch.task)
    if not task.get("reference"):   # FMUs missing/stale on this machine: one process builds
        ensure_fmus_locked(fmus_of(sc), task.get("fmu_dir"), kind=kind)
    res = run(sc, reference=bool(task.get("reference")), out_dir=task.get("out_dir"), fmu_dir=task.get("fmu_dir"),
              fmus=kind)
    s = res.summary
    cells = metrics_from_summary(s)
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
    return cells


def run_one(task: dict) -> dict:
    """Run one study run (in a worker): ``task`` = {"scenario", "overrides", "reference", "out_dir",
    "fmu_dir", "fmus" (the kind: python | native)}; returns the row's result cells (status, error, metrics, wall time, worker).
    Never raises for a failing run: the exception becomes ``status = "error"`` with its message."""
    t0 = time.perf_counter()
    _drop_stale_fmu_paths()
    cells: dict = {"worker": _worker_name()}
    sc = task["scenario"]
    try:
        cells.update(_fopid_cells(sc) if sc.experiment == "fopid_sweep" else _closed_loop_cells(sc, task))
    except Exception as exc:  # noqa: BLE001 - every failure of a run is a row, the study goes on
        cells["status"] = "error"
        cells["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500]
    cells["wall_time_s"] = time.perf_counter() - t0
    return cells
