"""Fingerprint every column of the reference loop for the six paper cases under Gauss-Seidel and
under Jacobi with one sample of actuator latency: a sha256 (16 hex digits) per column.

A refactoring that must leave every figure unchanged is checked by writing the fingerprint
before and after and comparing the two files (bit-identical columns give identical digests):

    python3 scripts/reference_fingerprint.py before.json     # on the old revision
    python3 scripts/reference_fingerprint.py after.json      # on the new one
    python3 scripts/reference_fingerprint.py --compare before.json after.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np

CASES = ("two_link_fractional", "two_link_adaptive", "two_link_no_estimate",
         "rabbit_fractional", "rabbit_adaptive", "rabbit_no_estimate")
RUNS = (("gauss-seidel", {}), ("jacobi", {"cosim.latency": 1}))


def fingerprint() -> dict:
    try:
        from fobiped_fmu.loop.reference import run_reference
    except ImportError:        # revisions before the per-layer tree
        from fobiped_fmu.reference import run_reference
    out = {}
    for case in CASES:
        for alg, ov in RUNS:
            res = run_reference(case, overrides=ov, algorithm=alg, summarize=False)
            cols = {"time": np.asarray(res.time), **{k: np.asarray(v) for k, v in res.columns.items()}}
            out[f"{case}/{alg}"] = {k: hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()[:16]
                                    for k, v in cols.items()}
            print(f"{case:24s} {alg:13s} {len(cols)} columns", file=sys.stderr, flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", help="write the fingerprint (JSON) here")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two fingerprint files")
    args = ap.parse_args(argv)
    if args.compare:
        a, b = (json.load(open(p)) for p in args.compare)
        bad = [f"{run}: {col}" for run in sorted(set(a) | set(b)) for col in sorted(set(a.get(run, {})) | set(b.get(run, {})))
               if a.get(run, {}).get(col) != b.get(run, {}).get(col)]
        print(f"{sum(len(v) for v in a.values())} columns in {len(a)} runs: " + ("identical" if not bad else f"{len(bad)} differ"))
        for line in bad[:40]:
            print("  ", line)
        return 1 if bad else 0
    if not args.out:
        ap.error("give an output file or --compare A B")
    with open(args.out, "w") as f:
        json.dump(fingerprint(), f, indent=1, sort_keys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
