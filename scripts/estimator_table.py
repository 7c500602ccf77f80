#!/usr/bin/env python3
"""Disturbance reconstruction table (issue: both estimators estimate what the loop needs).

    python3 scripts/estimator_table.py [--jobs 2] [--stop 10] [--out docs/estimators.md]

For the two-link and RABBIT paper cases, both estimators, each with the new rules and with the
printed/previous ones side by side:
* adaptive ``target``: "sliding" (estimates P d, docs/equations.md §4a) or "Sd" (the printed law);
* ``fsmc.estimate_policy``: the estimate used at the impact sample follows the memory policy
  (true) or is the estimator's pre-impact output (false: the behaviour before).
Columns: RMSE of joints 1 / 4 (two-link: 1 / 2) over [0.5, 10] s (rad); estimator error RMS against
the target P d and against S d per channel (N m; 50 ms after each impact excluded), the target's RMS;
reconstruction time per disturbance window (s until |P d - d_hat| stays below 10 % of the amplitude
up to the window's end; "never" if it does not); peak |tau| (N m). Monolithic reference loop
(= the FMU co-simulation bit for bit under Gauss-Seidel).
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from _tables import finish  # noqa: E402  (scripts/_tables.py)

ROWS = [
    ("two_link_fractional", "fractional", {}),
    ("two_link_fractional", "fractional, pre-impact estimate at the impact sample", {"fsmc.estimate_policy": False}),
    ("two_link_adaptive", "adaptive (P d = S d here)", {}),
    ("two_link_adaptive", "adaptive, pre-impact estimate at the impact sample", {"fsmc.estimate_policy": False}),
    ("rabbit_robustness_fractional", "fractional", {}),
    ("rabbit_robustness_fractional", "fractional, pre-impact estimate at the impact sample", {"fsmc.estimate_policy": False}),
    ("rabbit_robustness_adaptive", "adaptive, target P d", {}),
    ("rabbit_robustness_adaptive", "adaptive, printed law (target S d)", {"estimator_params.target": "Sd"}),
    ("rabbit_robustness_adaptive", "adaptive P d, pre-impact estimate at the impact sample", {"fsmc.estimate_policy": False}),
    ("rabbit_robustness_adaptive", "adaptive S d, pre-impact estimate (both as before)",
     {"estimator_params.target": "Sd", "fsmc.estimate_policy": False}),
]


def one(job):
    case, label, ov, stop = job
    from fobiped_fmu.reference import run_reference
    t0 = time.perf_counter()
    s = run_reference(case, overrides={**ov, "time.stop": stop}).summary
    return case, label, s, time.perf_counter() - t0


def f(d, fmt="{:.3g}"):
    return "-" if not d else " / ".join(fmt.format(v) for v in d.values())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--stop", type=float, default=10.0)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    jobs = [(c, l, o, args.stop) for c, l, o in ROWS]
    lines = ["| case | estimator | RMSE [rad] | error vs P d [N m] | RMS of P d [N m] | error vs S d [N m] | "
             "reconstruction [s] | peak abs(tau) [N m] |", "|---|---|---|---|---|---|---|---|"]
    t_all = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as ex:
        for case, label, s, wall in ex.map(one, jobs):
            print(f"{case} / {label}: {wall:.0f} s", file=sys.stderr, flush=True)
            rm = s["rmse"]
            rmse = f({k: rm[k] for k in (("1", "4") if "4" in rm else ("1", "2"))}, "{:.2e}")
            rec = " / ".join("never" if r["time"] is None else f"{r['time']:.2f}" for r in s["reconstruction_time"] or [])
            lines.append(f"| {case} | {label} | {rmse} | {f(s['estimator_error_rms'])} | {f(s['target_rms'])} | "
                         f"{f(s['estimator_error_rms_Sd'])} | {rec} | {f(s['peak_tau'], '{:.0f}')} |")
    return finish(lines, f"{len(jobs)} runs of {args.stop:g} s", time.perf_counter() - t_all, "estimator_table.py", argv, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
