#!/usr/bin/env python3
"""Wall time per simulated second: reference loop vs the co-simulation algorithms, in one run.

    python benchmarks/cosim.py [--stop T] [--repeat R] [--fmu-dir DIR] [--robots two_link,rabbit]
                               [--algorithms gauss-seidel,jacobi,event-sync] [--baseline REV]

For the two-link and RABBIT paper scenarios (two_link_fractional, rabbit_adaptive; h = 1 ms), runs
the monolithic reference loop and the fmpy master with each algorithm on the same scenario, all in
this process (a new Master per run), and prints wall time per simulated second (stepping loop
only, FMU loading excluded) and the ratio co-simulation / reference. Each repetition runs the
reference and then every algorithm, and each ratio is taken against that repetition's reference,
so that load from other processes on a shared machine affects both sides alike; the table shows
the median over the repetitions and the spread (min - max). A run that stops early (fall) is
reported per simulated second of what it ran. Goals: Gauss-Seidel within 1.3x of the reference
and faster than real time (< 1 s/s).

``--fmus python,native`` runs each co-simulation with each kind of FMU (pythonfmu FMUs from
``--fmu-dir``, default fmus/; native C FMUs from ``--native-dir``, default fmus/native/, built when
missing), interleaved within each repetition (reference, then every algorithm with every kind),
so that the native / python ratio and every ratio to the reference come from the same moments of
the machine. ``--plans c,python`` also runs each co-simulation with the master's step plan in C
(fobiped_fmu.cosim.compiled, the default where a compiler is found) and as Python closures
(``FOBIPED_COMPILED_PLAN=0``): the master's own cost. Besides wall time per simulated second the
table gives the real-time factor and the process CPU time per macro step (on a shared machine
the CPU time is the steadier figure: it leaves out the time this process waited for a core).

``--baseline REV`` (benchmarks/_baseline.py): the same measurements for the git revision REV (in a
temporary worktree, its FMUs built there by its own build_fmus.py) and for the working tree,
interleaved, each measurement a child process with that tree's sources and FMUs; prints per robot
and loop both wall times per simulated second, the speed-up REV / working tree, the working
tree's real-time factor (simulated s / wall s; goals: two-link Gauss-Seidel >= 8, RABBIT >= 4) and
the split of a co-simulation step into FMI calls, core step bodies and master. That split is
measured on one extra, instrumented run per tree, robot and algorithm (repetition 1): every
fmi2Set*/fmi2Get*/fmi2DoStep ctypes call the master makes is timed (perf_counter around the
call), and so is every core's ``step`` inside the FMUs (they run in the host process); "FMI"
is the time in those calls minus the core step bodies (ctypes, pythonfmu's binary, the FMU
wrapper), "core" the step bodies, "master" the rest of the step loop (including the timers' own
cost, about 0.1 us per timed call).
"""

import argparse
import gc
import json
import statistics
import sys
import time

import _baseline

CASES = {"two_link": "two_link_fractional", "rabbit": "rabbit_adaptive"}
ALGS = ("gauss-seidel", "jacobi", "event-sync")
GOALS = {"two_link": 8.0, "rabbit": 4.0}  # real-time factor of Gauss-Seidel on the working tree
NATIVE_GOALS = {"two_link": 25.0, "rabbit": 15.0}  # issue 24: Gauss-Seidel with the native FMUs


def _cosim(sc, fmu_dir, alg, with_cpu=False):
    from fobiped_fmu.cosim import Master
    from fobiped_fmu.loop.fmu_system import system_from_scenario

    with Master(system_from_scenario(sc, fmu_dir), step=sc.step, t0=sc.start, algorithm=alg) as m:
        c0 = time.process_time()
        res = m.run(sc.stop)
        cpu = time.process_time() - c0
        kind = getattr(m, "plan_kind", "python")
    gc.collect()
    if with_cpu:
        return res.wall_time_s, float(res.time[-1] - res.time[0]), cpu / max(res.steps, 1), kind
    return res.wall_time_s, float(res.time[-1] - res.time[0])


def _fmu_folder(names, kind, fmu_dir, native_dir):
    """The folder of the FMUs ``names`` of ``kind`` ("python" or "native"), built when missing."""
    from pathlib import Path

    from fobiped_fmu.app.api import ensure_fmus

    if kind == "python":
        return ensure_fmus(names, fmu_dir)
    d = Path(native_dir) if native_dir else _baseline.ROOT / "fmus" / "native"
    missing = [n for n in names if not (d / f"{n}.fmu").exists()]
    if missing:
        from fobiped_fmu.native.build import build_native

        for n in missing:
            build_native(n, d)
    return d


