#!/usr/bin/env python3
"""Latency table (issue: the loop in any engine): the paper cases with 0, 1, 2, 3, 5 samples of added
actuator latency at h = 1 ms, under Gauss-Seidel and Jacobi stepping, new default law and printed law.

    python3 scripts/latency_table.py [--jobs 2] [--cases two_link_fractional,...] [--latencies 0,1,2,3,5]
                                     [--stop 10] [--fmu] [--out docs/latency.md]

Each row is one 10 s run: walks (no fall, and the number of impacts), RMSE of the controlled joints
(rad) over the metrics window, chattering index (RMS of tau_k - tau_(k-1), N m per sample, without
50 ms after each impact) and peak |tau| (N m). Runs use the monolithic loop with the parallel
stepping emulated (``run_reference(algorithm="jacobi")``), which equals the FMU co-simulation bit
for bit (tests/loop/test_latency.py); ``--fmu`` runs the FMUs through the fmpy master instead.
The "printed" rows switch the departures off: fopid.Tf = 0, fsmc.Phi = 0, fsmc.horizon = 0.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from _tables import finish  # noqa: E402  (scripts/_tables.py)

CASES = ("two_link_fractional", "two_link_adaptive", "two_link_no_estimate",
         "rabbit_robustness_fractional", "rabbit_robustness_adaptive")
PRINTED = {"fopid.Tf": 0.0, "fsmc.Phi": 0.0, "fsmc.horizon": 0}


def one(job):
    case, alg, latency, law, stop, fmu, extra = job
    import fobiped_fmu
    ov = {"time.stop": stop, "cosim.latency": latency, **extra, **(PRINTED if law == "printed" else {})}
    t0 = time.perf_counter()
    try:
        if fmu:
            res = fobiped_fmu.run(case, overrides=ov, algorithm=alg)
        else:
            from fobiped_fmu.loop.reference import run_reference
            res = run_reference(case, overrides=ov, algorithm=alg)
        s = res.summary
        return {"case": case, "alg": alg, "latency": latency, "law": law, "fallen": s["fallen"],
                "impacts": s["n_impacts"], "t_end": float(res.time[-1]), "rmse": s["rmse"],
                "chatter": (s.get("chattering") or {}).get("rms_dtau"), "peak": s["peak_tau"],
                "wall": time.perf_counter() - t0, "error": ""}
    except Exception as exc:   # a diverging run is a row, not a crash of the table
        return {"case": case, "alg": alg, "latency": latency, "law": law, "fallen": True, "impacts": 0,
                "t_end": float("nan"), "rmse": {}, "chatter": None, "peak": {}, "wall": time.perf_counter() - t0,
                "error": f"{type(exc).__name__}: {exc}"[:120]}


def fmt(d, digits=2, kind="e"):
    if not d:
        return "-"
    return " / ".join((f"{v:.{digits}e}" if kind == "e" else f"{v:.{digits}f}" if v < 1e4 else f"{v:.1e}")
                      for v in d.values())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--latencies", default="0,1,2,3,5")
    ap.add_argument("--algorithms", default="gauss-seidel,jacobi")
    ap.add_argument("--printed", action="store_true", help="also the printed law at every latency "
                    "(default: the printed law at latency 0 only)")
    ap.add_argument("--stop", type=float, default=10.0)
    ap.add_argument("--fmu", action="store_true", help="run the FMUs through the fmpy master")
    ap.add_argument("--out", help="also write the Markdown table to this file")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override for every default-law run, e.g. fsmc.horizon=0 (TOML value)")
    args = ap.parse_args(argv)
    import tomllib
    extra = {k: tomllib.loads(f"v = {v}")["v"] for k, v in (item.split("=", 1) for item in args.set)}
    lats = [int(x) for x in args.latencies.split(",")]
    jobs = []
    for case in args.cases.split(","):
        for alg in args.algorithms.split(","):
            for lat in lats:
                jobs.append((case, alg, lat, "default", args.stop, args.fmu, extra))
                if args.printed or lat == 0:
                    jobs.append((case, alg, lat, "printed", args.stop, args.fmu, {}))
    t0 = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(max_workers=args.jobs) as ex:
        for i, r in enumerate(ex.map(one, jobs), 1):
            rows.append(r)
            print(f"[{i}/{len(jobs)}] {r['case']} {r['alg']} L={r['latency']} {r['law']}: "
                  f"{'FALLS' if r['fallen'] else 'walks'} ({r['wall']:.0f} s)", file=sys.stderr, flush=True)
    lines = [f"Added actuator latency L (samples of h = 1 ms) between fsmc.tau and plant.tau; {args.stop:g} s runs; "
             f"{'FMU co-simulation' if args.fmu else 'monolithic loop (= FMU co-simulation bit for bit)'}. "
             "Jacobi adds one more sample on every feedthrough path. RMSE per controlled joint (rad), "
             "chattering per joint (N m per sample), peak |tau| per joint (N m).", "",
             "| case | stepping | L | law | walks (impacts) | RMSE | chattering | peak abs(tau) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        walks = (f"no, falls by t = {r['t_end']:.3f} s" if r["fallen"] else f"yes ({r['impacts']})") \
            + (f" [{r['error']}]" if r["error"] else "")
        law = r["law"] + (" " + " ".join(args.set) if r["law"] == "default" and args.set else "")
        lines.append(f"| {r['case']} | {r['alg']} | {r['latency']} | {law} | {walks} | {fmt(r['rmse'])} | "
                     f"{fmt(r['chatter'], 2, 'f')} | {fmt(r['peak'], 0, 'f')} |")
    return finish(lines, f"{len(rows)} runs", time.perf_counter() - t0, "latency_table.py", argv, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
