"""systems.system_from_scenario: instances, FMUs by robot, parameters, connections, disturbances.

The FMUs come from conftest.fmu_dir (built once per session)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.scenario.file import load_scenario
from fobiped_fmu.loop.fmu_system import JointDisturbance, disturbance_inputs, fmu_names, scenario_parameters, system_from_scenario


def _sources(system):
    return {c.target: c.source for c in system.connections}


def test_two_link_fractional_wiring(fmu_dir):
    sc = load_scenario("two_link_fractional")
    system = system_from_scenario(sc, fmu_dir)
    assert [c.name for c in system.components] == ["plant", "gait", "fopid", "fsmc", "estimator"]
    assert [c.fmu.name for c in system.components] == [
        "TwoLinkWalker.fmu", "TwoLinkGait.fmu", "Fopid2.fmu", "FsmcTwoLink.fmu", "FractionalEstimator2.fmu"]
    assert system.validate() == []          # every input connected, no unit mismatch
    assert system.step_order() == ["gait", "fopid", "fsmc", "estimator", "plant"]
    src = _sources(system)
    for block in ("gait", "fopid", "fsmc", "estimator"):
        assert src[f"{block}.impact_count"] == "plant.impact_count"
    assert src["gait.last_impact_time"] == "plant.last_impact_time"
    assert src["fopid.q[2]"] == "plant.q[2]" and src["fopid.q_d[1]"] == "gait.q_d[1]"
    assert src["fsmc.qdot_r[2]"] == "fopid.qdot_r[2]" and src["fsmc.p[1]"] == "plant.p[1]"
    assert src["fsmc.d_hat[2]"] == "estimator.d_hat[2]" and src["estimator.s[1]"] == "fsmc.s[1]"
    assert src["plant.tau[1]"] == "fsmc.tau[1]"
    # stamps (docs/equations.md §8): the gait's segment and sample time to the FOPID, its segment to the FSMC
    assert src["fopid.segment_d"] == "gait.segment" and src["fopid.t_d"] == "gait.t_sample"
    assert src["fsmc.segment_r"] == "fopid.segment" and src["fsmc.segment_e"] == "estimator.segment"
    assert len(system.connections) == 2 + 2 + 4 + 1 + 6 + 1 + 2 + 1 + 2 + 2 + 4
    # parameters as the reference loop completes them
    plant = system.component("plant").parameters
    assert plant["kappa"] == 0.1 and plant["t0"] == 0.0 and plant["q0"] == list(sc.plant["q0"])
    est = system.component("estimator").parameters
    assert est["rho"] == 0.1 and est["sigma"] == 0.85 and est["Ks4"] == 10.0   # sigma.. from [fsmc]
    assert system.component("gait").parameters["slope"] == sc.plant["slope"]


def test_rabbit_adaptive_wiring(fmu_dir):
    sc = load_scenario("rabbit_adaptive")
    system = system_from_scenario(sc, fmu_dir)
    assert list(fmu_names(sc).values()) == ["Rabbit", "RabbitGait", "Fopid4", "FsmcRabbit",
                                            "AdaptiveEstimatorRabbit"]
    assert system.validate() == []
    assert system.step_order() == ["gait", "fopid", "fsmc", "estimator", "plant"]
    src = _sources(system)
    # RABBIT: q = (q31, q32, q41, q42, q1); the four actuated joints are controlled
    assert [src[f"fopid.q[{i}]"] for i in range(1, 5)] == [f"plant.q[{i}]" for i in range(1, 5)]
    assert src["gait.q[5]"] == "plant.q[5]" and src["gait.qdot[3]"] == "plant.qdot[3]"
    assert src["estimator.tau[4]"] == "fsmc.tau[4]" and src["estimator.p[5]"] == "plant.p[5]"
    assert src["fsmc.d_hat[4]"] == "estimator.d_hat[4]"
    assert [e.target for e in system.inputs] == [f"plant.d_ext[{j}]" for j in range(1, 6)]
    assert [callable(e.value) for e in system.inputs] == [True, False, False, True, False]


def test_no_estimator_leaves_d_hat_at_its_start(fmu_dir):
    system = system_from_scenario(load_scenario("two_link_no_estimate"), fmu_dir)
    assert [c.name for c in system.components] == ["plant", "gait", "fopid", "fsmc"]
    use = system.component("fsmc").parameters["use_estimate"]   # a Boolean field: the Integer 0/1 the FMU declares
    assert use == 0 and type(use) is int
    warnings = system.validate()
    assert warnings == ["input 'fsmc.d_hat[1]' is unconnected (start value 0.0 used)",
                        "input 'fsmc.d_hat[2]' is unconnected (start value 0.0 used)",
                        "input 'fsmc.segment_e' is unconnected (start value -1 used)"]


def test_disturbance_is_the_reference_function_bit_for_bit():
    sc = load_scenario("two_link_fractional", {"disturbance": [
        {"joint": 1, "kind": "cos", "amplitude": 25.0, "omega": 2.0, "t_start": 2.0, "t_end": 4.0},
        {"joint": 1, "kind": "sin", "amplitude": 3.0, "omega": 7.0, "t_start": 3.0, "t_end": 5.0},
        {"joint": 2, "kind": "const", "amplitude": -1.5, "t_start": 1.0}]})
    inputs = disturbance_inputs(sc, 2)
    t = sc.start + sc.step * np.arange(sc.n_steps + 1)
    for k in range(0, len(t), 7):
        d = sc.d_ext(float(t[k]), 2)
        got = [e.value(float(t[k])) if callable(e.value) else e.value for e in inputs]
        assert got[0] == d[0] and got[1] == d[1]      # exact equality: same operations
    assert isinstance(inputs[0].value, JointDisturbance) and len(inputs[0].value.disturbances) == 2
    assert inputs[0].value(3.5) == pytest.approx(25 * math.cos(7.0) + 3 * math.sin(24.5), abs=1e-12)
    assert inputs[0].value(5.0) == 0.0 and inputs[1].value(0.999) == 0.0 and inputs[1].value(1.0) == -1.5


def test_refusals(fmu_dir):
    sc = load_scenario("two_link_fractional", {"plant.m": 6.0})
    with pytest.raises(ScenarioError, match=r"m = 6\.0 cannot be co-simulated"):
        system_from_scenario(sc, fmu_dir)
    with pytest.raises(ScenarioError, match="not a closed loop"):
        system_from_scenario(load_scenario("fopid_alpha_sweep"), fmu_dir)
    with pytest.raises(ScenarioError, match="algorithm = 'rk4'"):
        system_from_scenario(load_scenario("two_link_fractional"), fmu_dir, algorithm="rk4")
    with pytest.raises(TypeError, match="expected a Scenario.*got str 'two_link_fractional'"):
        system_from_scenario("two_link_fractional", fmu_dir)   # resolved once, by the caller
    # the default slope (7.5 deg) written out in the scenario is not an override
    assert "slope" in load_scenario("two_link_fractional").plant
    assert scenario_parameters(load_scenario("two_link_fractional", {"plant.stance_leg": 2}))["plant"]["stance_leg0"] == 2
