#!/usr/bin/env python3
"""Wall time per simulated second: reference loop vs the co-simulation algorithms, in one run.

    python benchmarks/cosim.py [--stop T] [--fmu-dir DIR] [--robots two_link,rabbit]

For the two-link and RABBIT paper scenarios (two_link_fractional, rabbit_adaptive; h = 1 ms), runs
the monolithic reference loop and the fmpy master with each algorithm on the same scenario and
prints wall time per simulated second (stepping loop only, FMU loading excluded) and the ratio
co-simulation / reference. Each co-simulation runs in its own child process (measured: a second
Master over the same FMUs in one process fails with "Failed to instantiate model"; reported). A run that stops early (fall) is reported per simulated second of what
it ran. Goals: Gauss-Seidel within 1.3x of the reference and faster than real time (< 1 s/s).
"""

import argparse
import os
import subprocess
import sys

from fobiped_fmu.api import ensure_fmus
from fobiped_fmu.cosim import Master
from fobiped_fmu.reference import run_reference
from fobiped_fmu.scenario import load_scenario
from fobiped_fmu.systems import fmu_names, system_from_scenario

CASES = {"two_link": "two_link_fractional", "rabbit": "rabbit_adaptive"}
ALGS = ("gauss-seidel", "jacobi", "event-sync")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=3.0, help="simulated seconds per run (default 3)")
    ap.add_argument("--fmu-dir", default=None)
    ap.add_argument("--robots", default="two_link,rabbit")
    ap.add_argument("--algorithms", default=",".join(ALGS))
    ap.add_argument("--one", nargs=2, metavar=("ROBOT", "ALGORITHM"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        robot, alg = args.one
        sc = load_scenario(CASES[robot], {"time.stop": args.stop})
        with Master(system_from_scenario(sc, args.fmu_dir), step=sc.step, t0=sc.start, algorithm=alg) as m:
            res = m.run(sc.stop)
        print(res.wall_time_s, res.time[-1] - res.time[0], flush=True)
        os._exit(0)   # see fobiped_fmu.cli.main: skip the exit-time GC crash after co-simulation
    rows = []
    for robot in args.robots.split(","):
        sc = load_scenario(CASES[robot], {"time.stop": args.stop})
        d = ensure_fmus(fmu_names(sc).values(), args.fmu_dir)
        ref = run_reference(sc)
        t_ref = ref.time[-1] - ref.time[0]
        per_ref = ref.wall_time_s / t_ref
        rows.append((robot, "reference", per_ref, 1.0, t_ref))
        for alg in args.algorithms.split(","):
            proc = subprocess.run([sys.executable, __file__, "--one", robot, alg, "--stop", str(args.stop),
                                   "--fmu-dir", str(d)], capture_output=True, text=True)
            if proc.returncode != 0:
                raise SystemExit(f"{robot} {alg} failed: {proc.stderr[-2000:]}")
            wall, t_sim = map(float, proc.stdout.split()[-2:])
            per = wall / t_sim
            rows.append((robot, alg, per, per / per_ref, t_sim))
    print(f"{'robot':9s} {'run':13s} {'wall s / sim s':>15s} {'x reference':>12s} {'simulated s':>12s}")
    for robot, alg, per, ratio, t_sim in rows:
        print(f"{robot:9s} {alg:13s} {per:15.3f} {ratio:12.2f} {t_sim:12.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
