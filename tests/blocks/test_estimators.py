"""Fractional and adaptive estimators (docs/equations.md §4) in closed loop with the FSMC on a unit
double integrator (M = 1, H = p²/2, B = S = 1; a test model, not a robot), and parameter checks."""

import json
import math

import numpy as np
import pytest

from fobiped_fmu.blocks.control import Fopid, Fsmc
from fobiped_fmu.errors import ParameterError
from fobiped_fmu.blocks.estimators import AdaptiveEstimator, FractionalEstimator

H = 1e-3


class UnitModel:
    name = "unit"
    n = m = 1
    B = np.eye(1)
    S = np.eye(1)
    controlled = [0]
    channel_perm = [0]

    def M(self, q):
        return np.eye(1)

    def grad_qH(self, q, p):
        return np.zeros(1)


def closed_loop(kind, d=25.0, T=1.0, h=H):
    """q_d = 0, constant disturbance d on the momentum; exact hold-over-the-step integration."""
    model = UnitModel()
    fo = Fopid(channels=1, channel_perm=(0,))
    fs = Fsmc(model=model)
    est = FractionalEstimator(channels=1, channel_perm=(0,)) if kind == "fractional" else AdaptiveEstimator(model=model)
    q, p = np.zeros(1), np.zeros(1)
    t_out, dh_out = [], []
    for k in range(int(round(T / h)) + 1):
        t = k * h
        f = fo.step(t, h, {"q": q, "q_d": [0.0], "qdot_d": [0.0]})
        c = fs.step(t, h, {"q": q, "p": p, "qdot_r": f["qdot_r"], "d_hat": est.outputs["d_hat"]})
        t_out.append(t)
        dh_out.append(est.outputs["d_hat"][0])
        if kind == "fractional":
            est.step(t, h, {"s": c["s"]})
        else:
            est.step(t, h, {"q": q, "p": p, "tau": c["tau"], "s": c["s"]})
        a = c["tau"][0] + d
        q = q + h * p + 0.5 * h * h * a
        p = p + h * a
    return np.array(t_out), np.array(dh_out)


def test_fractional_estimator_is_a_first_order_lag_of_time_constant_rho():
    d, rho = 25.0, 0.1
    t, dh = closed_loop("fractional", d=d)
    lag = d * (1.0 - np.exp(-t / rho))
    assert abs(dh[np.searchsorted(t, rho)] - lag[np.searchsorted(t, rho)]) < 0.03 * d
    assert abs(dh[np.searchsorted(t, 2 * rho)] - lag[np.searchsorted(t, 2 * rho)]) < 0.03 * d
    late = t >= 5 * rho
    # d_hat carries a period-2h alternation from the sign(e_v) chattering of the sampled law
    # (about +-0.13 N m here, independent of d): the two-sample mean is within 1 %, every sample
    # within 1.5 %
    mean2 = 0.5 * (dh[1:] + dh[:-1])
    assert np.max(np.abs(mean2[late[1:]] - d)) < 0.01 * d
    assert np.max(np.abs(dh[late] - d)) < 0.015 * d


def test_adaptive_estimator_converges_at_rate_Ke1():
    d, Ke1, Ke2 = 25.0, 12.5, 7.5
    t, dh = closed_loop("adaptive", d=d)
    err = np.abs(d - dh)
    # |d~(t)| <= |d~(0)| exp(-Ke1 t) + Ke2/Ke1 (the sign(s) term's offset), and it does converge
    assert np.all(err <= d * np.exp(-Ke1 * t) + Ke2 / Ke1)
    assert err[np.searchsorted(t, 0.1)] > 0.2 * d * math.exp(-Ke1 * 0.1)     # not faster than a jump
    assert np.max(err[t >= 0.5]) < 0.005 * d


def test_adaptive_beats_fractional_on_the_constant_disturbance():
    d = 25.0
    t, dh_f = closed_loop("fractional", d=d)
    _, dh_a = closed_loop("adaptive", d=d)
    rms = lambda x: float(np.sqrt(np.mean(x ** 2)))  # noqa: E731
    assert rms(d - dh_a) < rms(d - dh_f)


def test_fractional_estimator_is_integrating_and_starts_at_zero():
    est = FractionalEstimator()
    assert est.feedthrough == {"d_hat": ()}
    assert np.all(est.outputs["d_hat"] == 0.0)
    out = est.step(0.0, H, {"s": [0.2, -0.1]})
    # d_hat_1 from s_0 alone: no integral yet and the Caputo derivative is 0 at the first sample
    assert np.all(out["d_hat"] == 0.0)
    out = est.step(H, H, {"s": [0.2, -0.1]})
    g = 15 * np.array([0.2, -0.1]) + 10 * np.sign([0.2, -0.1]) * np.abs([0.2, -0.1]) ** 0.75
    np.testing.assert_allclose(out["d_hat"], H * g / 0.1, rtol=1e-12)


