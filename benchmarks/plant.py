"""Timing of the robot models and the hybrid plant (plain numpy, no FMI).

    python3 benchmarks/plant.py [--baseline REV [--repeat R]]

Prints µs per evaluation of M, grad_qH, rhs (checked and unchecked) and µs per 1 ms plant step
with tau from a PD law holding the initial posture (gravity-compensated on the actuated coordinates).

``--baseline REV`` (benchmarks/_baseline.py): the same timings for git revision REV (temporary
worktree) and for the working tree, each run a child process with that tree's sources, the trees
alternating per repetition (default 3); prints both (median, µs) and the speed-up REV / working tree.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from fobiped_fmu.blocks.plant import HybridPlant
from fobiped_fmu.blocks.robots import rabbit, two_link


def per_call(fn, number):
    fn()
    t = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - t) / number * 1e6


def pd_tau(model, q_ref, kp=200.0, kd=20.0):
    Bp = np.linalg.pinv(model.B)

    def law(o):
        gen = kp * (q_ref - o["q"]) - kd * o["qdot"] + model.G(o["q"])
        return Bp @ gen

    return law


def bench(name, model, q0, qdot0, steps=1000, quiet=False):
    rng = np.random.default_rng(0)
    q = q0 + 0.05 * rng.normal(size=model.n)
    p = model.M(q) @ rng.normal(size=model.n)
    x = np.concatenate([q, p])
    tau, d = np.zeros(model.m), np.zeros(model.n)
    xl, fl = x.tolist(), [0.0] * model.n
    rows = {
        "M": per_call(lambda: model.M(q), 20000),
        "grad_qH": per_call(lambda: model.grad_qH(q, p), 20000),
        "rhs": per_call(lambda: model.rhs(x, tau, d), 20000),
        "rhs_fast": per_call(lambda: model.rhs_fast(xl, fl), 20000),
    }
    plant = HybridPlant(model, q0=q0, qdot0=qdot0)
    law = pd_tau(model, np.asarray(q0, dtype=float))
    o = plant.outputs
    h = 1e-3
    t0 = time.perf_counter()
    for k in range(steps):
        o = plant.step(k * h, h, {"tau": law(o), "d_ext": d})
    total = time.perf_counter() - t0
    t_law = per_call(lambda: law(o), 2000)
    rows["plant step (1 ms, incl. PD law)"] = total / steps * 1e6
    rows["  of which PD law"] = t_law
    if not quiet:
        print(f"\n{name}: {steps} steps, fallen = {o['fallen']} {plant.fall_reason}")
        for k, v in rows.items():
            print(f"  {k:34s} {v:8.1f} µs")
    return rows


def run_all(quiet=False) -> dict:
    return {"two_link": bench("two_link", two_link(), [0.05, -0.1], [0.0, 0.0], quiet=quiet),
            "rabbit": bench("rabbit", rabbit(), [math.pi, math.pi - 0.1, 0.0, -0.3, 0.0], np.zeros(5),
                            quiet=quiet)}


def compare(rev: str, repeat: int) -> int:
    import _baseline

    work = _baseline.working_tree()
    with _baseline.baseline_tree(rev) as base:
        res = _baseline.interleaved((base, work), repeat, ["plant"],
                                    lambda tree, m, r: _baseline.run_child(tree, _baseline.ROOT / "benchmarks" / "plant.py", []))
    print(f"\nµs per call, median of {repeat} (min-max); baseline {base.label} vs {work.label}")
    print(f"{'robot':9s} {'timing':34s} {base.label[:12]:>12s} {'work':>8s} {'speed-up':>8s} {'(min-max)':>11s}")
    b_runs, w_runs = res[(base.label, "plant")], res[(work.label, "plant")]
    for robot, rows in w_runs[0].items():
        for key in rows:
            if key not in b_runs[0].get(robot, {}):
                continue
            b = [r[robot][key] for r in b_runs]
            w = [r[robot][key] for r in w_runs]
            sm, ss = _baseline.median_spread(_baseline.speedups(b, w), "{:.2f}")
            print(f"{robot:9s} {key:34s} {_baseline.median_spread(b)[0]:12.1f} "
                  f"{_baseline.median_spread(w)[0]:8.1f} {sm:8.2f} {ss:>11s}")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        import _baseline

        _baseline.check_child_tree()
        print(json.dumps(run_all(quiet=True)))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", metavar="REV", default=None, help="also time git revision REV, interleaved")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions with --baseline (default 3)")
    args = ap.parse_args(argv)
    if args.baseline:
        return compare(args.baseline, args.repeat)
    run_all()
    return 0


if __name__ == "__main__":
    sys.exit(main())
