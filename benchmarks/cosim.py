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


def _cosim(sc, fmu_dir, alg):
    from fobiped_fmu.cosim import Master
    from fobiped_fmu.loop.fmu_system import system_from_scenario

    with Master(system_from_scenario(sc, fmu_dir), step=sc.step, t0=sc.start, algorithm=alg) as m:
        res = m.run(sc.stop)
    gc.collect()
    return res.wall_time_s, float(res.time[-1] - res.time[0])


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
    ap.add_argument("--algorithms", default=",".join(ALGS))
    ap.add_argument("--baseline", metavar="REV", default=None,
                    help="also measure git revision REV (temporary worktree, its own FMUs), interleaved")
    args = ap.parse_args(argv)
    algs = args.algorithms.split(",")
    if args.baseline:
        if args.fmu_dir:
            ap.error("--fmu-dir does not go with --baseline (each tree uses its own fmus/)")
        return compare(args, algs)
    from fobiped_fmu.app.api import ensure_fmus
    from fobiped_fmu.loop.reference import run_reference
    from fobiped_fmu.scenario.file import load_scenario
    from fobiped_fmu.loop.fmu_system import fmu_names

    rows = []
    for robot in args.robots.split(","):
        sc = load_scenario(CASES[robot], {"time.stop": args.stop})
        d = ensure_fmus(fmu_names(sc).values(), args.fmu_dir)
        per = {a: [] for a in ("reference", *algs)}
        ratio = {a: [] for a in algs}
        t_sim = {}
        for _ in range(args.repeat):
            ref = run_reference(sc)
            t_sim["reference"] = float(ref.time[-1] - ref.time[0])
            per_ref = ref.wall_time_s / t_sim["reference"]
            per["reference"].append(per_ref)
            for alg in algs:
                wall, t_sim[alg] = _cosim(sc, d, alg)
                per[alg].append(wall / t_sim[alg])
                ratio[alg].append(per[alg][-1] / per_ref)
        for a in ("reference", *algs):
            r = ratio.get(a, [1.0])
            rows.append((robot, a, statistics.median(per[a]), _spread(per[a], "{:.3f}"),
                         statistics.median(r), _spread(r, "{:.2f}"), t_sim[a]))
    print(f"{'robot':9s} {'run':13s} {'wall s / sim s':>15s} {'(min-max)':>13s} {'x reference':>12s} "
          f"{'(min-max)':>11s} {'simulated s':>12s}   median of {args.repeat}")
    for robot, alg, p, ps, r, rs, t in rows:
        print(f"{robot:9s} {alg:13s} {p:15.3f} {ps:>13s} {r:12.2f} {rs:>11s} {t:12.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
