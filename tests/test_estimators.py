"""Fractional and adaptive estimators (docs/equations.md §4) in closed loop with the FSMC on a unit
double integrator (M = 1, H = p²/2, B = S = 1; a test model, not a robot), and parameter checks."""

import json
import math

import numpy as np
import pytest

from fobiped_fmu.control import Fopid, Fsmc
from fobiped_fmu.errors import ParameterError
from fobiped_fmu.estimators import AdaptiveEstimator, FractionalEstimator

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
    from fobiped_fmu.robots import get_robot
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