def _plan_env(plan):
    """FOBIPED_COMPILED_PLAN for the master's step plan ``plan`` ("c" or "python")."""
    import os

    os.environ["FOBIPED_COMPILED_PLAN"] = "0" if plan == "python" else "1"


def _spread(values, fmt):
    return f"{fmt.format(min(values))}-{fmt.format(max(values))}" if len(values) > 1 else ""


# ---------------------------------------------------------------------------- instrumented run
class _TimedDll:
    """Stands in for an fmpy slave's ``dll``: fmi2Set*/Get*/DoStep are timed, the rest passes."""

    def __init__(self, dll, acc):
        self._dll, self._acc = dll, acc

    def __getattr__(self, name):
        f = getattr(self._dll, name)
        if name == "fmi2DoStep" or (name[:7] in ("fmi2Set", "fmi2Get") and "FMUstate" not in name
                                    and "Derivatives" not in name and "Status" not in name):
            acc, key, clock = self._acc, ("doStep" if name == "fmi2DoStep" else "setget"), time.perf_counter

            def timed(*a):
                t = clock()
                r = f(*a)
                acc[key] += clock() - t
                acc[key + "_n"] += 1
                return r

            return timed
        return f


def _probe(sc, fmu_dir, alg) -> dict:
    """One instrumented co-simulation run: time per step in FMI calls, core steps, master."""
    from fmpy.fmi2 import FMU2Slave

    from fobiped_fmu.cosim import Master
    from fobiped_fmu.loop.fmu_system import system_from_scenario

    acc = {"setget": 0.0, "setget_n": 0, "doStep": 0.0, "doStep_n": 0, "core": 0.0}
    orig = FMU2Slave.instantiate

    def instantiate(self, *a, **k):
        r = orig(self, *a, **k)
        self.dll = _TimedDll(self.dll, acc)
        return r

    FMU2Slave.instantiate = instantiate
    try:
        with Master(system_from_scenario(sc, fmu_dir), step=sc.step, t0=sc.start, algorithm=alg) as m:
            # the FMU instances live in this process: time their cores' step bodies
            clock = time.perf_counter
            for obj in gc.get_objects():
                core = getattr(obj, "_core", None) if any(
                    c.__name__ == "CoreSlave" for c in type(obj).__mro__) else None
                if core is not None:
                    def timed(*a, _f=core.step):
                        t = clock()
                        try:
                            return _f(*a)
                        finally:
                            acc["core"] += clock() - t
                    core.step = timed
            for key in acc:
                acc[key] = 0 * acc[key]
            res = m.run(sc.stop)
    finally:
        FMU2Slave.instantiate = orig
    steps = max(res.steps, 1)
    total = res.wall_time_s
    calls = acc["setget"] + acc["doStep"]
    return {"total_us": total / steps * 1e6, "fmi_us": (calls - acc["core"]) / steps * 1e6,
            "core_us": acc["core"] / steps * 1e6, "master_us": (total - calls) / steps * 1e6,
            "setget_per_step": acc["setget_n"] / steps, "dostep_per_step": acc["doStep_n"] / steps}


def child(argv) -> int:
    """One measurement in this tree: prints {"wall", "t_sim"[, "probe"]} as JSON."""
    _baseline.check_child_tree()
    robot, loop, stop, fmu_dir, probe = argv[0], argv[1], float(argv[2]), argv[3], argv[4] == "1"
    from fobiped_fmu.scenario.file import load_scenario

    sc = load_scenario(CASES[robot], {"time.stop": stop})
    if loop == "reference":
        from fobiped_fmu.loop.reference import run_reference

        ref = run_reference(sc)
        out = {"wall": ref.wall_time_s, "t_sim": float(ref.time[-1] - ref.time[0])}
    else:
        wall, t_sim = _cosim(sc, fmu_dir, loop)
        out = {"wall": wall, "t_sim": t_sim}
        if probe:
            out["probe"] = _probe(sc, fmu_dir, loop)
    print(json.dumps(out))
    return 0


def fmu_names_child(argv) -> int:
    _baseline.check_child_tree()
    from fobiped_fmu.scenario.file import load_scenario
    from fobiped_fmu.loop.fmu_system import fmu_names

    names = []
    for robot in argv[0].split(","):
        names += list(fmu_names(load_scenario(CASES[robot], {"time.stop": 0.1})).values())
    print(json.dumps(sorted(set(names))))
    return 0


