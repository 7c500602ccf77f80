"""Benchmark of `fobiped sweep` on a LocalCluster: speed-up with workers, scheduling overhead per run.

    python3 benchmarks/sweep.py [--stop 3.0] [--runs 8] [--short 100]

1. ``--runs`` equal runs of two_link_fractional (``--stop`` s each, FMUs through the fmpy master)
   with 1 and with 2 worker processes: wall time of the whole study (cluster already started) and
   the speed-up T(1) / T(2).
2. ``--short`` very short runs (stop = 2 steps) on 1 worker: the scheduling overhead per run,
   (study wall time - the sum of the runs' own wall time in the worker) / runs, in ms; the runs'
   own time (FMU instantiation dominates) is printed too.

The cluster start-up (a few seconds) is timed apart and not in these figures. The machine is shared:
run it on a quiet machine and quote the load (printed).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from fobiped_fmu.app.study import local_cluster, sweep


def _study(name: str, stop: float, n: int) -> dict:
    return {"name": name, "scenario": "two_link_fractional",
            "set": {"metrics.window": [0.0, stop]},
            "grid": {"time.stop": [stop] * n}}     # n equal runs (same parameters, same key)


def timed_study(study: dict, workers: int, out: str) -> tuple[float, float, float, list]:
    from distributed import Client
    t = time.perf_counter()
    cluster = local_cluster(workers)
    client = Client(cluster)
    t_start = time.perf_counter() - t
    try:
        t = time.perf_counter()
        table = sweep(study, client=client, out_dir=out, plots=False)
        wall = time.perf_counter() - t
    finally:
        client.close()
        cluster.close()
    bad = [r for r in table.rows if r["status"] != "ok"]
    if bad:
        raise SystemExit(f"benchmark runs failed: {bad[:2]}")
    return wall, t_start, sum(r["wall_time_s"] for r in table.rows), table.rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=3.0, help="stop time of the equal runs (s)")
    ap.add_argument("--runs", type=int, default=8, help="number of equal runs")
    ap.add_argument("--short", type=int, default=100, help="number of very short runs (2 steps)")
    args = ap.parse_args(argv)
    print(f"cores: {os.cpu_count()}, load average before: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: builds stale FMUs once, outside the timings
        timed_study(_study("warmup", 0.002, 1), 1, os.path.join(tmp, "w"))
        res = {}
        for w in (1, 2):
            wall, start, inside, _ = timed_study(_study(f"equal{w}", args.stop, args.runs), w,
                                                 os.path.join(tmp, f"e{w}"))
            res[w] = wall
            print(f"{args.runs} runs x {args.stop:g} s, {w} worker(s): {wall:.2f} s "
                  f"(runs' own time {inside:.2f} s in all; cluster start {start:.2f} s, not counted)")
        print(f"speed-up 2 workers vs 1: {res[1] / res[2]:.2f}x")
        wall, start, inside, rows = timed_study(_study("short", 0.002, args.short), 1, os.path.join(tmp, "s"))
        print(f"{args.short} runs of 2 steps, 1 worker: {wall:.2f} s; runs' own time {inside:.2f} s "
              f"({1e3 * inside / args.short:.0f} ms per run, FMU instantiation included)")
        print(f"scheduling overhead per run: {1e3 * (wall - inside) / args.short:.1f} ms")
    print(f"load average after: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
