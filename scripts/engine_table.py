#!/usr/bin/env python3
"""Every paper case in every engine: our master (Gauss-Seidel, Jacobi) and the exported SSP in
libcosim and ecos, 10 s at 1 ms (issue: the loop works in any co-simulation engine).

    python3 scripts/engine_table.py [--cases two_link_fractional,...] [--stop 10] [--out docs/engines.md]

Per run: walks (no fall) and impacts, tracking RMSE per controlled joint over t >= 0.5 s (rad),
chattering index of fsmc.tau (RMS of tau_k - tau_(k-1) per joint, N m per sample, without 50 ms
after each impact, as in summary.json) and peak |tau| (N m),
and for the external engines the largest |q - q_ours| against our Jacobi run of the same package.
The engines record row k after the step ending at t_k, so their sampled outputs (gait.q_d,
fsmc.tau) are one row late: the RMSE pairs q at row k with q_d at row k + 1. Each engine runs in
its own process (fobiped_fmu.interop.engines.run_isolated). The package is the one for parallel engines
(fsmc.horizon = 1); the "fobiped-gauss-seidel" rows run that same package under Gauss-Seidel, where
the loop's latency is 0: they show what a horizon larger than the engine's latency does.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from _tables import finish  # noqa: E402  (scripts/_tables.py)

CASES = ("two_link_fractional", "two_link_no_estimate", "two_link_adaptive",
         "rabbit_robustness_adaptive", "rabbit_robustness_fractional")


def main(argv=None) -> int:
    from fobiped_fmu.interop.engines import run_isolated
    from fobiped_fmu.scenario.file import load_scenario
    from fobiped_fmu.interop.ssp import export_ssp
    from fobiped_fmu.loop.fmu_system import robot_layout

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--stop", type=float, default=10.0)
    ap.add_argument("--fmu-dir", default=None)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    lines = ["| case | engine | walks (impacts) | RMSE per joint [rad] | chattering [N m/sample] | "
             "peak abs(tau) [N m] | max abs(q - q_ours) [rad] |", "|---|---|---|---|---|---|---|"]
    t_all = time.perf_counter()
    for case in args.cases.split(","):
        lay = robot_layout(load_scenario(case).robot)
        ctrl = [c + 1 for c in lay.controlled]
        rec = ([f"plant.q[{j}]" for j in range(1, lay.n + 1)] + [f"gait.q_d[{i}]" for i in range(1, lay.m + 1)]
               + [f"fsmc.tau[{i}]" for i in range(1, lay.m + 1)] + ["plant.impact_count"])
        with tempfile.TemporaryDirectory() as tmp:
            ssp = export_ssp(case, Path(tmp) / f"{case}.ssp", fmu_dir=args.fmu_dir)
            runs = {}
            for eng in ("fobiped-gauss-seidel", "fobiped-jacobi", "libcosim", "ecos"):
                t0 = time.perf_counter()
                runs[eng] = run_isolated(eng, ssp, 1e-3, args.stop, rec + (["plant.fallen"] if eng != "libcosim" else []))
                print(f"{case} {eng}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        ours = runs["fobiped-jacobi"]
        for eng, r in runs.items():
            shift = 0 if eng.startswith("fobiped") else 1
            q = np.column_stack([r.columns[f"plant.q[{c}]"] for c in ctrl])
            qd = np.column_stack([r.columns[f"gait.q_d[{i}]"] for i in range(1, lay.m + 1)])
            e = q[:len(q) - shift] - qd[shift:]
            sel = r.time[:len(e)] >= 0.5
            rmse = np.sqrt(np.mean(e[sel] ** 2, axis=0))
            tau = np.column_stack([r.columns[f"fsmc.tau[{i}]"] for i in range(1, lay.m + 1)])
            keep = r.time >= 0.5            # the chattering index's samples: 50 ms after each impact out
            for k in np.flatnonzero(np.diff(r.columns["plant.impact_count"]) != 0) + 1:
                keep[k:k + 50 + shift] = False
            chat = np.sqrt(np.mean(np.diff(tau, axis=0)[keep[1:]] ** 2, axis=0))
            peak = np.max(np.abs(tau[r.time >= 0.5]), axis=0)
            qall = np.column_stack([r.columns[f"plant.q[{j}]"] for j in range(1, lay.n + 1)])
            qo = np.column_stack([ours.columns[f"plant.q[{j}]"] for j in range(1, lay.n + 1)])
            moving = np.flatnonzero(np.any(qall[1:] != qall[:-1], axis=1))
            fallen = len(moving) == 0 or moving[-1] + 2 < len(r.time)
            dq = "-" if eng.startswith("fobiped") else f"{float(np.max(np.abs(qall - qo))):.1e}"
            walks = ("no, falls" if fallen else "yes") + f" ({int(r.columns['plant.impact_count'][-1])})"
            lines.append(f"| {case} | {eng} | {walks} | {' / '.join(f'{x:.2e}' for x in rmse)} | "
                         f"{' / '.join(f'{x:.2f}' for x in chat)} | {' / '.join(f'{x:.0f}' for x in peak)} | {dq} |")
    return finish(lines, f"{args.stop:g} s runs at 1 ms", time.perf_counter() - t_all, "engine_table.py", argv, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
