"""Recorded input sequences of the reference loop, for the native kernels' tests.

    record_block_inputs(scenario, block, stop=10.0) -> list[(t, h, inputs)]
    record_block(scenario, block, stop=10.0)        -> Recording (steps, outputs, params, model, ...)
    block_params(scenario, block)                   -> {core field: value} the reference run used
    fmu_model(scenario, block)                      -> the FMU model identifier of that block

The reference loop of ``fobiped_fmu.loop.reference`` (build_blocks + core_loop, the same stepping as
run_reference: sampled blocks at t_0 .. t_N, integrating ones up to t_(N-1), stop after the first
fallen sample) runs in process with the named block's ``step`` wrapped: every call's (t, h, inputs)
is kept (inputs copied: numpy arrays copied, scalars as they are) with the outputs the reference
core returned. Replaying ``steps`` into a fresh Python core (``harness.python_core(model, **params)``)
and into ``NativeCore(model, **params)`` compares the kernel with the core on exactly the sequence
the block saw in the paper case, impacts included.

``block`` is the instance name of fobiped_fmu.loop.table (plant, gait, fopid, fsmc, estimator, delay).
``params`` are the overrides of the block's FMU: loop.block_parameters' section for the block (the
values the FMU system gets), without the fixed dimensions. Runs are cached per (scenario,
stop, algorithm), one run recording every block, in the process (tests of several kernels share them); treat them as read-only.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np



def _copy(value):
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, (list, tuple)):
        return type(value)(_copy(v) for v in value)
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    return value


@dataclass
class Recording:
    scenario: str
    block: str
    model: str | None           # FMU model identifier (None when this helper does not know it)
    params: dict                # overrides for python_core / NativeCore
    steps: list = field(default_factory=list)     # [(t, h, inputs)]
    outputs: list = field(default_factory=list)   # reference core's outputs after each step
    impacts: int = 0            # impacts of the plant over the run
    fallen: bool = False


def _load(scenario):
    from fobiped_fmu.scenario.file import load_scenario
    return load_scenario(scenario)


def fmu_model(scenario: str, block: str) -> str | None:
    """FMU model identifier of loop instance ``block`` in ``scenario`` (Fopid2, FractionalEstimator4,
    ...), from the catalogue; None for an instance the scenario does not have."""
    from fobiped_fmu.blocks.catalogue import block_for
    sc = _load(scenario)
    try:
        return block_for(block, sc.robot, sc.estimator).fmu(sc.robot)
    except KeyError:
        return None


def block_params(scenario: str, block: str, algorithm: str = "gauss-seidel") -> dict:
    """The parameters the reference run gives ``block`` (loop.block_parameters; core field names)."""
    from fobiped_fmu.loop.table import block_parameters
    sc = _load(scenario)
    return dict(block_parameters(sc, algorithm).get(block, {}))


@functools.lru_cache(maxsize=16)
def _record_run(scenario: str, stop: float, algorithm: str) -> dict:
    """One reference run recording every block (instance -> Recording)."""
    from fobiped_fmu.loop.reference import build_blocks, core_loop
    sc = _load(scenario)
    blocks = build_blocks(sc, algorithm)
    recs = {}
    for name, core in blocks.items():
        if core is None:
            continue
        rec = recs[name] = Recording(scenario, name, fmu_model(scenario, name), block_params(scenario, name, algorithm))

        def step(t, h, inputs, _orig=core.step, _rec=rec):
            _rec.steps.append((t, h, _copy(dict(inputs))))
            out = _orig(t, h, inputs)
            _rec.outputs.append(_copy(dict(out)))
            return out

        core.step = step
    loop = core_loop(sc, blocks, algorithm)
    plant = blocks["plant"]
    t0, h = sc.start, sc.step
    N = min(sc.n_steps, int(round((stop - t0) / h)))
    loop.start(t0, h)
    fallen_stop = False
    for k in range(N + 1):
        t = t0 + k * h
        view = loop.step_sampled(t, h)
        if k == N or fallen_stop:
            break
        loop.step_integrating(t, h, view)
        if plant.outputs["fallen"]:
            fallen_stop = True
    for rec in recs.values():
        rec.impacts = int(plant.outputs.get("impact_count", 0))
        rec.fallen = bool(plant.outputs["fallen"])
    return recs


def record_block(scenario: str, block: str, stop: float = 10.0, algorithm: str = "gauss-seidel") -> Recording:
    """The reference loop of ``scenario`` up to ``stop`` s: what ``block`` saw and returned (one
    run records every block; cached per (scenario, stop, algorithm))."""
    recs = _record_run(scenario, float(stop), algorithm)
    if block not in recs:
        raise KeyError(f"scenario {scenario!r} has no block {block!r} (blocks: {sorted(recs)})")
    return recs[block]


def record_block_inputs(scenario: str, block: str, stop: float = 10.0) -> list:
    """[(t, h, inputs)] of every step ``block`` took in the reference run of ``scenario``."""
    return record_block(scenario, block, stop).steps


def replay(core, steps) -> list[dict]:
    """Feed recorded steps into a core (Python or NativeCore); returns the outputs after each step
    (copied)."""
    return [_copy(dict(core.step(t, h, inputs))) for t, h, inputs in steps]


def max_difference(a: list[dict], b: list[dict]) -> dict:
    """Per output port: (max |a - b|, max |a| over the run, max |a - b| / max |a|)."""
    out = {}
    for name in a[0]:
        xa = np.array([np.asarray(r[name], dtype=float) for r in a])
        xb = np.array([np.asarray(r[name], dtype=float) for r in b])
        d = float(np.max(np.abs(xa - xb))) if xa.size else 0.0
        s = float(np.max(np.abs(xa))) if xa.size else 0.0
        out[name] = (d, s, d / s if s > 0 else d)
    return out
