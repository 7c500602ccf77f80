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
up to the window's end; "never" if it does not); peak |tau| (N m); the error as % of the target's
RMS (the goal: <= 20 % on RABBIT), and beside it the error of an *ideal* first-order lag of the
estimator's rate (K_e1 or 1/rho) fed the run's exact target: the floor of a lag estimator.
The last four rows raise the estimators' bandwidth above the paper's gains (measured, not
adopted). Monolithic reference loop (= the FMU co-simulation bit for bit under Gauss-Seidel).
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
    # the estimators' bandwidth (a departure from the paper's gains, measured, not adopted)
    ("rabbit_robustness_adaptive", "adaptive P d, K_e1 = 25 /s (paper: 12.5)", {"estimator_params.Ke1": 25.0}),
    ("rabbit_robustness_adaptive", "adaptive P d, variant fast_estimator (K_e1 = 50 /s)", {"variant": "fast_estimator"}),
    ("rabbit_robustness_fractional", "fractional, rho = 0.05 s (paper: 0.1)", {"estimator_params.rho": 0.05}),
    ("rabbit_robustness_fractional", "fractional, variant fast_estimator (rho = 0.025 s)", {"variant": "fast_estimator"}),
]


def one(job):
    case, label, ov, stop = job
    from fobiped_fmu.app.api import resolve_scenario
    from fobiped_fmu.results.metrics import lag_floor
    from fobiped_fmu.loop.reference import run_reference
    t0 = time.perf_counter()
    ov = dict(ov)
    variant = ov.pop("variant", None)
    res = run_reference(resolve_scenario(case, {**ov, "time.stop": stop}, variant))
    floor = lag_floor(res) if res.scenario.robot == "rabbit" else None  # at the estimator's rate
    return case, label, res.summary, floor, time.perf_counter() - t0


def f(d, fmt="{:.3g}"):
    return "-" if not d else " / ".join(fmt.format(v) for v in d.values())


def pct(s) -> str:
    """Estimator error as % of the target's RMS per channel (the issue's goal: <= 20 % on RABBIT)."""
    e, r = s["estimator_error_rms"], s["target_rms"]
    return " / ".join(f"{100.0 * e[k] / r[k]:.0f}" for k in e) if e else "-"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--stop", type=float, default=10.0)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    jobs = [(c, l, o, args.stop) for c, l, o in ROWS]
    lines = ["| case | estimator | RMSE [rad] | error vs P d [N m] | RMS of P d [N m] | error vs S d [N m] | "
             "reconstruction [s] | peak abs(tau) [N m] | error / RMS of P d [%] | ideal lag's error [%] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    t_all = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as ex:
        for case, label, s, floor, wall in ex.map(one, jobs):
            print(f"{case} / {label}: {wall:.0f} s", file=sys.stderr, flush=True)
            rm = s["rmse"]
            rmse = f({k: rm[k] for k in (("1", "4") if "4" in rm else ("1", "2"))}, "{:.2e}")
            rec = " / ".join("never" if r["time"] is None else f"{r['time']:.2f}" for r in s["reconstruction_time"] or [])
            lines.append(f"| {case} | {label} | {rmse} | {f(s['estimator_error_rms'])} | {f(s['target_rms'])} | "
                         f"{f(s['estimator_error_rms_Sd'])} | {rec} | {f(s['peak_tau'], '{:.0f}')} | "
                         f"{pct(s)} | {'-' if floor is None else ' / '.join(f'{v:.0f}' for v in floor)} |")
    return finish(lines, f"{len(jobs)} runs of {args.stop:g} s", time.perf_counter() - t_all, "estimator_table.py", argv, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
