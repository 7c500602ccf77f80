"""RABBIT walks on the full hybrid plant: ideal output-zeroing control and the paper's controllers."""

import numpy as np
import pytest

from fobiped_fmu.gait.rabbit import load_rabbit_gait, poincare_eigenvalue, simulate_ideal_walk


@pytest.fixture(scope="module")
def gait():
    return load_rabbit_gait()


def test_ideal_controller_walks_three_steps(gait):
    r = simulate_ideal_walk(gait, t_stop=2.3, speed_scale=1.0)
    assert not r["fallen"], r["fall_reason"]
    assert len(r["impact_times"]) == 3
    steps = np.diff(np.concatenate([[0.0], r["impact_times"]]))
    np.testing.assert_allclose(steps, gait.period, atol=2e-3)     # periodic at the designed period
    assert np.all(r["friction_ratio"] < 0.7)
    assert r["tau_max"] < 30.0


def test_poincare_eigenvalue_from_simulation(gait):
    """10 % slower start: the section values converge back at the rate of the designed eigenvalue."""
    r = simulate_ideal_walk(gait, t_stop=5.5, speed_scale=0.9)
    assert not r["fallen"], r["fall_reason"]
    z = r["zeta_mid"]
    assert len(z) >= 6
    lam = poincare_eigenvalue(z)
    assert lam < 1.0
    assert abs(lam - gait.eigenvalue) < 0.03
    # converging back: the distance to the last value shrinks every step
    assert np.all(np.diff(np.abs(z - z[-1])[:-1]) < 0)


@pytest.mark.slow
def test_recovers_from_faster_start(gait):
    r = simulate_ideal_walk(gait, t_stop=10.0, speed_scale=1.1)
    assert not r["fallen"]
    steps = np.diff(np.concatenate([[0.0], r["impact_times"]]))
    assert abs(steps[0] - gait.period) > 0.05 and abs(steps[-1] - gait.period) < 2e-3
    assert abs(poincare_eigenvalue(r["zeta_mid"]) - gait.eigenvalue) < 0.03


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="FSMC differences p_r = M qdot_r* including the measured torso velocity; on RABBIT "
                          "that one-sample loop has gain about -6 (docs/rabbit_gait.md) and the torques diverge "
                          "within 10 ms. Remove this marker when the FSMC treats the torso acceleration implicitly.")
def test_paper_controllers_walk_three_steps_through_run_reference():
    from fobiped_fmu.reference import run_reference
    res = run_reference("rabbit_no_disturbance", overrides={"time.stop": 2.3})
    assert not res.summary["fallen"], res.summary.get("fall_reason")
    assert len(res.summary["impacts"]) == 3
    steps = np.diff(np.concatenate([[0.0], res.summary["impacts"]]))
    np.testing.assert_allclose(steps, load_rabbit_gait().period, atol=0.02)
    assert max(res.summary["rmse"].values()) < 0.02
