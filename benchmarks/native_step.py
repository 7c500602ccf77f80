#!/usr/bin/env python3
"""One co-simulation step with the native FMUs, taken apart: each FMU's calls, the master's own work.

    python benchmarks/native_step.py [--steps N] [--robots two_link,rabbit] [--native-dir DIR]
                                     [--algorithm gauss-seidel]

For the paper scenarios of benchmarks/cosim.py (two_link_fractional, rabbit_adaptive), builds the
native FMU system (fmus/native/, built when missing) and, in one process:

1. runs the master (``Master.run``, the compiled step plan of fobiped_fmu.cosim.compiled) over N
   steps: wall and process CPU time per macro step;
2. steps a second master N times by hand, each op of its plan (every Set, doStep, Get, in the
   algorithm's order, the external inputs refreshed first) run as a one-op compiled plan and timed
   on its own (perf_counter_ns around the ctypes call), and also the same op through the Python
   closure (fmpy's ctypes function with its argtypes, as the master's Python plan calls it) on
   the following step; an empty compiled plan's call is timed the same way. Per op the table gives
   the median over the N steps minus the empty call's median: the C work of the op (the FMU's
   fmi2 function and, for a Set, the gather from the value store; for doStep the block's step),
   and, in the last column, what the closure of the Python plan costs (fmpy's ctypes function
   with its argtypes; minus the median of a timed Python call that does nothing);
3. times, in the same loop, the master's own pieces: the external inputs (``refresh_external``),
   one row of the recorder (as the compiled plan writes it, and as the Python record_row's numpy
   takes), and the empty compiled plan call (paid once per step).

The medians leave out the preemptions of a loaded machine; the run's CPU time per step minus the
sum of the ops' C work is the master's own cost per step (its Python: the loop, the plan call,
the external inputs, the recorder's row, the stop test).
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

CASES = {"two_link": "two_link_fractional", "rabbit": "rabbit_adaptive"}


def _label(m, op) -> str:
    for b in m._blocks.values():
        if op in b.set_ops:
            return f"{b.name}.set{'Real' if op.spec.fields['kind'] == 0 else ' discrete'}[{op.spec.fields['n']}]"
        if op in b.get_ops:
            return f"{b.name}.get[{op.spec.fields['n']}]"
        if op.spec.fields["comp"] == b.handle and op.spec.fields["kind"] == 2:
            return f"{b.name}.doStep"
    return "?"


def measure(robot: str, steps: int, native_dir: Path, algorithm: str) -> None:
    from cosim import _fmu_folder  # benchmarks/cosim.py

    from fobiped_fmu.cosim import Master
    from fobiped_fmu.cosim import compiled
    from fobiped_fmu.loop.fmu_system import fmu_names, system_from_scenario
    from fobiped_fmu.results.recorder import Recorder
    from fobiped_fmu.scenario.file import load_scenario

    sc = load_scenario(CASES[robot], {"time.stop": round(steps * 1e-3 + 0.01, 6)})
    d = _fmu_folder(list(fmu_names(sc).values()), "native", None, native_dir)
    stop = sc.start + steps * sc.step
    with Master(system_from_scenario(sc, d), step=sc.step, t0=sc.start, algorithm=algorithm) as m:
        c0 = time.process_time()
        res = m.run(stop)
        cpu = (time.process_time() - c0) / res.steps * 1e6
        wall = res.wall_time_s / res.steps * 1e6
        kind = m.plan_kind
    gc.collect()
    os.environ["FOBIPED_COMPILED_PLAN"] = "0"   # this master keeps its closures: they are timed one by one
    try:
        m = Master(system_from_scenario(sc, d), step=sc.step, t0=sc.start, algorithm=algorithm)
    finally:
        os.environ.pop("FOBIPED_COMPILED_PLAN")
    run = compiled.library()
    if run is None:
        raise SystemExit("no compiled plan (no C compiler?): nothing to take apart")
    clock = time.perf_counter_ns
    with m:
        plan = m._algo.step_plan
        ops = list(plan.before) + list(plan.after)
        labels = [_label(m, op) for op in ops]
        one = [compiled._Half([op.spec], run) for op in ops]
        empty = compiled._Half([], run)
        status = compiled.ctypes.c_int(0)
        sref = compiled.ctypes.byref(status)
        names = m.default_record()
        rec = Recorder(1)
        takes, gathers = [], []
        for typ in ("Real", "Integer", "Boolean"):
            cols = [n for n in names if m._slots[n][0] == typ]
            if cols:
                idx = np.array([m._slots[n][1] for n in cols], dtype=np.intp)
                block = rec.add(cols, typ)
                takes.append((m._store[typ].take, idx, block))
                gathers.append(compiled._RecordSpec(m._store[typ], idx, block))
        rec_c = compiled._Half(gathers, run)
        t_c = [[] for _ in ops]
        t_py = [[] for _ in ops]
        t_empty, t_ext, t_rec, t_nothing, t_rec_c = [], [], [], [], []

        def nothing(t, h):   # the floor of a timed Python call, for the closures' column
            return None
        h = m.h
        for k in range(steps):
            t = m.t0 + k * h
            a = clock()
            m.refresh_external(t)
            t_ext.append(clock() - a)
            if k % 2 == 0:   # compiled ops on even steps, the Python closures on odd ones
                for i, half in enumerate(one):
                    a = clock()
                    failed = run(half.ptr, 1, t, h, -1, sref)
                    t_c[i].append(clock() - a)
                    if failed:
                        half.specs[0].fail(status.value, t)
            else:
                for i, op in enumerate(ops):
                    a = clock()
                    op(t, h)
                    t_py[i].append(clock() - a)
            a = clock()
            run(empty.ptr, 0, t, h, -1, sref)
            t_empty.append(clock() - a)
            a = clock()
            nothing(t, h)
            t_nothing.append(clock() - a)
            a = clock()
            for take, idx, block in takes:
                take(idx, out=block[0])
            t_rec.append(clock() - a)
            a = clock()
            run(rec_c.ptr, rec_c.n, t, h, 0, sref)
            t_rec_c.append(clock() - a)
        m.k = steps

    def med(x):
        return statistics.median(x) / 1000.0

    floor = med(t_empty)
    py_floor = med(t_nothing)
    c_work = [med(x) - floor for x in t_c]
    py_cost = [med(x) - py_floor for x in t_py]
    print(f"\n{robot} ({CASES[robot]}, {algorithm}, native FMUs, {steps} steps; plan of the run: {kind})")
    print(f"  run: {wall:.1f} us wall, {cpu:.1f} us CPU per macro step ({1e3 / wall:.1f}x real time by wall)")
    print(f"  {'op':28s} {'C plan us':>9s} {'Python plan us':>14s}   (median per call; the Python plan's "
          f"discrete Set is its change test only when nothing changed)")
    per_fmu: dict[str, list[float]] = {}
    for lab, c, p in zip(labels, c_work, py_cost):
        print(f"  {lab:28s} {c:9.2f} {p:14.2f}")
        fmu, what = lab.split(".", 1)
        acc = per_fmu.setdefault(fmu, [0.0, 0.0, 0.0])
        acc[0 if what == "doStep" else (1 if what.startswith("set") else 2)] += c
    print(f"  {'per FMU':12s} {'doStep':>8s} {'set':>8s} {'get':>8s}   (us, inside the C plan)")
    for fmu, (s_, se, g) in per_fmu.items():
        print(f"  {fmu:12s} {s_:8.2f} {se:8.2f} {g:8.2f}")
    total_c = sum(c_work)
    total_py = sum(py_cost)
    print(f"  all {len(ops)} FMI calls: {total_c:.2f} us in C ({sum(1 for lab in labels if lab.endswith('doStep'))} doSteps "
          f"{sum(c for lab, c in zip(labels, c_work) if lab.endswith('doStep')):.2f}); the same calls from Python "
          f"(the Python plan's closures): {total_py:.2f} us")
    print(f"  master's own pieces (medians, a timed call's own cost {py_floor:.2f} us included): external inputs "
          f"{med(t_ext):.2f} us, one recorder row {med(t_rec_c) - floor:.2f} us in the compiled plan "
          f"({med(t_rec):.2f} us as the Python record_row's numpy takes), the compiled plan's call {floor:.2f} us "
          f"(once per step)")
    print(f"  master's own cost per step = run CPU {cpu:.1f} - FMI calls in C {total_c:.1f} = {cpu - total_c:.1f} us")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--robots", default="two_link,rabbit")
    ap.add_argument("--native-dir", default=str(REPO / "fmus" / "native"))
    ap.add_argument("--algorithm", default="gauss-seidel")
    args = ap.parse_args(argv)
    import fobiped_fmu  # noqa: F401  (this tree's package first)

    for robot in args.robots.split(","):
        measure(robot, args.steps, Path(args.native_dir), args.algorithm)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
