"""Two-link gait: end points, impact-consistent velocities, swing-foot clearance, late impact."""

import math

import numpy as np
import pytest

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.blocks.catalogue import block_for
from fobiped_fmu.blocks.gait import TwoLinkGait
from fobiped_fmu.blocks.robots import get_robot

D = math.pi / 180


@pytest.fixture(scope="module")
def gait():
    return TwoLinkGait()


def test_end_points_and_velocities(gait):
    q0, v0 = gait.desired(0.0)
    q1, v1 = gait.desired(1.0)
    np.testing.assert_allclose(q0, [12.5 * D, -27.5 * D], rtol=0, atol=1e-12)
    np.testing.assert_allclose(q1, [-27.5 * D, 12.5 * D], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v1, [-0.8, 0.3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v0, gait.qdot_start, rtol=0, atol=1e-12)
    assert np.all(np.abs(v1) > 0.1)          # the legs are still moving at the impact


def test_start_velocity_is_the_impact_map_of_the_end_state(gait):
    model = get_robot("two_link")
    q1, v1 = gait.desired(1.0)
    imp = model.impact(q1, v1)
    q0, v0 = gait.desired(0.0)
    np.testing.assert_allclose(imp.q_plus, q0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(imp.qdot_plus, v0, rtol=0, atol=1e-12)


def test_velocity_is_the_derivative_of_the_position(gait):
    eps = 1e-6
    for tau in np.linspace(0.01, 1.3, 37):
        qp, _ = gait.desired(tau + eps)
        qm, _ = gait.desired(tau - eps)
        _, v = gait.desired(tau)
        np.testing.assert_allclose((qp - qm) / (2 * eps), v, rtol=0, atol=1e-7)


def test_swing_foot_clearance_and_foot_coming_down(gait):
    model = get_robot("two_link")
    phi = 7.5 * D
    taus = np.linspace(0.0, 1.0, 2001)
    g = np.array([model.guard(gait.desired(t)[0]) for t in taus])
    sigma = np.array([sum(gait.desired(t)[0]) + 2 * phi for t in taus])
    tp = gait.t_p
    after = (taus > tp + 1e-3) & (taus < 1.0 - 1e-3)
    before = (taus > 1e-3) & (taus < tp - 1e-3)
    assert np.all(sigma[after] > 0.0) and np.all(g[after] > 0.0)     # q1 + q2 > -2 phi after mid-stance
    assert np.all(sigma[before] < 0.0) and np.all(g[before] > 0.0)
    assert np.max(g[taus > tp]) > 0.015                               # > 1.5 cm in the second half
    q, v = gait.desired(1.0)
    assert model.guard_rate(q, v) < -0.1                              # the foot comes down (m/s)
    q0, v0 = gait.desired(0.0)
    assert model.guard_rate(q0, v0) > 0.05                            # and lifts off at the start


def test_late_impact_continues_linearly_and_c1(gait):
    qT, vT = gait.desired(1.0)
    q, v = gait.desired(1.25)
    np.testing.assert_allclose(q, qT + 0.25 * vT, rtol=0, atol=1e-14)
    np.testing.assert_allclose(v, vT, rtol=0, atol=1e-14)
    assert sum(q) + 2 * 7.5 * D < 0.0                                 # the desired foot is below ground


def test_phase_from_last_impact_time(gait):
    out = gait.step(3.4567, 1e-3, {"impact_count": 3, "last_impact_time": 3.0001})
    q, v = gait.desired(3.4567 - 3.0001)
    assert np.array_equal(out["q_d"], q) and np.array_equal(out["qdot_d"], v)
    assert out["phase"] == pytest.approx(0.4566, abs=1e-12)
    assert gait.feedthrough["q_d"] == ("impact_count", "last_impact_time")


def test_gait_by_robot_name():
    g = block_for("gait", "two_link").build("two_link", {"step_time": 1.0})
    assert isinstance(g, TwoLinkGait) and g.params.step_time == 1.0


@pytest.mark.parametrize("kw,needle", [
    ({"step_time": 0.0}, "step_time"), ({"qdot_end": (0.3, 0.3)}, "qdot_end"),
    ({"q_start": (0.2, -0.3)}, "q_start"), ({"clearance": -1.0}, "clearance"),
    ({"slope": 2.0}, "slope"), ({"qdot_start": (0.5, 0.2)}, "qdot_start"),
])
def test_bad_parameters(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        TwoLinkGait(**kw)
