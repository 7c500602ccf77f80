"""Benchmark of the fractional operators: microseconds per streaming step.

    python benchmarks/fractional.py [--quick] [--baseline REV [--repeat R]]

For each operator (Caputo D^a, RL D^-a; a = 0.75), method ("soe", "full") and channel count (1, 5)
it runs 1e4 and 1e5 steps of h = 1e-3 s with random samples and prints the cost per step:

* "mean": CPU time (process_time) of the whole run / steps;
* "median": median over blocks of 1000 consecutive steps of the block's CPU time / 1000 (robust to
  the machine being busy: a block in which the process was descheduled or migrated does not skew it);
* "last 1e3": the mean cost of the last 1000 steps (what a step costs at that point of the run).

The full-memory method is O(n) per step, so the whole 1e5-step run (~1e10 multiply-adds) is not
timed: its 1e5 row times steps 99,000..100,000 only, after loading a 99,000-sample history
with ``set_state`` (no stepping), and says so ("timed subset").

``--baseline REV`` (benchmarks/_baseline.py): the table's runs for git revision REV (temporary
worktree) and for the working tree, each run a child process with that tree's sources, the trees
alternating per repetition (default 3); prints the median cost per step of both (median over the
repetitions of the per-run "median") and the speed-up REV / working tree.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

if not os.environ.get("FOBIPED_BENCH_TREE"):  # a --baseline child imports its tree's sources (PYTHONPATH)
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

from fobiped_fmu.blocks.fractional import CaputoDerivative, RiemannLiouvilleIntegral, soe_info  # noqa: E402

ALPHA = 0.75
H = 1e-3
BLOCK = 1000
clock = time.process_time


def run(op, xs, start: int, stop: int) -> np.ndarray:
    """Step samples start..stop-1; CPU time per block of BLOCK steps."""
    step = op.step
    times = []
    k = start
    while k < stop:
        end = min(k + BLOCK, stop)
        t0 = clock()
        for i in range(k, end):
            step(xs[i], H)
        times.append((clock() - t0) / (end - k))
        k = end
    return np.array(times)


def bench(cls, method: str, channels: int, steps: int, rng) -> dict:
    xs = rng.normal(size=(steps, channels))
    op = cls(ALPHA, channels, method)
    if method == "full" and steps > 20_000:
        # load the history of a (steps - BLOCK)-sample run directly, then time the last block
        n0 = steps - BLOCK
        st = op.get_state()
        st.update({"n": n0, "t": (n0 - 1) * H, "x": xs[:n0].tolist(), "h": [H] * (n0 - 1)})
        op.set_state(st)
        blocks = run(op, xs, n0, steps)
        return {"mean": blocks.mean(), "median": np.median(blocks), "last": blocks[-1], "note": "timed subset"}
    t0 = clock()
    blocks = run(op, xs, 0, steps)
    total = clock() - t0
    return {"mean": total / steps, "median": np.median(blocks), "last": blocks[-1], "note": ""}


def table(sizes) -> dict:
    """The table's runs without printing: {"Caputo soe 1 10000": median s per step, ...}."""
    rng = np.random.default_rng(0)
    out = {}
    for cls, name in ((CaputoDerivative, "Caputo"), (RiemannLiouvilleIntegral, "RL")):
        for method in ("soe", "full"):
            for ch in (1, 5):
                for n in sizes:
                    out[f"{name} {method} {ch} {n}"] = float(bench(cls, method, ch, n, rng)["median"])
    return out


