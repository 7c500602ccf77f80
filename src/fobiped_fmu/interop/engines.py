"""Run an exported .ssp package (fobiped_fmu.interop.ssp) in other co-simulation engines: libcosim
(``libcosimpy``) and ecos (``ecospy``), both from PyPI (the ``test`` extra installs them).

    from fobiped_fmu.interop.engines import run_libcosim, run_ecos
    res = run_libcosim("two_link.ssp", step=1e-3, stop=10.0, record=["plant.q[1]", "plant.q[2]"])
    res.time, res.columns["plant.q[1]"], res.wall_time_s, res.per_step_us

``run_libcosim`` / ``run_ecos`` (ssp_path, step, stop, record, start=0.0) -> :class:`EngineResult`:
rows at every communication point t_k = start + k step, k = 0..N (row 0: the values after
initialisation, as our master records them). Real, Integer and Boolean outputs can be recorded
(``"<instance>.<variable>"``). ``wall_time_s`` is the stepping time only (not loading or
initialisation), ``per_step_us`` = wall_time_s / N.

What the engines do (measured with libcosimpy 0.0.6 and ecospy 0.7.2, see docs/other-tools.md):
both are fixed-step Jacobi masters (every connection one step late for a direct-feedthrough
receiver, exactly ``Master(algorithm="jacobi")``). libcosim steps the FMUs from worker threads,
which with pythonfmu FMUs costs a few microseconds per call (the GIL is taken from a foreign
thread); our exports ask for one worker thread.

Loading: a pythonfmu FMU runs inside this Python process (the engines' C++ core calls back into
this interpreter), so no libpython preload is needed here; ecos' out-of-process proxy
(``proxyfmu://`` model URIs) is *not* used: a proxy process is a C program that would need libpython
preloaded (``LD_PRELOAD=libpython3.11.so``) and a Python with numpy and scipy.

ecospy needs ``libtbb.so.12`` loadable: :func:`preload_tbb` finds it in the files of the ``tbb``
distribution (PyPI package ``tbb``, which puts it in the environment's lib folder, not on the
loader's path) and loads it with RTLD_GLOBAL before ``import ecospy``; :func:`import_ecospy` does
both. Both engines keep the FMUs' shared libraries loaded until the process ends.
"""

from __future__ import annotations

import ctypes
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from fobiped_fmu.algorithm import Algorithm
from fobiped_fmu.errors import EngineError

ENGINES = ("libcosim", "ecos")  # external engines; RUNNERS adds our master


@dataclass
class EngineResult:
    engine: str
    time: np.ndarray
    columns: dict[str, np.ndarray]
    wall_time_s: float
    steps: int
    info: dict = field(default_factory=dict)

    @property
    def per_step_us(self) -> float:
        return 1e6 * self.wall_time_s / max(self.steps, 1)


def _grid(start: float, step: float, stop: float) -> tuple[int, np.ndarray]:
    n = int(round((stop - start) / step))
    if n < 1 or abs(start + n * step - stop) > 1e-9 * max(1.0, abs(stop)):
        raise EngineError(f"stop = {stop!r} is not start + N*step (start = {start!r}, step = {step!r})")
    return n, start + np.arange(n + 1) * step


# ------------------------------------------------------------------------------------------- tbb
def tbb_library() -> Path | None:
    """Path of libtbb.so.12 from the installed ``tbb`` distribution's file list (None if absent)."""
    from importlib import metadata

    try:
        dist = metadata.distribution("tbb")
    except metadata.PackageNotFoundError:
        return None
    for f in dist.files or ():
        if f.name.startswith("libtbb.so.12") or f.name == "tbb12.dll":
            p = Path(dist.locate_file(f)).resolve()
            if p.is_file():
                return p
    return None


_TBB_HANDLE = None


