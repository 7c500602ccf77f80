#!/usr/bin/env python3
"""Per-kernel step cost: each native C kernel (through the ctypes harness) against its Python core.

    python benchmarks/native_kernels.py [--stop S] [--repeat R] [--models M ...]

For every FMU model whose C kernel exists (fobiped_fmu.native.build.buildable_models), the input
sequence is the one the block sees in a paper case of the reference loop (tests/native/recording.py,
the first ``--stop`` seconds of the first of the six cases that has a block of that kernel and robot,
impacts included), or, for blocks outside the paper loops, ``--stop`` seconds of the ports' start
values. Each core is reset and the whole sequence replayed R times; the table gives the median per
step (µs) of

* ``python``: the Python core's ``step(t, h, inputs)`` (what the pythonfmu FMU's doStep runs);
* ``harness``: ``NativeCore.step`` (inputs written into the ctypes arrays, the kernel's step, the
  outputs read back into a dict: the harness's own cost is most of it for the small kernels);
* ``kernel``: the kernel's step function called through ctypes on inputs written beforehand (the C
  work plus one ctypes call, ~0.3-0.5 µs of it the call);

and the ratios python / harness and python / kernel. The numbers are this machine's, one process,
interleaved per model (python, harness, kernel in turn, R times).
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO))

CASES = ["two_link_fractional", "two_link_adaptive", "two_link_no_estimate",
         "rabbit_fractional", "rabbit_adaptive", "rabbit_no_estimate"]


def _blocks_of_cases():
    """[(case, block, kernel, robot)] of the paper cases' reference loops."""
    from fobiped_fmu.native.modeldesc import snake_case
    from fobiped_fmu.loop.reference import build_blocks
    from fobiped_fmu.scenario.file import load_scenario
    out = []
    for case in CASES:
        sc = load_scenario(case)
        for block, core in build_blocks(sc).items():
            if core is not None:
                out.append((case, block, snake_case(type(core).__name__), sc.robot))
    return out


def _sequence(model, cases, stop):
    """(steps, params, source) for ``model``: a recorded paper-case sequence, or start values."""
    from fobiped_fmu.native.modeldesc import interface
    from tests.native.recording import record_block
    itf = interface(model)
    for case, block, kernel, robot in cases:
        if kernel == itf.kernel and robot == itf.robot:
            rec = record_block(case, block, stop)
            return rec.steps, dict(rec.params), f"{case}.{block}"
    import numpy as np
    inputs = {p.name: (np.full(p.size, float(p.start)) if p.size else
                       (int(p.start) if p.kind != "Real" else float(p.start))) for p in itf.inputs}
    h = 1e-3
    n = int(round(stop / h))
    return [(k * h, h, inputs) for k in range(n)], {}, "start values"


def _time_python(core, steps):
    core.reset()
    step = core.step
    t0 = time.perf_counter()
    for t, h, u in steps:
        step(t, h, u)
    return (time.perf_counter() - t0) / len(steps)


def _time_harness(core, steps):
    core.reset()
    step = core.step
    t0 = time.perf_counter()
    for t, h, u in steps:
        step(t, h, u)
    return (time.perf_counter() - t0) / len(steps)


def _prepared(core, steps):
    """Per step: (t, h, ureal array, uint array), written by the harness's own input writer."""
    out = []
    nr, ni = len(core._u_real), len(core._u_int)
    for t, h, u in steps:
        core._write_inputs(u)
        r = (ctypes.c_double * nr)(*core._u_real)
        i = (ctypes.c_int * ni)(*core._u_int)
        out.append((float(t), float(h), r, i))
    return out


def _time_kernel(core, prepared):
    core.reset()
    step, me, msg = core._k.step, core._self, ctypes.byref(core._msg)
    t0 = time.perf_counter()
    for t, h, r, i in prepared:
        if step(me, t, h, r, i, msg) != 0:
            raise RuntimeError(core._msg.text.decode())
    return (time.perf_counter() - t0) / len(prepared)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=2.0, help="seconds of each input sequence (default 2)")
    ap.add_argument("--repeat", type=int, default=5, help="replays per core (default 5)")
    ap.add_argument("--models", nargs="*", help="model identifiers (default: every one with a C kernel)")
    args = ap.parse_args(argv)

    from fobiped_fmu.native.build import buildable_models
    from fobiped_fmu.native.harness import NativeCore, python_core

    models = buildable_models(args.models or None)
    cases = _blocks_of_cases()
    rows = []
    for model in models:
        try:
            steps, params, source = _sequence(model, cases, args.stop)
            nat, ref = NativeCore(model, **params), python_core(model, **params)
            prepared = _prepared(nat, steps)
            tp, th, tk = [], [], []
            for _ in range(args.repeat):
                tp.append(_time_python(ref, steps))
                th.append(_time_harness(nat, steps))
                tk.append(_time_kernel(nat, prepared))
            p, h, k = (statistics.median(x) * 1e6 for x in (tp, th, tk))
            rows.append((model, nat.kernel_name, source, len(steps), p, h, k, None))
        except Exception as exc:  # noqa: BLE001  (a kernel still being written: reported, not fatal)
            rows.append((model, "", "", 0, None, None, None, f"{type(exc).__name__}: {str(exc)[:90]}"))
        print(f"  {model}: done", file=sys.stderr, flush=True)

    head = f"{'model':<26} {'kernel':<22} {'inputs':<34} {'steps':>6} {'python':>9} {'harness':>9} " \
           f"{'kernel':>8} {'py/harn':>8} {'py/kern':>8}"
    print(f"per-step cost (µs, median of {args.repeat} replays of {args.stop:g} s)")
    print(head)
    print("-" * len(head))
    for model, kernel, source, n, p, h, k, err in rows:
        if err:
            print(f"{model:<26} n/a: {err}")
            continue
        print(f"{model:<26} {kernel:<22} {source:<34} {n:>6} {p:>9.2f} {h:>9.2f} {k:>8.3f} {p / h:>8.1f} {p / k:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
