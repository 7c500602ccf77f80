"""The ctypes harness (fobiped_fmu.native.harness) on the delay kernel against fobiped_fmu.blocks.delay.Delay.

The delay only copies numbers, so every comparison is exact (==, no tolerance)."""

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.native.harness import KernelError, NativeCore, python_core


def _inputs(k, m):
    rng = np.random.default_rng(k)
    return {"u": rng.normal(size=m) * 10.0 ** rng.integers(-5, 5)}


@pytest.mark.parametrize("model,m", [("Delay2", 2), ("Delay4", 4)])
@pytest.mark.parametrize("samples", [1, 2, 7, 50])
def test_delay_bit_identical(model, m, samples):
    nat, ref = NativeCore(model, samples=samples), python_core(model, samples=samples)
    assert nat.params_flat == {"preal": [], "pint": [samples], "pstr": []}
    assert [p.name for p in nat.input_ports()] == [p.name for p in ref.input_ports()]
    assert nat.feedthrough == ref.feedthrough
    assert np.array_equal(nat.outputs["y"], ref.outputs["y"])
    t, h = 0.0, 1e-3
    for k in range(200):
        u = _inputs(k, m)
        a, b = nat.step(t, h, u), ref.step(t, h, u)
        assert a["y"].dtype == np.float64 and a["y"].shape == (m,)
        assert np.array_equal(a["y"], b["y"]), k
        t += h


def test_delay_state_round_trip_and_reset():
    nat, ref = NativeCore("Delay2", samples=3), python_core("Delay2", samples=3)
    for k in range(5):
        nat.step(k * 1e-3, 1e-3, _inputs(k, 2))
        ref.step(k * 1e-3, 1e-3, _inputs(k, 2))
    blob, pstate = nat.get_state(), ref.get_state()
    after = [nat.step(0.1, 1e-3, _inputs(100 + k, 2))["y"].copy() for k in range(4)]
    nat.set_state(blob)
    assert nat.get_state() == blob
    again = [nat.step(0.1, 1e-3, _inputs(100 + k, 2))["y"].copy() for k in range(4)]
    assert all(np.array_equal(a, b) for a, b in zip(after, again))
    ref.set_state(pstate)
    assert all(np.array_equal(a, ref.step(0.1, 1e-3, _inputs(100 + k, 2))["y"]) for k, a in enumerate(after))
    # a fresh instance takes the blob too
    other = NativeCore("Delay2", samples=3)
    other.set_state(blob)
    assert other.get_state() == blob
    nat.reset()
    assert np.array_equal(nat.outputs["y"], np.zeros(2))
    assert nat.get_state() == NativeCore("Delay2", samples=3).get_state()


def test_delay_errors_carry_the_kernel_message():
    with pytest.raises(ParameterError, match=r"samples = 0 must be an integer in \[1, 50\]"):
        NativeCore("Delay2", samples=0)
    with pytest.raises(ParameterError, match="samples = 51"):
        NativeCore("Delay2", samples=51)
    with pytest.raises(ParameterError, match="not parameters of the FMU"):
        NativeCore("Delay2", channels=3)   # fixed by the FMU, not a parameter
    nat = NativeCore("Delay2", samples=2)
    nat.step(0.0, 1e-3, {"u": [1.0, 2.0]})
    before = nat.get_state()
    with pytest.raises(InputError, match=r"non-finite input: u\[2\] = nan"):
        nat.step(1e-3, 1e-3, {"u": [1.0, float("nan")]})
    with pytest.raises(InputError, match=r"non-finite input: u\[1\] = -inf"):
        nat.step(1e-3, 1e-3, {"u": [-np.inf, 0.0]})
    with pytest.raises(InputError, match="h = 0 must be"):
        nat.step(1e-3, 0.0, {"u": [1.0, 2.0]})
    with pytest.raises(InputError, match="expected 2 values"):
        nat.step(1e-3, 1e-3, {"u": [1.0, 2.0, 3.0]})
    assert nat.get_state() == before   # a refused step changes nothing
    with pytest.raises(StateError, match="not a delay state"):
        nat.set_state(b"garbage")
    with pytest.raises(StateError):
        nat.set_state(before[:-1])   # truncated
    with pytest.raises(StateError, match="expected 2 of 2"):
        nat.set_state(NativeCore("Delay2", samples=3).get_state())
    assert nat.get_state() == before
    with pytest.raises(ParameterError, match="cannot be changed"):
        nat.tune(samples=3)
    assert issubclass(KernelError, RuntimeError)


def test_many_instances_are_independent():
    cores = [NativeCore("Delay2", samples=1) for _ in range(50)]
    for i, c in enumerate(cores):
        c.step(0.0, 1e-3, {"u": [float(i), -float(i)]})
    assert [c.outputs["y"][0] for c in cores] == [float(i) for i in range(50)]
