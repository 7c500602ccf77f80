"""RABBIT walks on the full hybrid plant: ideal output-zeroing control and the paper's controllers."""

import numpy as np
import pytest

from fobiped_fmu.design.hzd import poincare_eigenvalue, simulate_ideal_walk
from fobiped_fmu.blocks.gait.rabbit import load_rabbit_gait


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


def _impacts(res):
    """Impact times, normal and tangential impulses (one entry per impact) of a run."""
    c = res.columns
    lt = np.asarray(c["plant.last_impact_time"], dtype=float)
    idx = np.nonzero(np.diff(lt) != 0.0)[0] + 1
    return (lt[idx], np.asarray(c["plant.impulse_n"], dtype=float)[idx],
            np.asarray(c["plant.impulse_t"], dtype=float)[idx])


def _assert_impacts_in_cone(res, mu=0.7):
    times, jn, jt = _impacts(res)
    assert len(times) > 0
    assert np.all(jn > 0.0), jn
    assert np.all(np.abs(jt) <= mu * jn), np.abs(jt) / jn
    assert not np.any(np.asarray(res.columns["plant.friction_violation"], dtype=bool))


def test_paper_controllers_walk_three_steps_through_run_reference():
    from fobiped_fmu.loop.reference import run_reference
    res = run_reference("rabbit_no_disturbance", overrides={"time.stop": 2.3})
    assert not res.summary["fallen"], res.summary.get("fall_reason")
    assert len(res.summary["impacts"]) == 3
    steps = np.diff(np.concatenate([[0.0], res.summary["impacts"]]))
    np.testing.assert_allclose(steps, load_rabbit_gait().period, atol=0.02)
    assert max(res.summary["rmse"].values()) < 0.02
    _assert_impacts_in_cone(res)


def test_fsmc_terms_sum_to_tau_and_no_spurious_disturbance_on_rabbit():
    """No disturbance, no model error: the fractional estimator, which estimates the lumped
    disturbance of the sliding dynamics, must stay near 0. Before the FSMC's uncontrolled
    acceleration included -(M^-1 Mdot qdot)_u the estimate on joint 1 had RMS 1.17 N m (the
    missing velocity term, RMS 1.37 N m); with it 0.51 N m (discretisation)."""
    from fobiped_fmu.loop.reference import build_blocks, run_reference
    from fobiped_fmu.scenario.file import load_scenario
    ov = {"time.stop": 3.0, "plant.kappa": 0.0, "disturbance": []}
    sc = load_scenario("rabbit_fractional", ov)
    res = run_reference(sc)
    assert not res.summary["fallen"]
    c, t = res.columns, res.time
    dh = np.stack([c[f"estimator.d_hat[{i}]"] for i in range(1, 5)], axis=1)
    win = t >= 0.5
    assert np.all(np.sqrt(np.mean(dh[win] ** 2, axis=0)) < 0.8), np.sqrt(np.mean(dh[win] ** 2, axis=0))
    # the diagnostic decomposition of the law reproduces the recorded torque on a replay
    fs = build_blocks(sc)["fsmc"]
    fs.record_terms = True
    col = lambda name, k, r: np.array([c[f"{name}[{i}]"][r] for i in range(1, k + 1)])
    for r in range(0, 800):
        o = fs.step(float(t[r]), sc.step, {"q": col("plant.q", 5, r), "p": col("plant.p", 5, r),
                                           "qdot_r": col("fopid.qdot_r", 4, r), "d_hat": dh[r],
                                           "impact_count": int(c["plant.impact_count"][r]),
                                           "segment_r": int(c["fopid.segment"][r]),
                                           "segment_e": int(c["estimator.segment"][r])})
        np.testing.assert_array_equal(o["tau"], col("fsmc.tau", 4, r))
        np.testing.assert_allclose(sum(fs.terms.values()), o["tau"], rtol=1e-9, atol=1e-9)


PAPER_CASES = [("rabbit_no_disturbance", None), ("rabbit_adaptive", None), ("rabbit_adaptive", "kappa_minus"),
               ("rabbit_no_estimate", None), ("rabbit_fractional", None), ("rabbit_fractional", "kappa_minus"),
               ("rabbit_robustness_adaptive", None), ("rabbit_robustness_fractional", None)]


@pytest.mark.slow
@pytest.mark.parametrize("name,variant", PAPER_CASES)
def test_paper_case_walks_to_its_end(name, variant):
    from fobiped_fmu.loop.reference import run_reference
    from fobiped_fmu.scenario.file import load_scenario
    sc = load_scenario(name)
    if variant:
        sc = sc.variant(variant)
    res = run_reference(sc)
    assert not res.summary["fallen"], res.summary.get("fall_reason")
    assert abs(res.time[-1] - sc.stop) < 1e-9
    _assert_impacts_in_cone(res)
    times, _, _ = _impacts(res)
    steps = np.diff(np.concatenate([[sc.start], times]))
    assert len(times) >= int((sc.stop - sc.start) / 0.8)          # no stall: steps of at most about 0.8 s
    assert np.all((steps > 0.6) & (steps < 0.8)), steps
    if name == "rabbit_no_disturbance":                          # periodic at the designed period
        np.testing.assert_allclose(steps, load_rabbit_gait().period, atol=5e-3)
    assert max(res.summary["rmse"].values()) < 0.01
