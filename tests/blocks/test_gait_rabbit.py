"""RABBIT gait: the committed gait data, the Bezier virtual constraints and the RabbitGait block."""

import json
import math

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError
from fobiped_fmu.design.hzd import HybridZeroDynamics
from fobiped_fmu.blocks.gait.rabbit import RabbitGait, VirtualConstraints, bezier, load_rabbit_gait
from fobiped_fmu.blocks.robots import description_hash, rabbit


@pytest.fixture(scope="module")
def model():
    return rabbit()


@pytest.fixture(scope="module")
def gait():
    return load_rabbit_gait()


@pytest.fixture(scope="module")
def hzd(model, gait):
    vc = VirtualConstraints(gait.alpha, gait.theta_plus, gait.theta_minus, model)
    return vc, HybridZeroDynamics(vc).evaluate(201)


def test_gait_file_matches_robot_and_phase(model, gait):
    assert gait.info["description_hash"] == description_hash(model.description)
    assert gait.info["degree"] == 5 and gait.alpha.shape == (6, 4)
    # phase stored in the file is the robot's own phase(q)
    for q in (gait.q_plus, gait.q_minus):
        assert abs(model.phase(q) - (np.dot(gait.info["phase"]["c"], q) + gait.info["phase"]["c0"])) < 1e-12
    assert abs(model.phase(gait.q_plus) - gait.theta_plus) < 1e-12
    assert abs(model.phase(gait.q_minus) - gait.theta_minus) < 1e-12


def test_periodicity_through_impact_map(model, gait):
    """The impact map of the pre-impact fixed point gives the stored post-impact state and the
    Bezier start (alpha_0, alpha_1): impact invariance of the virtual constraints."""
    assert abs(model.guard(gait.q_minus)) < 1e-10            # swing toe on the ground
    assert model.swing_foot(gait.q_minus)[0] > 0.35           # ahead by the step length
    imp = model.impact(gait.q_minus, gait.qdot_minus)
    np.testing.assert_allclose(imp.q_plus, gait.q_plus, atol=1e-12)
    np.testing.assert_allclose(imp.qdot_plus, gait.qdot_plus, atol=1e-9)
    vc = VirtualConstraints(gait.alpha, gait.theta_plus, gait.theta_minus, model)
    np.testing.assert_allclose(vc.h(gait.theta_plus), gait.q_plus[:4], atol=1e-12)
    # post-impact velocity lies on the constraint surface: qdot+ = Phi'(theta+) theta_dot+
    _, dphi, _ = vc.phi(gait.theta_plus)
    thd = model.phase_gradient() @ gait.qdot_plus
    np.testing.assert_allclose(dphi[0] * thd, gait.qdot_plus, atol=1e-9)
    # pre-impact velocity too
    _, dphi_m, _ = vc.phi(gait.theta_minus)
    np.testing.assert_allclose(dphi_m[0] * (model.phase_gradient() @ gait.qdot_minus), gait.qdot_minus, atol=1e-9)


def test_stored_figures_reproduced_by_zero_dynamics(gait, hzd):
    _, r = hzd
    assert r["exists"]
    assert abs(r["eigenvalue"] - gait.eigenvalue) < 1e-9
    assert abs(r["period"] - gait.period) < 1e-9
    assert abs(r["step_length"] - gait.step_length) < 1e-12
    # the fixed point after one step returns to itself: zeta- = delta^2 zeta- - V_zero(theta-)
    assert abs(r["eigenvalue"] * r["zeta_minus"] - r["V_zero"][-1] - r["zeta_minus"]) < 1e-9 * r["zeta_minus"]
    assert gait.eigenvalue < 0.9 and 0.6 <= gait.period <= 1.0


