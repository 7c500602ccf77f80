"""Two-link walker report: the paper's claims measured on the monolithic reference loop.

    python scripts/two_link_report.py [--no-policies] [--no-sweep] [--json out.json]

Prints, for two_link_fractional (+ its kappa_minus variant), two_link_no_estimate and
two_link_adaptive: position RMSE per joint over the metrics window [0.5, 10] s, velocity-error RMS
inside / outside the disturbance windows, estimator error RMS against RMS(S d) (50 ms after each
impact excluded), peak |tau|, impacts; then the three memory policies compared (all blocks with the
same policy) and the FOPID alpha sweep (settling time 2 %, undershoot, steady error).
"""

from __future__ import annotations

import argparse
import json
import time

from fobiped_fmu.loop.reference import run_fopid_sweep, run_reference

CASES = ["two_link_fractional", "two_link_fractional:kappa_minus", "two_link_no_estimate", "two_link_adaptive"]


def _fmt(d, spec=".2e"):
    return "—" if d is None else " ".join(f"{v:{spec}}" for v in d.values())


def summary_line(name, s):
    return (f"{name:34s} rmse[rad] {_fmt(s['rmse'])} | ve_in[rad/s] {_fmt(s['velocity_error_rms_in_windows'], '.4f')}"
            f" | ve_out {_fmt(s['velocity_error_rms_outside'], '.4f')} | est_err {_fmt(s['estimator_error_rms'], '.3f')}"
            f" vs RMS(Sd) {_fmt(s['disturbance_rms'], '.3f')} | peak|tau| {_fmt(s['peak_tau'], '.1f')}"
            f" | impacts {s['n_impacts']} fallen {s['fallen']}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-policies", action="store_true")
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = {"cases": {}, "policies": {}, "sweep": None}
    print("== closed loop (default memory policy) ==")
    for name in CASES:
        t0 = time.perf_counter()
        s = run_reference(name).summary
        out["cases"][name] = s
        print(summary_line(name, s), f"({time.perf_counter() - t0:.1f} s)", flush=True)
    if not a.no_policies:
        print("\n== memory policy at impacts (fopid, fsmc, estimator all the same) ==")
        for name in ("two_link_fractional", "two_link_adaptive", "two_link_no_estimate"):
            for pol in ("keep", "relabel", "reset"):
                ov = {"fopid.memory_policy": pol, "fsmc.memory_policy": pol}
                if "no_estimate" not in name:
                    ov["estimator_params.memory_policy"] = pol
                s = run_reference(name, overrides=ov).summary
                out["policies"][f"{name}/{pol}"] = s
                print(summary_line(f"{name} [{pol}]", s), flush=True)
    if not a.no_sweep:
        print("\n== FOPID alpha sweep: edot = -(Kp e + Kd D^a e + Ki D^-a e), Kp 5, Kd 1.5, Ki 2.5, e(0) = 1 ==")
        sw = run_fopid_sweep("fopid_alpha_sweep")
        out["sweep"] = sw["rows"]
        print(f"{'alpha':>6} {'settling 2% [s]':>16} {'undershoot':>11} {'steady |e| (last 1 s)':>22} {'e(10 s)':>10}")
        for r in sw["rows"]:
            print(f"{r['alpha']:6.2f} {r['settling_time']:16.3f} {r['undershoot']:11.4f} {r['steady_error']:22.5f}"
                  f" {r['final_error']:10.5f}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=str)
    return out


if __name__ == "__main__":
    main()
