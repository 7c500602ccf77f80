"""blocks.core.checkpoint / rollback: the FMUs' pre-step snapshot (fmi.base do_step) gives back
exactly the state a core had, for every block kind, also across impacts under every memory policy
(operators reset or relabelled inside the rolled-back steps), and is cheaper than get_state."""

from __future__ import annotations

import copy
import timeit

import numpy as np
import pytest

from fobiped_fmu.blocks.catalogue import BLOCKS
from fobiped_fmu.blocks.core import checkpoint, rollback

CASES = [(kind, robot, policy) for kind, spec in BLOCKS.items() for robot in spec.fmus
         for policy in (("keep", "relabel", "reset") if "memory_policy" in
                        {f for f in spec.params_class().__dataclass_fields__} else (None,))]
# the shipped scenarios' options (derivative filter, boundary layer, prediction over the latency)
EXTRA = {"fopid": {"Tf": 0.01}, "fsmc": {"Phi": 0.05, "horizon": 2}}
CASES += [(kind, "two_link", "extra") for kind in EXTRA]


def _inputs(core, rng, k):
    d = {}
    for p in core.input_ports():
        if p.kind == "Real":
            d[p.name] = rng.normal(size=p.size) * 0.1 if p.size else float(k) * 1e-3
        elif p.name == "impact_count":
            d[p.name] = k // 7           # an impact every 7 samples
        else:
            d[p.name] = p.start
    return d


@pytest.mark.parametrize("kind, robot, policy", CASES)
def test_rollback_restores_the_exact_state(kind, robot, policy):
    spec = BLOCKS[kind]
    core = spec.build(robot, EXTRA[kind] if policy == "extra" else {} if policy is None else {"memory_policy": policy})
    rng = np.random.default_rng(7)
    t, h = 0.0, 1e-3
    for k in range(30):
        core.step(t, h, _inputs(core, rng, k))
        t += h
    ref = copy.deepcopy(core.get_state())
    cp = checkpoint(core)
    seq = [_inputs(core, rng, k) for k in range(30, 60)]   # crosses 4 impacts
    outs = [copy.deepcopy(core.step(t + i * h, h, d)) for i, d in enumerate(seq)]
    after = core.get_state()
    rollback(core, cp)
    assert core.get_state() == ref
    # and the rolled-back core repeats the same steps bit for bit
    again = [core.step(t + i * h, h, d) for i, d in enumerate(seq)]
    assert core.get_state() == after
    for a, b in zip(outs, again):
        assert {k: np.asarray(v).tolist() for k, v in a.items()} == {k: np.asarray(v).tolist() for k, v in b.items()}


@pytest.mark.parametrize("kind, robot", [("fopid", "two_link"), ("fsmc", "two_link")])
def test_checkpoint_is_cheaper_than_get_state(kind, robot):
    """The per-step cost of the FMU's rollback snapshot: measured on the fractional blocks, whose
    get_state converts their memories to lists (best of 5; a factor 3 leaves room for a loaded
    machine: measured 20-35 us against 400-700 us for Fopid2, 45-115 us against 700-800 us for
    FsmcTwoLink)."""
    core = BLOCKS[kind].build(robot, {})
    rng = np.random.default_rng(1)
    for k in range(50):
        core.step(k * 1e-3, 1e-3, _inputs(core, rng, 0))
    cp_time = min(timeit.repeat(lambda: checkpoint(core), number=50, repeat=5))
    gs_time = min(timeit.repeat(core.get_state, number=50, repeat=5))
    assert cp_time * 3 < gs_time, (cp_time / 50, gs_time / 50)