def test_adaptive_memory_policies():
    from fobiped_fmu.blocks.robots import get_robot
    model = get_robot("two_link")
    q, qdot = np.array([0.2, -0.4]), np.array([-0.6, -0.1])
    p = model.M(q) @ qdot
    res = {}
    for pol in ("keep", "relabel", "reset"):
        est = AdaptiveEstimator(memory_policy=pol)
        for k in range(20):
            est.step(k * H, H, {"q": q, "p": p, "tau": [3.0, -1.0], "s": [0.1, -0.2], "impact_count": 0})
        before = est.outputs["d_hat"].copy()
        est.step(20 * H, H, {"q": q[::-1], "p": p, "tau": [3.0, -1.0], "s": [0.1, -0.2], "impact_count": 1})
        res[pol] = (before, est.outputs["d_hat"].copy())
    step = H * 7.5 * np.sign([0.1, -0.2])     # no measurement right after the impact: only the K_e2 term
    np.testing.assert_allclose(res["keep"][1], res["keep"][0] + step, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["relabel"][1], res["relabel"][0][::-1] + step, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["reset"][1], step, rtol=0, atol=1e-12)


def test_estimator_state_round_trip():
    est = FractionalEstimator()
    for k in range(30):
        est.step(k * H, H, {"s": [math.sin(k * 0.1), math.cos(k * 0.2)]})
    st = json.loads(json.dumps(est.get_state()))
    a = [est.step(k * H, H, {"s": [0.1 * k, -0.05 * k]})["d_hat"].copy() for k in range(30, 60)]
    est2 = FractionalEstimator()
    est2.set_state(st)
    b = [est2.step(k * H, H, {"s": [0.1 * k, -0.05 * k]})["d_hat"].copy() for k in range(30, 60)]
    assert np.array_equal(np.array(a), np.array(b))


@pytest.mark.parametrize("kw,needle", [({"rho": 0.0}, "rho"), ({"rho": -0.1}, "rho"), ({"sigma": 1.0}, "sigma"),
                                       ({"mu": 1.5}, "mu"), ({"Ks3": -1.0}, "Ks3"), ({"channels": 3}, "channel_perm"),
                                       ({"memory_policy": "drop"}, "memory_policy")])
