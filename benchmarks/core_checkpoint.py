#!/usr/bin/env python3
"""The cost of the pythonfmu FMUs' per-step rollback checkpoint (issue 26): CoreSlave.do_step takes
``blocks.core.checkpoint(core)`` before each core step so that a refused step (an error inside the
core, a non-finite output) is rolled back. Measured on the cores the FMUs build (no FMI around
them), against the full ``core.get_state()`` the checkpoint replaces and against the step itself.

    python benchmarks/core_checkpoint.py [MODEL ...]        # default Fopid2 FsmcTwoLink

Each core is stepped 200 times (h = 1 ms, small seeded random Real inputs, Integer inputs at their
port start) and then timed (best of 7 rounds of 100 calls, microseconds per call): checkpoint,
rollback, get_state and step. The checkpoint's share of a step is checkpoint / step; figures from
one run only compare with each other (the machine is shared).
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np

from fobiped_fmu.blocks.core import checkpoint, rollback
from fobiped_fmu.fmi.factories import factory_for


def measure(model: str, warmup: int = 200) -> dict[str, float]:
    """{call: best microseconds per call} of one model's core."""
    rng = np.random.default_rng(0)
    core = factory_for(model).build({})
    inputs = {p.name: ((rng.normal(size=p.size) * 0.05 if p.size else 0.0) if p.kind == "Real" else p.start)
              for p in core.input_ports()}
    t = [0.0]

    def step():
        core.step(t[0], 1e-3, inputs)
        t[0] += 1e-3

    for _ in range(warmup):
        step()
    cp = checkpoint(core)
    calls = {"checkpoint": lambda: checkpoint(core), "rollback": lambda: rollback(core, cp),
             "get_state": core.get_state, "step": step}
    return {name: min(timeit.repeat(f, number=100, repeat=7)) / 100 * 1e6 for name, f in calls.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="*", default=["Fopid2", "FsmcTwoLink"])
    args = ap.parse_args(argv)
    for model in args.models:
        r = measure(model)
        print(f"{model:22s} " + "  ".join(f"{k} {v:7.1f} us" for k, v in r.items())
              + f"  (checkpoint = {100 * r['checkpoint'] / r['step']:.0f} % of a step)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