def compare(rev: str, repeat: int, sizes) -> int:
    import _baseline

    work = _baseline.working_tree()
    script = _baseline.ROOT / "benchmarks" / "fractional.py"
    with _baseline.baseline_tree(rev) as base:
        res = _baseline.interleaved((base, work), repeat, ["fractional"],
                                    lambda tree, m, r: _baseline.run_child(tree, script, [",".join(map(str, sizes))]))
    print(f"\nfractional operators, alpha = {ALPHA}, h = {H} s, CPU us per step (median of the block medians), "
          f"median of {repeat} runs; baseline {base.label} vs {work.label}")
    print(f"{'operator':<10} {'method':<6} {'ch':>3} {'steps':>7} {base.label[:10]:>10} {'work':>9} "
          f"{'speed-up':>8} {'(min-max)':>11}")
    b_runs, w_runs = res[(base.label, "fractional")], res[(work.label, "fractional")]
    for key in w_runs[0]:
        b = [r[key] for r in b_runs]
        w = [r[key] for r in w_runs]
        sm, ss = _baseline.median_spread(_baseline.speedups(b, w), "{:.2f}")
        name, method, ch, n = key.split()
        print(f"{name:<10} {method:<6} {ch:>3} {n:>7} {_baseline.median_spread(b)[0] * 1e6:10.2f} "
              f"{_baseline.median_spread(w)[0] * 1e6:9.2f} {sm:8.2f} {ss:>11}")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        import _baseline

        _baseline.check_child_tree()
        print(json.dumps(table([int(n) for n in argv[1].split(",")])))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1e4 steps only")
    ap.add_argument("--baseline", metavar="REV", default=None, help="also time git revision REV, interleaved")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions with --baseline (default 3)")
    args = ap.parse_args(argv)
    sizes = [10_000] if args.quick else [10_000, 100_000]
    if args.baseline:
        return compare(args.baseline, args.repeat, sizes)
    rng = np.random.default_rng(0)
    print(f"fractional operators, alpha = {ALPHA}, h = {H} s, CPU time per step (us)")
    print(f"SOE terms: Caputo K = {soe_info(ALPHA)['terms']}, RL K = {soe_info(1 - ALPHA)['terms']}")
    header = f"{'operator':<10} {'method':<6} {'ch':>3} {'steps':>7} {'mean':>9} {'median':>9} {'last 1e3':>9}  note"
    print(header)
    print("-" * len(header))
    results = {}
    for cls, name in ((CaputoDerivative, "Caputo"), (RiemannLiouvilleIntegral, "RL")):
        for method in ("soe", "full"):
            for ch in (1, 5):
                for n in sizes:
                    r = bench(cls, method, ch, n, rng)
                    results[(name, method, ch, n)] = r
                    print(f"{name:<10} {method:<6} {ch:>3} {n:>7} {r['mean'] * 1e6:9.2f} "
                          f"{r['median'] * 1e6:9.2f} {r['last'] * 1e6:9.2f}  {r['note']}", flush=True)
    if len(sizes) == 2:
        print("\nSOE: cost per step at 1e5 steps / at 1e4 steps (target <= 1.2)")
        print("  'separate': medians of the two runs above; 'interleaved': an old operator (stepping on")
        print("  to 1e5 steps, its last 1e4 steps timed) and a young one (reset every 1e4 steps) run")
        print("  block by block in alternation, so both see the same machine load")
        for cls, name in ((CaputoDerivative, "Caputo"), (RiemannLiouvilleIntegral, "RL")):
            for ch in (1, 5):
                a = results[(name, "soe", ch, 10_000)]["median"]
                b = results[(name, "soe", ch, 100_000)]["median"]
                print(f"  {name:<7} ch={ch}: separate {b / a:.3f}   interleaved {interleaved(cls, ch, rng):.3f}")
    return 0


def interleaved(cls, channels: int, rng, block: int = 250) -> float:
    xs = rng.normal(size=(1000, channels))
    old, young = cls(ALPHA, channels, "soe"), cls(ALPHA, channels, "soe")
    t_old, t_young = [], []
    for b in range(100_000 // block):
        if (b * block) % 10_000 == 0:
            young.reset()
        for op, acc in ((old, t_old), (young, t_young)):
            step = op.step
            t0 = clock()
            for k in range(block):
                step(xs[k % 1000], H)
            acc.append(clock() - t0)
    n = 10_000 // block
    return float(np.median(t_old[-n:]) / np.median(t_young[-n:]))


if __name__ == "__main__":
    raise SystemExit(main())