def test_fractional_estimator_bad_parameters(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        FractionalEstimator(**kw)


@pytest.mark.parametrize("kw,needle", [({"Ke1": 0.0}, "Ke1"), ({"Ke2": [[1.0, 3.0], [3.0, 1.0]]}, "Ke2"),
                                       ({"Ke1": [1.0, 2.0, 3.0]}, "Ke1"), ({"robot": "atlas"}, "robot")])
def test_adaptive_estimator_bad_parameters(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        AdaptiveEstimator(**kw)


# ---- the estimators' target on an underactuated robot (docs/equations.md §4a) -----------------------
def _const_disturbance_run(estimator: str):
    from fobiped_fmu.loop.reference import run_reference
    from fobiped_fmu.scenario.file import load_scenario

    raw = load_scenario("rabbit_robustness_fractional").to_dict()
    raw.update(estimator=estimator, estimator_params={})
    raw.pop("variants", None)
    raw["plant"]["kappa"] = 0.0
    raw["disturbance"] = [{"joint": 1, "kind": "const", "amplitude": 10.0, "t_start": 0.2, "t_end": 100.0}]
    raw["time"]["stop"] = 2.5
    return run_reference(raw)


@pytest.mark.parametrize("estimator", ["adaptive", "fractional"])
def test_rabbit_estimators_converge_to_the_sliding_target(estimator):
    """RABBIT, kappa = 0, a constant 10 N m on joint 1 (q31) from 0.2 s, 2.5 s (3 impacts): each
    estimator converges to P d, the disturbance in the sliding dynamics, not to S d. Measured on the
    kept samples (t >= 0.5 s, 0.3 s after each impact excluded: both estimators restart at an impact,
    time constants 1/K_e1 = 80 ms and rho = 0.1 s): error vs P d 0.45 / 0.09 / 0.19 / 0.08 N m
    (adaptive), 1.5 / 0.24 / 0.64 / 0.08 (fractional), with P d of RMS 60.5 / 0.45 / 25.7 / 0.19;
    against S d the error is ~50 / 25 N m on channels 1 and 3. Bounds: 5 % of the target's RMS on the
    channels it loads (1, 3), 0.5 N m (5 % of the amplitude) on the others."""
    from fobiped_fmu.results.metrics import estimator_target, impact_times
    from fobiped_fmu.blocks.robots import get_robot

    r = _const_disturbance_run(estimator)
    t = r.time
    q = np.stack([r.columns[f"plant.q[{j}]"] for j in range(1, 6)], axis=1)
    d = np.stack([r.columns[f"plant.d_ext[{j}]"] + r.columns[f"plant.d_model[{j}]"] for j in range(1, 6)], axis=1)
    target = estimator_target(get_robot("rabbit"), q, d)
    dh = np.stack([r.columns[f"estimator.d_hat[{i}]"] for i in range(1, 5)], axis=1)
    keep = t >= 0.5
    for ti in impact_times(r):
        keep &= ~((t >= ti) & (t < ti + 0.3))
    err = np.sqrt(np.mean((target - dh)[keep] ** 2, axis=0))
    rms = np.sqrt(np.mean(target[keep] ** 2, axis=0))
    assert len(impact_times(r)) == 3 and rms[0] > 4 * 10.0   # P amplifies joint 1 on channel 1
    assert err[0] < 0.05 * rms[0] and err[2] < 0.05 * rms[2], (err, rms)
    assert err[1] < 0.5 and err[3] < 0.5, err
    err_Sd = np.sqrt(np.mean((d[:, :4] - dh)[keep] ** 2, axis=0))
    assert err_Sd[0] > 10 * err[0]


def test_target_is_S_d_on_the_two_link_walker():
    from fobiped_fmu.results.metrics import estimator_target
    from fobiped_fmu.blocks.robots import get_robot

    model = get_robot("two_link")
    rng = np.random.default_rng(3)
    q, d = rng.standard_normal((50, 2)), rng.standard_normal((50, 2))
    assert np.array_equal(model.sliding_projection(q[0]), model.S)
    assert np.array_equal(estimator_target(model, q, d), d @ model.S.T)
    # on RABBIT P differs from S exactly in the torso column's coupling: P B = S B - S M_u (M^-1 B)_u
    rabbit = get_robot("rabbit")
    qr = np.array([0.1, -0.2, -0.3, -0.1, 0.05])
    P = rabbit.sliding_projection(qr)
    M = rabbit.M(qr)
    np.testing.assert_allclose(P, rabbit.S - rabbit.S @ M[:, [4]] @ np.linalg.inv(M)[[4], :], atol=1e-12)
    np.testing.assert_allclose(P @ M[:, 4], 0.0, atol=1e-9)   # a pure torso acceleration is invisible


@pytest.mark.parametrize("policy", ["reset", "relabel", "keep"])
def test_fsmc_applies_the_policy_to_a_pre_impact_estimate(policy):
    """At the impact sample the FSMC's d_hat is stamped with the old impact count: it uses the policy's
    value at that sample (reset 0, relabel permuted, keep as is); estimate_policy = False uses it raw."""
    from fobiped_fmu.blocks.control import Fsmc
    from fobiped_fmu.blocks.core import evaluate

    q, p = np.array([0.2, -0.45]), np.array([-9.5, 1.0])
    d_hat = np.array([30.0, -7.0])
    ins = {"q": q, "p": p, "qdot_r": np.array([-0.6, -0.1]), "impact_count": 1}
    expect = {"reset": np.zeros(2), "relabel": d_hat[[1, 0]], "keep": d_hat}[policy]
    for rule in (True, False):
        c = Fsmc(memory_policy=policy, estimate_policy=rule)
        got = evaluate(c, 0.0, 1e-3, {**ins, "d_hat": d_hat, "segment_e": 0})["tau"]
        ref = evaluate(c, 0.0, 1e-3, {**ins, "d_hat": expect if rule else d_hat, "segment_e": 1})["tau"]
        assert np.array_equal(got, ref), (policy, rule)


# ---- issue 18's goal on RABBIT: the error against the target, and the floor of a lag estimator ------
def _error_pct(summary) -> list[float]:
    e, r = summary["estimator_error_rms"], summary["target_rms"]
    return [100.0 * e[k] / r[k] for k in r]


@pytest.mark.slow
@pytest.mark.parametrize("case", ["rabbit_robustness_adaptive", "rabbit_robustness_fractional"])
def test_rabbit_error_goal_is_met_by_the_fast_estimator_variant_not_at_the_paper_rate(case):
    """Goal: error against P d <= 20 % of its RMS on every channel. At the paper's rates (K_e1 =
    12.5 /s, rho = 0.1 s) even an *ideal* first-order lag fed the exact target exceeds it (measured
    floors 20/52/20/20 % and 23/60/23/24 %: P d moves within a step), so no tuning of the laws'
    measurement can meet it there; the variant ``fast_estimator`` (rate x4) meets it (measured
    10/11/10/9 % and 11/19/11/11 %), walks, and keeps |tau| under the gait's 150 N m bound. 10 s runs:
    the metrics' window is [0.5, 10] s with both disturbance windows in it."""
    from fobiped_fmu.app.api import resolve_scenario
    from fobiped_fmu.results.metrics import estimator_rate, lag_floor
    from fobiped_fmu.loop.reference import run_reference

    paper = run_reference(case, overrides={"time.stop": 10.0})
    fast = run_reference(resolve_scenario(case, {"time.stop": 10.0}, "fast_estimator"))
    assert estimator_rate(paper.scenario) == {"rabbit_robustness_adaptive": 12.5, "rabbit_robustness_fractional": 10.0}[case]
    assert max(lag_floor(paper)) > 20.0   # at the paper's rate (K_e1 = 12.5 /s, 1/rho = 10 /s)
    assert max(_error_pct(paper.summary)) > 20.0
    assert max(_error_pct(fast.summary)) <= 20.0, _error_pct(fast.summary)
    assert not fast.summary["fallen"] and max(fast.summary["peak_tau"].values()) <= 150.0
    # the faster estimate tracks better (the RMSE of joints 1 and 4 falls)
    assert all(fast.summary["rmse"][j] < paper.summary["rmse"][j] for j in ("1", "4"))