def compare(args, algs) -> int:
    robots = args.robots.split(",")
    loops = ["reference", *algs]
    work = _baseline.working_tree()
    script = _baseline.ROOT / "benchmarks" / "cosim.py"
    with _baseline.baseline_tree(args.baseline) as base:
        trees = (base, work)
        for tree in trees:
            names = _baseline.run_child(tree, script, ["names", args.robots])
            _baseline.build_fmus(tree, names)
        measurements = [(r, lp) for r in robots for lp in loops]

        def measure(tree, m, rep):
            robot, loop = m
            return _baseline.run_child(tree, script, [robot, loop, str(args.stop), str(tree.fmu_dir),
                                                      "1" if rep == 0 and loop != "reference" else "0"])

        res = _baseline.interleaved(trees, args.repeat, measurements, measure)
    print(f"\nwall time per simulated second (s/s), median of {args.repeat} (min-max), "
          f"stop {args.stop} s; baseline {base.label} vs {work.label}")
    print(f"{'robot':9s} {'loop':13s} {base.label[:16]:>16s} {'(min-max)':>13s} {'work':>8s} {'(min-max)':>13s} "
          f"{'speed-up':>8s} {'(min-max)':>11s} {'x realtime':>10s}")
    for robot in robots:
        for loop in loops:
            b = [x["wall"] / x["t_sim"] for x in res[(base.label, (robot, loop))]]
            w = [x["wall"] / x["t_sim"] for x in res[(work.label, (robot, loop))]]
            bm, bs = _baseline.median_spread(b)
            wm, ws = _baseline.median_spread(w)
            sm, ss = _baseline.median_spread(_baseline.speedups(b, w), "{:.2f}")
            print(f"{robot:9s} {loop:13s} {bm:16.3f} {bs:>13s} {wm:8.3f} {ws:>13s} {sm:8.2f} {ss:>11s} "
                  f"{1 / wm:10.1f}")
    print("\nco-simulation step split (one instrumented run each, us per macro step; FMI = time in "
          "fmi2Set*/Get*/DoStep ctypes calls minus the core step bodies)")
    print(f"{'robot':9s} {'loop':13s} {'tree':16s} {'step':>8s} {'FMI':>8s} {'core':>8s} {'master':>8s} "
          f"{'FMI share':>9s} {'set/get':>7s} {'doStep':>6s}  (calls per step)")
    for robot in robots:
        for loop in algs:
            for tree in trees:
                p = res[(tree.label, (robot, loop))][0].get("probe")
                if p:
                    print(f"{robot:9s} {loop:13s} {tree.label[:16]:16s} {p['total_us']:8.1f} {p['fmi_us']:8.1f} "
                          f"{p['core_us']:8.1f} {p['master_us']:8.1f} {p['fmi_us'] / p['total_us']:9.1%} "
                          f"{p['setget_per_step']:7.1f} {p['dostep_per_step']:6.1f}")
    if "gauss-seidel" in algs:
        print("\ngoals (working tree, Gauss-Seidel, real-time factor = simulated s / wall s):")
        for robot in robots:
            w = statistics.median(x["wall"] / x["t_sim"] for x in res[(work.label, (robot, "gauss-seidel"))])
            print(f"  {robot:9s} {1 / w:6.1f}x real time (goal >= {GOALS[robot]:.0f}x): "
                  f"{'met' if 1 / w >= GOALS[robot] else 'NOT met'}")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == [_baseline.CHILD_FLAG]:
        return fmu_names_child(argv[2:]) if argv[1:2] == ["names"] else child(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=3.0, help="simulated seconds per run (default 3)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions (default 3)")
    ap.add_argument("--fmu-dir", default=None)
    ap.add_argument("--robots", default="two_link,rabbit")
    ap.add_argument("--fmus", default="python", help="FMU kinds, comma-separated: python, native (default python)")
    ap.add_argument("--native-dir", default=None, help="folder of the native FMUs (default fmus/native)")
    ap.add_argument("--plans", default="c", help="master step plans, comma-separated: c, python (default c; "
                    "c falls back to python where no compiler is found)")
    ap.add_argument("--algorithms", default=",".join(ALGS))
    ap.add_argument("--baseline", metavar="REV", default=None,
                    help="also measure git revision REV (temporary worktree, its own FMUs), interleaved")
    args = ap.parse_args(argv)
    algs = args.algorithms.split(",")
    if args.baseline:
        if args.fmu_dir:
            ap.error("--fmu-dir does not go with --baseline (each tree uses its own fmus/)")
        return compare(args, algs)
    return interleaved_kinds(args, algs)


