#!/usr/bin/env python3
"""Wall time of a study with native FMUs against pythonfmu FMUs, one after the other in one run.

    python3 benchmarks/study_kinds.py [--study two_link_robustness] [--kinds native,python]
                                      [--workers 2]

Runs ``fobiped_fmu.sweep(study, fmus=KIND, plots=False)`` once per kind, each into its own
temporary folder, on one LocalCluster of ``--workers`` processes started beforehand (its start-up
is not in the figures), and prints per kind the study's wall time, the runs' own wall time summed
over the runs (the ``wall_time_s`` column), how many runs finished, and the ratio to the first
kind. The FMUs of each kind are built beforehand if missing (not timed). A 90-run study is
minutes long, so the kinds are not interleaved: quote the machine's load (printed before and
after).
"""

from __future__ import annotations

import argparse
import csv
import os
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="two_link_robustness")
    ap.add_argument("--kinds", default="native,python")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    from distributed import Client

    from fobiped_fmu.app.study import local_cluster, sweep

    print(f"load average before: {os.getloadavg()}", flush=True)
    rows = []
    with local_cluster(args.workers) as cluster, Client(cluster) as client:
        for kind in args.kinds.split(","):
            with tempfile.TemporaryDirectory(prefix=f"study_{kind}_") as tmp:
                t0 = time.perf_counter()
                sweep(args.study, client=client, out_dir=tmp, fmus=kind, plots=False)
                wall = time.perf_counter() - t0
                with open(Path(tmp) / "sweep.csv", newline="") as f:
                    table = list(csv.DictReader(f))
            runs_wall = sum(float(r.get("wall_time_s") or 0.0) for r in table)
            ok = sum(1 for r in table if not r.get("error"))
            rows.append((kind, wall, runs_wall, ok, len(table)))
            print(f"  {kind}: {wall:.1f} s ({ok}/{len(table)} runs without error)", flush=True)
    print(f"load average after: {os.getloadavg()}")
    base = rows[0][1]
    print(f"\n{args.study}, {args.workers} workers")
    print(f"{'fmus':8s} {'study wall s':>12s} {'sum of runs s':>13s} {'runs ok':>8s} {'x ' + rows[0][0]:>10s}")
    for kind, wall, runs_wall, ok, n in rows:
        print(f"{kind:8s} {wall:12.1f} {runs_wall:13.1f} {ok:>4d}/{n:<3d} {wall / base:10.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