def test_gait_constraints(model, gait, hzd):
    vc, r = hzd
    tol = 1e-5
    assert gait.speed >= 0.6 - tol and r["speed"] >= 0.6 - tol
    assert gait.step_length >= 0.35
    s = r["s"]
    foot_y = r["swing_foot"][:, 1]
    assert foot_y[(s >= 0.3) & (s <= 0.7)].min() >= 0.05 - tol            # 5 cm clearance mid-step
    assert foot_y[(s > 0.02) & (s < 0.98)].min() > 0.0                      # no scuff inside the step
    assert r["swing_foot_velocity"][-1, 1] < -0.05                          # toe coming down at impact
    assert r["liftoff_velocity"][1] > 0.05                                  # trailing toe lifts off
    ft, fn = r["impulse"]
    assert fn > 0 and abs(ft) <= 0.7 * fn                                   # impulse inside the cone
    imp = model.impact(gait.q_minus, gait.qdot_minus)
    assert imp.in_friction_cone
    grf = r["grf"]
    assert grf[:, 1].min() >= 50.0 and np.all(np.abs(grf[:, 0]) <= 0.7 * grf[:, 1])
    assert vc.h(r["theta"])[:, 2:].max() <= 1e-6                            # knees bend the human way
    assert np.abs(r["u"]).max() <= 150.0
    assert r["zeta_margin"] > 0.0 and np.all(r["I"] * np.sign(r["I"][0]) > 0)  # theta monotonic
    for key, value in gait.info["constraint_min"].items():
        assert value >= -1e-6, key


def test_reaction_equals_total_weight_on_average(model, gait, hzd):
    """Mean normal reaction over a step (time average) = total weight minus the momentum change of
    the COM, which is periodic apart from the impulses; check it against the weight to 10 %."""
    _, r = hzd
    t = r["t"]
    mean_fn = np.trapezoid(r["grf"][:, 1], t) / t[-1]
    p = model.params
    weight = (p.m_torso + 2 * p.m_femur + 2 * p.m_tibia) * p.g
    assert abs(mean_fn + gait.info["impulse"][1] / t[-1] - weight) < 0.1 * weight


def test_bezier_derivatives_against_finite_differences():
    alpha = np.array([[0.1, -0.2], [0.5, 0.3], [-0.4, 0.8], [0.2, 0.0], [0.7, -0.6], [0.3, 0.4]])
    s = np.linspace(0.05, 0.95, 7)
    e = 1e-6
    d1 = (bezier(alpha, s + e) - bezier(alpha, s - e)) / (2 * e)
    d2 = (bezier(alpha, s + e) - 2 * bezier(alpha, s) + bezier(alpha, s - e)) / e ** 2
    np.testing.assert_allclose(bezier(alpha, s, 1), d1, atol=1e-8)
    np.testing.assert_allclose(bezier(alpha, s, 2), d2, atol=1e-3)
    np.testing.assert_allclose(bezier(alpha, 0.0), alpha[0], atol=1e-15)   # end points
    np.testing.assert_allclose(bezier(alpha, 1.0), alpha[-1], atol=1e-15)
    np.testing.assert_allclose(bezier(alpha, 1.0, 1), 5 * (alpha[5] - alpha[4]), atol=1e-12)


def test_qdot_d_against_finite_difference_of_q_d(model, gait):
    """Along a state trajectory q(t), qdot_d(t) = d/dt q_d(q(t)) (central difference, 1e-6)."""
    blk = RabbitGait(model=model)
    rng = np.random.default_rng(7)
    for s_mid in (0.2, 0.5, 0.8):
        th = gait.theta_plus + s_mid * (gait.theta_minus - gait.theta_plus)
        q0 = blk.vc.phi(th)[0][0] + rng.normal(0, 0.02, 5)
        qdot = rng.normal(0, 1.0, 5)
        e = 1e-6
        out = blk.step(0.0, 1e-3, {"impact_count": 0, "last_impact_time": 0.0, "q": q0, "qdot": qdot})
        qd_dot = out["qdot_d"].copy()
        hi = blk.step(0.0, 1e-3, {"q": q0 + e * qdot, "qdot": qdot})["q_d"]
        lo = blk.step(0.0, 1e-3, {"q": q0 - e * qdot, "qdot": qdot})["q_d"]
        np.testing.assert_allclose(qd_dot, (hi - lo) / (2 * e), atol=1e-6)