def interleaved_kinds(args, algs) -> int:
    """The table of the working tree: reference, then every algorithm x FMU kind x plan, per repetition."""
    from fobiped_fmu.loop.fmu_system import fmu_names
    from fobiped_fmu.loop.reference import run_reference
    from fobiped_fmu.scenario.file import load_scenario

    kinds = args.fmus.split(",")
    plans = args.plans.split(",")
    runs = [(a, k, p) for a in algs for k in kinds for p in plans]
    rows = []
    for robot in args.robots.split(","):
        sc = load_scenario(CASES[robot], {"time.stop": args.stop})
        names = list(fmu_names(sc).values())
        dirs = {k: _fmu_folder(names, k, args.fmu_dir, args.native_dir) for k in kinds}
        per = {r: [] for r in [("reference", "", ""), *runs]}
        cpu = {r: [] for r in per}
        ratio = {r: [] for r in runs}
        t_sim, plan_seen = {}, {}
        for _ in range(args.repeat):
            c0 = time.process_time()
            ref = run_reference(sc)
            ref_key = ("reference", "", "")
            t_sim[ref_key] = float(ref.time[-1] - ref.time[0])
            per_ref = ref.wall_time_s / t_sim[ref_key]
            per[ref_key].append(per_ref)
            cpu[ref_key].append((time.process_time() - c0) / max(len(ref.time) - 1, 1))  # (includes setup)
            for r in runs:
                alg, kind, plan = r
                _plan_env(plan)
                wall, t_sim[r], c, plan_seen[r] = _cosim(sc, dirs[kind], alg, with_cpu=True)
                per[r].append(wall / t_sim[r])
                cpu[r].append(c)
                ratio[r].append(per[r][-1] / per_ref)
        _plan_env("c")
        for r in per:
            rat = ratio.get(r, [1.0])
            rows.append((robot, r, statistics.median(per[r]), _spread(per[r], "{:.4f}"), statistics.median(cpu[r]) * 1e6,
                         statistics.median(rat), _spread(rat, "{:.2f}"), t_sim[r], plan_seen.get(r, "")))
        # native / python in the same repetitions
        if "native" in kinds and "python" in kinds:
            for alg in algs:
                for plan in plans:
                    sp = [p / n for p, n in zip(per[(alg, "python", plan)], per[(alg, "native", plan)])]
                    rows.append((robot, ("python/native", alg, plan), statistics.median(sp), _spread(sp, "{:.1f}"),
                                 None, None, None, None, ""))
    print(f"stop {args.stop} s, median of {args.repeat} interleaved repetitions (min-max)")
    print(f"{'robot':9s} {'run':13s} {'fmus':7s} {'plan':6s} {'wall s / sim s':>15s} {'(min-max)':>15s} "
          f"{'x realtime':>10s} {'cpu us/step':>11s} {'x reference':>11s} {'(min-max)':>11s} {'sim s':>7s}")
    for robot, r, p, ps, c, rat, rs, t, seen in rows:
        if r[0] == "python/native":
            print(f"{robot:9s} {r[1]:13s} {'speed-up python -> native, plan ' + r[2]:30s} {p:8.1f}x {ps:>15s}")
            continue
        print(f"{robot:9s} {r[0]:13s} {r[1]:7s} {(seen or r[2]):6s} {p:15.4f} {ps:>15s} {1 / p:10.1f} {c:11.1f} "
              f"{rat:11.2f} {rs:>11s} {t:7.3f}")
    print("(the reference loop's cpu us/step includes building its blocks; its wall time is the stepping loop only)")
    if "gauss-seidel" in algs and "native" in kinds:
        print("\ngoals of issue 24 (native FMUs, Gauss-Seidel, real-time factor = simulated s / wall s, median):")
        for robot in args.robots.split(","):
            goal = NATIVE_GOALS[robot]
            for rb, r, p, *_ in rows:
                if rb == robot and r[:2] == ("gauss-seidel", "native"):
                    print(f"  {robot:9s} plan {r[2]:6s} {1 / p:6.1f}x real time (goal >= {goal:.0f}x): "
                          f"{'met' if 1 / p >= goal else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