def preload_tbb() -> Path | None:
    """Load libtbb.so.12 with RTLD_GLOBAL (once) so that ecospy's library finds it; returns its path.

    Does nothing (returns None) when the loader already finds the library by name."""
    global _TBB_HANDLE
    if _TBB_HANDLE is not None or os.name == "nt":
        return None
    try:
        _TBB_HANDLE = ctypes.CDLL("libtbb.so.12", mode=ctypes.RTLD_GLOBAL)
        return None
    except OSError:
        pass
    path = tbb_library()
    if path is None:
        raise EngineError("ecospy needs libtbb.so.12: install the 'tbb' package (pip install tbb), "
                          "it is in the project's test extra")
    _TBB_HANDLE = ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    return path


def import_ecospy():
    """``import ecospy`` after :func:`preload_tbb`."""
    preload_tbb()
    import ecospy

    return ecospy


# ------------------------------------------------------------------------------------------- libcosim
def _osp_step(ssp_path) -> float | None:
    """baseStepSize of the package's osp:FixedStepAlgorithm annotation, None without one."""
    from xml.etree import ElementTree as ET

    from fobiped_fmu.interop.ssp import NS, read_ssd

    el = ET.fromstring(read_ssd(ssp_path)).find(f".//{{{NS['osp']}}}FixedStepAlgorithm")
    return None if el is None else float(el.get("baseStepSize"))


