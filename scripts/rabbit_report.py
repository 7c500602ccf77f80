#!/usr/bin/env python3
"""RABBIT closed-loop report: run the rabbit_* scenarios through the reference loop and tabulate.

For each case (and its variants): RMSE of joints 1 and 4 (rad, over the scenario's metrics window)
beside the paper's robustness figures (adaptive 0.0106 / 0.0139, fractional 0.0461 / 0.0395),
estimator error RMS (N m, all channels), peak |tau| (N m), number of steps, step times (s), worst
friction ratio |impulse_t| / impulse_n over the impacts, and whether the robot fell.

    python3 scripts/rabbit_report.py                      # every case, table on stdout
    python3 scripts/rabbit_report.py --cases rabbit_adaptive --json report.json
    python3 scripts/rabbit_report.py --jobs 2             # cases in parallel processes
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

CASES = ("rabbit_no_disturbance", "rabbit_adaptive", "rabbit_no_estimate", "rabbit_fractional",
         "rabbit_robustness_adaptive", "rabbit_robustness_fractional")
PAPER = {"rabbit_robustness_adaptive": (0.0106, 0.0139), "rabbit_robustness_fractional": (0.0461, 0.0395)}


def _peak(v) -> float:
    vals = list(v.values()) if isinstance(v, dict) else np.atleast_1d(v)
    vals = [float(x) for x in vals if x is not None]
    return max(vals) if vals else float("nan")


def run_case(name: str, variant: str | None = None) -> dict:
    from fobiped_fmu.reference import run_reference
    from fobiped_fmu.scenario import load_scenario

    sc = load_scenario(name)
    if variant is not None:
        sc = sc.variant(variant)
    res = run_reference(sc)
    col = res.columns
    summ = res.summary
    lt = np.asarray(col["plant.last_impact_time"], dtype=float)
    idx = np.nonzero(np.diff(lt) != 0.0)[0] + 1
    impacts = lt[idx]
    fn = np.asarray(col["plant.impulse_n"], dtype=float)[idx]
    ft = np.asarray(col["plant.impulse_t"], dtype=float)[idx]
    ratio = np.abs(ft) / np.where(fn > 0, fn, np.nan)
    steps = np.diff(np.concatenate([[sc.start], impacts]))
    est = summ.get("estimator_error_rms")
    est_all = None
    if est is not None:
        vals = np.array(list(est.values()) if isinstance(est, dict) else np.atleast_1d(est), dtype=float)
        est_all = float(np.sqrt(np.mean(vals ** 2)))
    rmse = summ["rmse"]
    return {
        "case": name + (f"[{variant}]" if variant else ""),
        "rmse_1": float(rmse["1"]), "rmse_4": float(rmse["4"]),
        "paper_1": PAPER.get(name, (None, None))[0], "paper_4": PAPER.get(name, (None, None))[1],
        "estimator_error_rms": est_all, "estimator_error_rms_channels": est,
        "peak_tau": _peak(summ["peak_tau"]), "steps": int(len(impacts)),
        "step_time_mean": float(steps.mean()) if len(steps) else None,
        "step_time_min": float(steps.min()) if len(steps) else None,
        "step_time_max": float(steps.max()) if len(steps) else None,
        "step_times": steps.tolist(),
        "worst_friction_ratio": float(np.nanmax(ratio)) if len(ratio) else None,
        "fallen": bool(summ.get("fallen", False)), "fall_reason": summ.get("fall_reason", ""),
        "t_end": float(res.time[-1]), "wall_time_s": float(summ.get("wall_time_s", float("nan"))),
    }


def _fmt(v, spec):
    width = int(spec.split(".")[0] or 0)
    return f"{'-':>{width}}" if v is None else format(v, spec)


def table(rows: list[dict]) -> str:
    head = (f"{'case':38s} {'RMSE1':>7s} {'RMSE4':>7s} {'paper1':>7s} {'paper4':>7s} {'est.err':>8s} "
            f"{'|tau|max':>8s} {'steps':>5s} {'T_step mean [min,max]':>24s} {'fric':>5s} {'fell':>5s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        ts = (f"{_fmt(r['step_time_mean'], '.3f')} [{_fmt(r['step_time_min'], '.3f')},"
              f"{_fmt(r['step_time_max'], '.3f')}]")
        lines.append(f"{r['case']:38s} {r['rmse_1']:7.4f} {r['rmse_4']:7.4f} {_fmt(r['paper_1'], '7.4f')} "
                     f"{_fmt(r['paper_4'], '7.4f')} {_fmt(r['estimator_error_rms'], '8.3f')} {r['peak_tau']:8.1f} "
                     f"{r['steps']:5d} {ts:>24s} {_fmt(r['worst_friction_ratio'], '5.3f')} "
                     f"{('yes@%.2f' % r['t_end']) if r['fallen'] else 'no':>5s}")
    return "\n".join(lines)


def verdict(rows: list[dict]) -> str:
    by = {r["case"]: r for r in rows}
    a, f = by.get("rabbit_robustness_adaptive"), by.get("rabbit_robustness_fractional")
    if not (a and f):
        return "adaptive vs fractional: robustness cases not run"
    if a["fallen"] or f["fallen"]:
        return "adaptive vs fractional: not comparable (a robustness run fell)"
    holds = a["rmse_1"] < f["rmse_1"] and a["rmse_4"] < f["rmse_4"]
    return (f"adaptive < fractional (joints 1 and 4): {'holds' if holds else 'does NOT hold'} "
            f"({a['rmse_1']:.4f} vs {f['rmse_1']:.4f}, {a['rmse_4']:.4f} vs {f['rmse_4']:.4f})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    ap.add_argument("--no-variants", action="store_true", help="skip the scenarios' [[variants]]")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", default="", help="write the rows to this JSON file")
    args = ap.parse_args(argv)
    from fobiped_fmu.scenario import load_scenario
    jobs = []
    for name in args.cases:
        jobs.append((name, None))
        if not args.no_variants:
            jobs += [(name, v.name) for v in load_scenario(name).variants]
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            rows = list(ex.map(run_case, *zip(*jobs)))
    else:
        rows = [run_case(*j) for j in jobs]
    print(table(rows))
    print(verdict(rows))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
