"""HybridPlant (docs/equations.md §1): energy in swing, event location, impacts, falls, state, errors."""

import json
import math

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError
from fobiped_fmu.blocks.plant import HybridPlant
from fobiped_fmu.blocks.robots import rabbit, two_link

ZERO2 = {"tau": np.zeros(2), "d_ext": np.zeros(2)}
ZERO_R = {"tau": np.zeros(4), "d_ext": np.zeros(5)}
# unactuated walker near its passive gait on a 0.05 rad slope: four impacts in 3 s
WALK = dict(q0=[0.2, -0.3], qdot0=[-1.0, 0.0])


def run(plant, h, T, inputs):
    """Step to T; return the impact times seen and the list of outputs."""
    times, outs, count = [], [], 0
    for k in range(int(round(T / h))):
        o = plant.step(k * h, h, inputs)
        outs.append(dict(o))
        if o["impact_count"] != count:
            count = o["impact_count"]
            times.append(o["last_impact_time"])
    return times, outs


@pytest.mark.parametrize("make,kw,inputs", [
    (lambda: two_link(slope=0.05), dict(q0=[0.0, 0.3], qdot0=[0.05, 0.0]), ZERO2),
    (rabbit, dict(qdot0=[0.1, -0.2, 0.0, 0.1, -0.05]), ZERO_R),
], ids=["two_link", "rabbit"])
def test_energy_conserved_in_swing(make, kw, inputs):
    """tau = d = kappa = 0, no impact: H constant; RK4 at 1 ms drifts ~1e-12 relative over 1 s."""
    plant = HybridPlant(make(), **kw)
    H0 = plant.outputs["H"]
    times, outs = run(plant, 1e-3, 1.0, inputs)
    assert times == [] and not outs[-1]["fallen"]
    assert max(abs(o["H"] - H0) for o in outs) <= 1e-8 * abs(H0)
    assert np.ptp([o["q"][0] for o in outs]) > 0.05  # it did move


def test_mid_stance_scuff_is_not_an_impact():
    """The swinging leg of a standing walker crosses h = 0 beside the stance leg: no impact."""
    plant = HybridPlant(two_link(slope=0.05), q0=[0.0, 0.3], qdot0=[0.05, 0.0])
    _, outs = run(plant, 1e-3, 1.0, ZERO2)
    g = np.array([o["guard"] for o in outs])
    assert (g > 0).any() and (g < 0).any()  # the guard changed sign from above...
    assert outs[-1]["impact_count"] == 0  # ...but not as an impact


def test_walker_impacts_and_event_location():
    """Same trajectory with h = 1 ms and h = 10 ms: same impact times (both on the 1 ms RK4 grid)."""
    model = two_link(slope=0.05)
    t1, o1 = run(HybridPlant(model, **WALK), 1e-3, 3.0, ZERO2)
    t10, o10 = run(HybridPlant(model, **WALK), 1e-2, 3.0, ZERO2)
    assert len(t1) == 4 and len(t10) == 4
    np.testing.assert_allclose(t10, t1, atol=1e-8, rtol=0)
    # each impact puts the new stance foot on the slope: event located in space as well as time
    for o in o1:
        assert abs(o["foot_y"] + o["foot_x"] * math.tan(0.05)) < 1e-9
    feet = [o["foot_x"] for o in o1]
    assert np.all(np.diff(feet) >= 0) and feet[-1] > 1.5  # moves forward at each step
    legs = sorted({(o["impact_count"], o["stance_leg"]) for o in o1})
    assert [leg for _, leg in legs] == [1, 2, 1, 2, 1]
    # a finer substep changes the impact times only by the RK4 truncation error (~h^4)
    t05, _ = run(HybridPlant(model, substep=5e-4, **WALK), 1e-2, 3.0, ZERO2)
    np.testing.assert_allclose(t05, t1, atol=1e-7, rtol=0)


def test_several_impacts_in_one_step():
    """One 1.5 s communication step (1000 substeps of 1.5 ms, the most one step may take) contains
    two impacts and ends where 1.5 ms steps end; 1500 substeps of 1 ms in one step are refused."""
    model = two_link(slope=0.05)
    with pytest.raises(InputError, match=r"substep = 0.001 is below h / 1000 = 0.0015 s"):
        HybridPlant(model, **WALK).step(0.0, 1.5, ZERO2)
    t1, o1 = run(HybridPlant(model, substep=1.5e-3, **WALK), 1.5e-3, 1.5, ZERO2)
    big = HybridPlant(model, substep=1.5e-3, **WALK)
    o = big.step(0.0, 1.5, ZERO2)
    assert o["impact_count"] == len(t1) == 2
    assert o["last_impact_time"] == pytest.approx(t1[-1], abs=1e-9)
    np.testing.assert_allclose(o["q"], o1[-1]["q"], atol=1e-9)


