#!/usr/bin/env python3
"""Wall time per simulated second: reference loop vs the co-simulation algorithms, in one run.

    python benchmarks/cosim.py [--stop T] [--repeat R] [--fmu-dir DIR] [--robots two_link,rabbit]
                               [--algorithms gauss-seidel,jacobi,event-sync]

For the two-link and RABBIT paper scenarios (two_link_fractional, rabbit_adaptive; h = 1 ms), runs
the monolithic reference loop and the fmpy master with each algorithm on the same scenario, all in
this process (a new Master per run), and prints wall time per simulated second (stepping loop
only, FMU loading excluded) and the ratio co-simulation / reference. Each repetition runs the
reference and then every algorithm, and each ratio is taken against that repetition's reference,
so that load from other processes on a shared machine affects both sides alike; the table shows
the median over the repetitions and the spread (min - max). A run that stops early (fall) is
reported per simulated second of what it ran. Goals: Gauss-Seidel within 1.3x of the reference
and faster than real time (< 1 s/s).
"""

import argparse
import gc
import statistics
import sys

from fobiped_fmu.api import ensure_fmus
from fobiped_fmu.cosim import Master
from fobiped_fmu.reference import run_reference
from fobiped_fmu.scenario import load_scenario
from fobiped_fmu.systems import fmu_names, system_from_scenario

CASES = {"two_link": "two_link_fractional", "rabbit": "rabbit_adaptive"}
ALGS = ("gauss-seidel", "jacobi", "event-sync")


def _cosim(sc, fmu_dir, alg):
    with Master(system_from_scenario(sc, fmu_dir), step=sc.step, t0=sc.start, algorithm=alg) as m:
        res = m.run(sc.stop)
    gc.collect()
    return res.wall_time_s, float(res.time[-1] - res.time[0])


def _spread(values, fmt):
    return f"{fmt.format(min(values))}-{fmt.format(max(values))}" if len(values) > 1 else ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=3.0, help="simulated seconds per run (default 3)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions (default 3)")
    ap.add_argument("--fmu-dir", default=None)
    ap.add_argument("--robots", default="two_link,rabbit")
    ap.add_argument("--algorithms", default=",".join(ALGS))
    args = ap.parse_args(argv)
    algs = args.algorithms.split(",")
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
