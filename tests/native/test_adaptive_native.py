"""The adaptive_estimator kernel (kernels/adaptive_estimator.c) against AdaptiveEstimator.

On the recorded inputs of the paper cases that run the adaptive estimator (two_link_adaptive,
rabbit_adaptive, rabbit_no_estimate: 10 s, every impact) the kernel's outputs equal the Python
core's bit for bit, for both target codes and every memory policy: the estimator has no fractional
operator, and the kernel does the Python's list arithmetic in the same order (the numpy products
with S and B are exact: selections and 0/±1 matrices).
"""

from __future__ import annotations

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.native.harness import NativeCore, python_core

from .recording import record_block, replay

MODEL = {"two_link": "AdaptiveEstimatorTwoLink", "rabbit": "AdaptiveEstimatorRabbit"}
CASES = ["two_link_adaptive", "rabbit_adaptive", "rabbit_no_estimate"]


def _rec(scenario):
    rec = record_block(scenario, "estimator", 10.0)
    model = MODEL["rabbit" if scenario.startswith("rabbit") else "two_link"]
    params = {k: v for k, v in rec.params.items() if k in ("Ke1", "Ke2", "memory_policy", "target")}
    return rec, model, params


def _exact(a, b):
    for k, (x, y) in enumerate(zip(a, b)):
        for name in y:
            if not np.array_equal(np.asarray(x[name]), np.asarray(y[name])):
                return k, name, x[name], y[name]
    return None


@pytest.mark.slow
@pytest.mark.parametrize("scenario", CASES)
def test_paper_case_replay_bit_for_bit(scenario):
    rec, model, params = _rec(scenario)
    assert rec.impacts >= 8 and not rec.fallen and len(rec.steps) == 10000
    nat = NativeCore(model, **params)
    out = replay(nat, rec.steps)
    assert _exact(out, rec.outputs) is None, _exact(out, rec.outputs)           # the reference run's block
    assert _exact(out, replay(python_core(model, **params), rec.steps)) is None
    assert [o["segment"] for o in out] == [s[2]["impact_count"] for s in rec.steps]   # the stamp


@pytest.mark.slow
@pytest.mark.parametrize("target", ["sliding", "Sd"])
@pytest.mark.parametrize("policy", ["keep", "relabel", "reset"])
@pytest.mark.parametrize("scenario", ["two_link_adaptive", "rabbit_adaptive"])
def test_targets_and_policies_bit_for_bit(scenario, policy, target):
    """Every target code and memory policy on the recorded sequence (replayed open loop, 4 s, 3+ impacts)."""
    rec, model, params = _rec(scenario)
    params.update(memory_policy=policy, target=target, Ke1=20.0, Ke2=3.0)
    steps = rec.steps[:4000]
    assert steps[-1][2]["impact_count"] >= 3
    out = replay(NativeCore(model, **params), steps)
    assert _exact(out, replay(python_core(model, **params), steps)) is None


def test_rabbit_targets_differ():
    """On RABBIT P != S, so the two targets give different estimates (the projection runs)."""
    rec, model, params = _rec("rabbit_adaptive")
    a = replay(NativeCore(model, target="sliding"), rec.steps[:300])
    b = replay(NativeCore(model, target="Sd"), rec.steps[:300])
    assert max(float(np.max(np.abs(x["d_hat"] - y["d_hat"]))) for x, y in zip(a, b)) > 1e-3


@pytest.mark.parametrize("scenario", ["two_link_adaptive", "rabbit_adaptive"])
def test_state_round_trip_mid_run(scenario):
    rec, model, params = _rec(scenario)
    steps = rec.steps[:2500]
    k = next(i for i, s in enumerate(steps) if s[2]["impact_count"] >= 1) + 20
    nat = NativeCore(model, **params)
    replay(nat, steps[:k])
    blob = nat.get_state()
    cont = replay(nat, steps[k:])
    nat.set_state(blob)
    assert nat.get_state() == blob
    assert _exact(cont, replay(nat, steps[k:])) is None
    other = NativeCore(model, **params)
    other.set_state(blob)
    assert _exact(cont, replay(other, steps[k:])) is None
    nat.reset()
    assert nat.get_state() == NativeCore(model, **params).get_state()
    assert np.array_equal(nat.outputs["d_hat"], np.zeros(nat.output_ports()[0].size)) and nat.outputs["segment"] == 0


