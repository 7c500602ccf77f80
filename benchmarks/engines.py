#!/usr/bin/env python3
"""Per-step cost of each engine on the two-link paper system (two_link_fractional), in one run.

    python benchmarks/engines.py [--stop 3.0] [--fmu-dir DIR]

Exports the scenario's closed system as an .ssp (fobiped_fmu.interop.ssp) and runs it, each engine in its
own child process (fobiped_fmu.interop.engines.run_isolated), at 1 ms for --stop seconds (the walker falls
at 1.586 s under Jacobi; after that the plant holds its state but every FMU is still stepped, so
the cost per step stays representative). Stepping time only (no loading); every run records
plant.q[1], plant.q[2] at every step, except the row marked "no recording" (libcosim without its
time-series observer). Prints a Markdown table: engine, algorithm, us per step, x our Jacobi.
"""

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from fobiped_fmu.interop.engines import run_isolated  # noqa: E402
from fobiped_fmu.interop.ssp import export_ssp  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=3.0)
    ap.add_argument("--fmu-dir", default=None)
    args = ap.parse_args(argv)
    rec = ["plant.q[1]", "plant.q[2]"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ssp = export_ssp("two_link_fractional", Path(tmp) / "two_link.ssp", fmu_dir=args.fmu_dir)
        for engine, record, label in (("fobiped-jacobi", rec, "fobiped (fmpy master), Jacobi"),
                                      ("fobiped-gauss-seidel", rec, "fobiped (fmpy master), Gauss-Seidel"),
                                      ("libcosim", rec, "libcosim 0.0.6 (libcosimpy), fixed-step Jacobi, 1 worker thread"),
                                      ("libcosim", [], "libcosim, no recording"),
                                      ("ecos", rec, "ecos 0.7.2 (ecospy), Jacobi, Python step loop")):
            res = run_isolated(engine, ssp, 1e-3, args.stop, record)
            rows.append((label, res.per_step_us, res.info.get("load_s", float("nan"))))
            print(f"  {label}: {res.per_step_us:.0f} us/step", file=sys.stderr, flush=True)
    base = rows[0][1]
    print(f"two_link_fractional (6 FMUs incl. Disturbance2), h = 1 ms, {int(round(args.stop / 1e-3))} steps\n")
    print("| engine | us per step | x fobiped Jacobi | load + init (s) |")
    print("|---|---:|---:|---:|")
    for label, us, load in rows:
        print(f"| {label} | {us:.0f} | {us / base:.2f} | {load:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