def run_libcosim(ssp_path: str | Path, step: float, stop: float, record: Sequence[str],
                 start: float = 0.0) -> EngineResult:
    """Load ``ssp_path`` in libcosim (fixed-step algorithm, ``step``), run to ``stop``, record.

    When the package's osp:FixedStepAlgorithm annotation has this step, libcosim builds the
    algorithm from it (with its numWorkerThreads, 1 in our exports); otherwise libcosim's default
    fixed-step algorithm (a thread pool) with ``step``."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver

    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.WARNING)
    n, t = _grid(start, step, stop)
    if start != 0.0:
        raise EngineError("run_libcosim: only start = 0 is supported (libcosimpy steps from the SSP start)")
    step_ns = int(round(step * 1e9))
    if abs(step_ns * 1e-9 - step) > 1e-15:
        raise EngineError(f"step = {step!r} s is not a whole number of nanoseconds (libcosim's time unit)")
    t_load = time.perf_counter()
    annotated = _osp_step(ssp_path)
    try:
        if annotated is not None and int(round(annotated * 1e9)) == step_ns:
            ex = CosimExecution.from_ssp_file(str(ssp_path))  # the package's algorithm (1 worker thread)
        else:
            ex = CosimExecution.from_ssp_file(str(ssp_path), step_size=step_ns)
    except AssertionError as exc:
        raise EngineError(f"libcosim could not load {ssp_path}: {exc}") from None
    slaves = {s.name.decode(): s.index for s in ex.slave_infos()}
    observer = CosimObserver.create_time_series(buffer_size=n + 2) if record else None
    if observer is not None:
        ex.add_observer(observer)
    kinds = {0: ("Real", CosimVariableType.REAL), 1: ("Integer", CosimVariableType.INTEGER),
             3: ("Boolean", CosimVariableType.BOOLEAN)}
    plan = []
    for full in record:
        inst, var = full.split(".", 1)
        if inst not in slaves:
            raise EngineError(f"libcosim: no instance {inst!r} (instances: {sorted(slaves)})")
        idx = slaves[inst]
        found = [v for v in ex.slave_variables(idx) if v.name.decode() == var]
        if not found or found[0].type not in kinds:
            raise EngineError(f"libcosim: no Real/Integer/Boolean variable {full!r}")
        typ, ctyp = kinds[found[0].type]
        if typ == "Boolean":
            raise EngineError(f"libcosim: the time-series observer records Real and Integer only ({full!r})")
        observer.start_time_series(idx, found[0].reference, ctyp)
        plan.append((full, idx, found[0].reference, typ))
    load_s = time.perf_counter() - t_load
    t0 = time.perf_counter()
    ok = ex.step(n)
    wall = time.perf_counter() - t0
    if not ok:
        raise EngineError(f"libcosim: stepping failed ({ex.status()})")
    columns = {}
    for full, idx, vr, typ in plan:
        get = observer.time_series_real_samples if typ == "Real" else observer.time_series_integer_samples
        col = np.full(n + 1, np.nan)
        # libcosimpy 0.0.6 trims as many samples off the end as there are step numbers equal to 0,
        # so a request from step 0 loses its last sample: ask for 0..n (get 0..n-1), then n alone
        for first, count in ((0, n + 1), (n, 1)):
            _, steps, vals = get(idx, vr, from_step=first, sample_count=count)
            col[np.asarray(steps, dtype=np.int64)] = vals
        columns[full] = col
    del ex
    return EngineResult("libcosim", t, columns, wall, n, {"load_s": load_s})


# ------------------------------------------------------------------------------------------- ecos
def run_ecos(ssp_path: str | Path, step: float, stop: float, record: Sequence[str],
             start: float = 0.0, parameter_set: str | None = None) -> EngineResult:
    """Load ``ssp_path`` in ecos, apply the package's parameter set, run to ``stop``, record.

    parameter_set: default :data:`fobiped_fmu.interop.ssp.PARAMETER_SET` (ecos applies only a named set)."""
    from fobiped_fmu.interop.ssp import PARAMETER_SET

    ecospy = import_ecospy()
    n, t = _grid(start, step, stop)
    t_load = time.perf_counter()
    try:
        sim = ecospy.EcosSimulation(step_size=step, ssp_path=str(Path(ssp_path).resolve()))
    except Exception as exc:
        raise EngineError(f"ecos could not load {ssp_path}: {exc}") from None
    sim.init(start, parameter_set or PARAMETER_SET)
    load_s = time.perf_counter() - t_load
    getters = {"Real": sim.get_real, "Integer": sim.get_integer, "Boolean": sim.get_bool}
    plan = []
    for full in record:
        ident = full.replace(".", "::", 1)
        for typ, get in getters.items():
            try:
                get(ident)
            except Exception:
                continue
            plan.append((full, ident, get))
            break
        else:
            raise EngineError(f"ecos: no Real/Integer/Boolean variable {full!r}")
    data = np.full((n + 1, len(plan)), np.nan)
    getters_only = [(i, ident, get) for i, (_, ident, get) in enumerate(plan)]
    for i, ident, get in getters_only:
        data[0, i] = get(ident)
    step_fn = sim.step
    t0 = time.perf_counter()
    for k in range(1, n + 1):
        step_fn(1)
        for i, ident, get in getters_only:
            data[k, i] = get(ident)
    wall = time.perf_counter() - t0
    sim.terminate()
    return EngineResult("ecos", t, {full: data[:, i] for i, (full, _, _) in enumerate(plan)}, wall, n,
                        {"load_s": load_s})


# ------------------------------------------------------------------------------------------- ours
def run_fobiped(ssp_path: str | Path, step: float, stop: float, record: Sequence[str], start: float = 0.0,
                algorithm: str | Algorithm = Algorithm.JACOBI) -> EngineResult:
    """Our fmpy master on the same package (read back with ssp.system_from_ssp), ``algorithm``
    "jacobi" (what libcosim and ecos do) or "gauss-seidel"/"event-sync"; runs to ``stop`` even
    after a fall (no stop_on), as the engines do."""
    import tempfile

    from fobiped_fmu.cosim import Master
    from fobiped_fmu.interop.ssp import system_from_ssp

    n, t = _grid(start, step, stop)
    with tempfile.TemporaryDirectory(prefix="fobiped_ssp_") as tmp:
        t_load = time.perf_counter()
        system = system_from_ssp(ssp_path, tmp)
        with Master(system, step=step, t0=start, algorithm=algorithm) as master:
            load_s = time.perf_counter() - t_load
            res = master.run(stop, record=list(record), stop_on=[])
    cols = {name: np.asarray(res.columns[name], dtype=float) for name in record}
    return EngineResult(f"fobiped-{algorithm}", np.asarray(res.time), cols, float(res.wall_time_s), n,
                        {"load_s": load_s})


RUNNERS = {"libcosim": run_libcosim, "ecos": run_ecos, "fobiped-jacobi": run_fobiped,
           "fobiped-gauss-seidel": lambda *a, **k: run_fobiped(*a, algorithm=Algorithm.GAUSS_SEIDEL, **k)}


def run_engine(engine: str, ssp_path, step: float, stop: float, record: Sequence[str], **kw) -> EngineResult:
    """Run a package in ``engine`` (one of :data:`RUNNERS`) in this process."""
    if engine not in RUNNERS:
        raise EngineError(f"engine = {engine!r} is not one of {sorted(RUNNERS)}")
    return RUNNERS[engine](ssp_path, step, stop, record, **kw)


def run_isolated(engine: str, ssp_path, step: float, stop: float, record: Sequence[str],
                 timeout: float = 900.0) -> EngineResult:
    """:func:`run_engine` in a child Python process (``python -m fobiped_fmu.interop.engines``): each engine
    gets a fresh process, so engines, FMU library copies and the interpreter state they share never
    meet (and a crash of an engine is an EngineError here, not the end of this process)."""
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix="fobiped_engine_") as tmp:
        out = Path(tmp) / "result.npz"
        cmd = [sys.executable, "-m", "fobiped_fmu.interop.engines", engine, str(ssp_path), "--step", repr(step),
               "--stop", repr(stop), "--out", str(out), *(["--record", *record] if record else [])]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0 or not out.is_file():
            tail = (proc.stderr.strip().splitlines() or ["(no message)"])[-8:]
            raise EngineError(f"{engine} run failed (exit {proc.returncode}): " + " | ".join(tail))
        return load_result(out)


def save_result(res: EngineResult, path: str | Path) -> None:
    names = list(res.columns)
    np.savez(path, engine=res.engine, time=res.time, names=np.array(names),
             data=np.column_stack([res.columns[n] for n in names]) if names else np.zeros((len(res.time), 0)),
             wall_time_s=res.wall_time_s, steps=res.steps, load_s=res.info.get("load_s", math.nan))


def load_result(path: str | Path) -> EngineResult:
    z = np.load(path, allow_pickle=False)
    names = [str(n) for n in z["names"]]
    return EngineResult(str(z["engine"]), z["time"], {n: z["data"][:, i] for i, n in enumerate(names)},
                        float(z["wall_time_s"]), int(z["steps"]), {"load_s": float(z["load_s"])})


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m fobiped_fmu.interop.engines",
                                 description="run an .ssp package in one engine and save the recorded columns (.npz)")
    ap.add_argument("engine", choices=sorted(RUNNERS))
    ap.add_argument("ssp")
    ap.add_argument("--step", type=float, required=True)
    ap.add_argument("--stop", type=float, required=True)
    ap.add_argument("--record", nargs="*", default=[])
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    res = run_engine(args.engine, args.ssp, args.step, args.stop, args.record)
    save_result(res, args.out)
    print(f"{res.engine}: {res.steps} steps, {res.per_step_us:.1f} us/step, load {res.info.get('load_s', 0):.2f} s")
    return 0


__all__ = ["run_libcosim", "run_ecos", "run_fobiped", "run_engine", "run_isolated", "RUNNERS", "EngineResult", "EngineError", "preload_tbb",
           "import_ecospy", "tbb_library", "ENGINES"]


if __name__ == "__main__":
    # The child process of run_isolated ends with os._exit once its result file is written (saved
    # and closed before): nothing after that matters to the parent. It was added when about one run
    # of tests/interop/test_engines.py in three had a child abort at exit ("corrupted double-linked list");
    # the cause, pythonfmu's exit-time double release, is now compensated (fobiped_fmu.fmi.compat,
    # bug 5), and 24 of 24 libcosim/ecos children exiting normally passed.
    import sys

    rc = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