def test_block_outputs_and_protocol(model, gait):
    blk = RabbitGait(model=model)
    names = [p.name for p in blk.output_ports()]
    assert names == ["q_d", "qdot_d", "theta", "s_phase", "segment", "t_sample"]
    assert [p.size for p in blk.input_ports()] == [0, 0, 5, 5]
    out = blk.outputs   # valid after reset: the fixed point just after impact
    assert out["s_phase"] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(out["q_d"], gait.q_plus[:4], atol=1e-12)
    out = blk.step(0.5, 1e-3, {"impact_count": 3, "last_impact_time": 0.2, "q": gait.q_minus, "qdot": gait.qdot_minus})
    assert out["theta"] == pytest.approx(gait.theta_minus, abs=1e-12)
    assert out["s_phase"] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(out["qdot_d"], gait.qdot_minus[:4], atol=1e-9)
    state = json.loads(json.dumps(blk.get_state()))
    a = blk.step(0.6, 1e-3, {"q": gait.q_plus, "qdot": gait.qdot_plus})
    blk2 = RabbitGait(model=model)
    blk2.set_state(state)
    assert blk2.outputs["theta"] == pytest.approx(gait.theta_minus, abs=0)
    b = blk2.step(0.6, 1e-3, {"q": gait.q_plus, "qdot": gait.qdot_plus})
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # beyond the extrapolation margin h_d is held and qdot_d = 0
    q_far = gait.q_minus.copy()
    q_far[4] -= 0.5 * (gait.theta_minus - gait.theta_plus)   # theta 0.5 past theta-
    far = blk.step(0.7, 1e-3, {"q": q_far, "qdot": gait.qdot_minus})
    assert far["s_phase"] == 1.0 and np.all(far["qdot_d"] == 0.0)
    np.testing.assert_allclose(far["q_d"], blk.vc.h(gait.theta_plus + 1.1 * (gait.theta_minus - gait.theta_plus)))


def test_errors_name_the_parameter(model):
    with pytest.raises(ParameterError, match="s_margin"):
        RabbitGait(model=model, s_margin=-1.0)
    with pytest.raises(ParameterError, match="gait_file"):
        RabbitGait(model=model, gait_file="no/such/file.json")
    blk = RabbitGait(model=model)
    with pytest.raises(InputError, match=r"q\[2\]"):
        blk.step(0.0, 1e-3, {"q": [0, math.nan, 0, 0, 0], "qdot": np.zeros(5)})
    with pytest.raises(InputError, match="qdot"):
        blk.step(0.0, 1e-3, {"q": np.zeros(5), "qdot": np.zeros(4)})


def test_gait_parameters_are_numbers_checked_and_a_file_fills_them(tmp_path):
    """RabbitGaitParams holds the gait as numbers (what the FMUs carry); gait_file fills them from
    a file (the packaged one: the defaults, bit for bit); bad numbers are refused naming them."""
    import json

    from fobiped_fmu.blocks.gait.rabbit import DEFAULT_GAIT_FILE, RabbitGaitParams, resolve_gait_file
    from importlib.resources import files

    text = (files("fobiped_fmu.blocks.gait") / "data" / DEFAULT_GAIT_FILE).read_text("utf-8")
    path = tmp_path / "g.json"
    path.write_text(text, "utf-8")
    default, from_file = RabbitGaitParams(), RabbitGaitParams(gait_file=str(path))
    for k in ("alpha", "theta_plus", "theta_minus", "q_plus", "qdot_plus"):
        assert getattr(from_file, k) == getattr(default, k), k
    assert resolve_gait_file({"gait_file": "", "s_margin": 0.2}) == {"s_margin": 0.2}
    d = json.loads(text)
    assert resolve_gait_file({"gait_file": str(path)})["alpha"][5][3] == d["alpha"][5][3]
    for kw, needle in (({"theta_plus": "x"}, "theta_plus = 'x' is not a number"),
                       ({"alpha": [[1.0]]}, r"alpha has shape \(1, 1\), expected \(6, 4\)"),
                       ({"q_plus": [0.0, 0.0, 0.0, 0.0, 2e3]}, r"q_plus\[5\] = 2000.0 is outside"),
                       ({"theta_minus": d["theta_plus"]}, "theta_plus = theta_minus")):
        with pytest.raises(ParameterError, match=needle):
            RabbitGaitParams(**kw)