def test_rabbit_impact_in_plant_conserves_momentum_direction():
    """RABBIT just above contact, toe moving down: the plant finds the impact and relabels."""
    model = rabbit()
    q = np.array([math.pi, math.pi + 0.41, -0.2, -0.2, -0.1])  # swing toe a few mm up
    plant = HybridPlant(model, q0=q, qdot0=[-1.0, -1.0, 0.0, 0.3, 0.0])
    assert 0 < plant.outputs["guard"] < 0.01
    times, outs = run(plant, 1e-3, 0.05, ZERO_R)
    assert len(times) == 1 and 0 < times[0] < 0.05
    after = outs[-1]
    assert after["stance_leg"] == 2 and after["foot_x"] > 0.3
    assert after["impulse_n"] > 0 and not after["friction_violation"]
    # the stick figure is continuous across relabelling: hip world position within v*h of before
    k = next(i for i, o in enumerate(outs) if o["impact_count"] == 1)
    assert abs(outs[k]["hip_x"] - outs[k - 1]["hip_x"]) < 2e-3


def test_friction_violation_is_flagged():
    _, outs = run(HybridPlant(two_link(slope=0.05, mu=0.0), **WALK), 1e-3, 1.0, ZERO2)
    assert outs[-1]["impact_count"] == 1 and outs[-1]["friction_violation"]


def test_model_error_output_and_effect():
    model = two_link(slope=0.05)
    plant = HybridPlant(model, kappa=0.1, **WALK)
    o = plant.step(0.0, 1e-3, ZERO2)
    np.testing.assert_allclose(o["d_model"], 0.1 * model.grad_qH(o["q"], o["p"]), rtol=1e-14)
    nominal = HybridPlant(model, **WALK).step(0.0, 1e-3, ZERO2)
    assert np.abs(o["p"] - nominal["p"]).max() > 1e-4  # kappa grad_q H acts on pdot


def test_fall_stops_the_plant():
    plant = HybridPlant(rabbit(), qdot0=[0.0, 0.0, 0.0, 0.0, 2.0])  # torso thrown backwards
    _, outs = run(plant, 1e-2, 3.0, ZERO_R)
    assert outs[-1]["fallen"] and plant.fall_reason
    k = next(i for i, o in enumerate(outs) if o["fallen"])
    np.testing.assert_array_equal(outs[-1]["q"], outs[k]["q"])  # frozen after the fall
    assert all(np.all(np.isfinite(o["q"])) and np.all(np.isfinite(o["p"])) for o in outs)


def test_state_round_trip_is_bit_exact():
    model = two_link(slope=0.05)
    plant = HybridPlant(model, **WALK)
    for k in range(650):
        plant.step(k * 1e-3, 1e-3, ZERO2)
    state = json.loads(json.dumps(plant.get_state()))
    first = [dict(plant.step(k * 1e-3, 1e-3, ZERO2)) for k in range(650, 900)]
    plant.set_state(state)
    second = [dict(plant.step(k * 1e-3, 1e-3, ZERO2)) for k in range(650, 900)]
    assert first[-1]["impact_count"] >= 1  # the window contains an impact
    for a, b in zip(first, second):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


def test_outputs_valid_at_t0_and_ports():
    plant = HybridPlant(two_link(), **WALK)
    names = [p.name for p in plant.output_ports()]
    assert set(names) <= set(plant.outputs)
    assert plant.feedthrough == {}
    assert [p.name for p in plant.input_ports()] == ["tau", "d_ext"]
    np.testing.assert_array_equal(plant.outputs["q"], WALK["q0"])
    assert plant.outputs["impact_count"] == 0 and plant.outputs["stance_leg"] == 1


def test_bad_inputs_and_parameters():
    plant = HybridPlant(two_link(), **WALK)
    with pytest.raises(InputError, match=r"tau\[2\] = nan"):
        plant.step(0.0, 1e-3, {"tau": [0.0, float("nan")], "d_ext": [0, 0]})
    with pytest.raises(InputError, match=r"tau: expected 2 values"):
        plant.step(0.0, 1e-3, {"tau": [0.0], "d_ext": [0, 0]})
    with pytest.raises(InputError, match=r"d_ext\[1\] = inf"):
        plant.step(0.0, 1e-3, {"tau": [0, 0], "d_ext": [float("inf"), 0]})
    with pytest.raises(InputError, match=r"h = -0.001"):
        plant.step(0.0, -1e-3, ZERO2)
    with pytest.raises(ParameterError, match=r"substep = 0"):
        HybridPlant(two_link(), substep=0)
    with pytest.raises(ParameterError, match=r"kappa = nan"):
        HybridPlant(two_link(), kappa=float("nan"))
    with pytest.raises(InputError, match=r"q0: expected 2 values"):
        HybridPlant(two_link(), q0=[0.1, 0.2, 0.3])
    with pytest.raises(ParameterError, match=r"stance_leg = 3"):
        HybridPlant(two_link(), stance_leg=3)