def test_malformed_state_is_refused_and_the_state_kept():
    rec, model, params = _rec("two_link_adaptive")
    nat = NativeCore(model, **params)
    replay(nat, rec.steps[:900])
    blob = nat.get_state()
    for bad in (blob[:-1], b"", b"y" * len(blob), blob + b"\0", NativeCore("FsmcTwoLink").get_state(),
                NativeCore("AdaptiveEstimatorRabbit").get_state()):
        with pytest.raises(StateError):
            nat.set_state(bad)
        assert nat.get_state() == blob


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e300, -1e300])
@pytest.mark.parametrize("scenario", ["two_link_adaptive", "rabbit_adaptive"])
def test_non_finite_and_huge_inputs_discard_with_the_state_unchanged(scenario, bad):
    rec, model, params = _rec(scenario)
    steps = rec.steps[:1500]
    k = next(i for i, s in enumerate(steps) if s[2]["impact_count"] >= 1) + 1   # the sample after an impact
    nat = NativeCore(model, **params)
    replay(nat, steps[:k])
    blob = nat.get_state()
    t, h, ins = steps[k]
    ports = [(p.name, p.size) for p in nat.input_ports() if p.kind == "Real"]
    discarded = 0
    for port, size in ports:
        for j in range(size):
            mod = {key: (v.copy() if isinstance(v, np.ndarray) else v) for key, v in ins.items()}
            mod[port][j] = bad
            try:
                out = nat.step(t, h, mod)
            except InputError as exc:
                discarded += 1
                assert f"{port}[{j + 1}]" in str(exc), str(exc)
                if np.isfinite(bad):
                    assert f"{port}[{j + 1}] = {bad!r}" in str(exc), str(exc)
                assert nat.get_state() == blob
                continue
            assert np.all(np.isfinite(out["d_hat"])), (port, j, out)
            nat.set_state(blob)
    if not np.isfinite(bad):
        assert discarded == sum(s for _, s in ports)
    else:
        assert discarded >= 1     # p[j] = 1e300 differenced over h overflows
    ref = NativeCore(model, **params)
    replay(ref, steps[:k])
    assert _exact(replay(nat, steps[k:k + 100]), replay(ref, steps[k:k + 100])) is None


@pytest.mark.parametrize("kw,needle", [
    ({"Ke1": 0.0}, "Ke1 = 0 is not positive definite"), ({"Ke2": -2.5}, "Ke2 = -2.5 is not positive definite"),
    ({"Ke1": float("inf")}, "Ke1 = inf is not finite"), ({"memory_policy": 3}, "memory_policy = 3"),
    ({"target": 2}, "target = 2"), ({"target": -1}, "target = -1")])
def test_bad_parameters(kw, needle):
    with pytest.raises(ParameterError) as exc:
        NativeCore("AdaptiveEstimatorRabbit", **kw)
    assert needle in str(exc.value)


def test_ports_parameters_and_initial_outputs():
    for model in MODEL.values():
        nat, ref = NativeCore(model), python_core(model)
        assert [(p.name, p.size, p.kind) for p in nat.input_ports()] == \
               [(p.name, p.size, p.kind) for p in ref.input_ports()]
        assert [(p.name, p.size, p.kind) for p in nat.output_ports()] == \
               [(p.name, p.size, p.kind) for p in ref.output_ports()]
        assert not nat.sampled
        assert np.array_equal(nat.outputs["d_hat"], ref.outputs["d_hat"]) and nat.outputs["segment"] == 0
        assert nat.params_flat == {"preal": [12.5, 7.5], "pint": [2, 0], "pstr": []}
        with pytest.raises(ParameterError, match="Ke1 is not tunable"):
            nat.tune(Ke1=3.0)
