"""Monolithic reference loop and metrics: short runs, recorded columns, order, full walks (slow)."""

import math

import numpy as np
import pytest

from fobiped_fmu.results.metrics import summarize
from fobiped_fmu.loop.reference import build_blocks, run_fopid_sweep, run_reference
from fobiped_fmu.scenario.file import load_scenario

COLUMNS = ["plant.q[1]", "plant.qdot[2]", "plant.p[1]", "plant.H", "plant.impact_count", "plant.last_impact_time",
           "plant.hip_x", "plant.hip_y", "plant.fallen", "plant.d_model[2]", "plant.d_ext[1]", "plant.d_ext[2]",
           "gait.q_d[1]", "gait.qdot_d[2]", "fopid.qdot_r[1]", "fsmc.tau[2]", "fsmc.s[1]", "fsmc.e_v[2]",
           "fsmc.V_s", "estimator.d_hat[1]"]


@pytest.fixture(scope="module")
def short():
    return run_reference("two_link_fractional", overrides={"time.stop": 1.5})


def test_columns_rows_and_time_grid(short):
    for c in COLUMNS:
        assert c in short.columns
    assert len(short.time) == 1501 and short.steps == 1500
    assert np.array_equal(short.time, 1e-3 * np.arange(1501))
    assert short.columns["plant.impact_count"].dtype.kind == "i"
    assert short.columns["plant.fallen"].dtype == bool
    assert short.algorithm == "reference"
    assert short.summary["impacts"] == pytest.approx([1.0], abs=2e-3)


def test_recorded_rows_follow_the_reference_order(short):
    """Row k: d_ext(t_k), gait at the plant's t_k outputs, estimator output d_hat_k (before its step)."""
    t = short.time
    d1 = np.where((t >= 2.0) & (t < 4.0), 25 * np.cos(2 * t), 0.0)
    assert np.array_equal(short.columns["plant.d_ext[1]"], d1)
    assert short.columns["estimator.d_hat[1]"][0] == 0.0
    sc = load_scenario("two_link_fractional", {"time.stop": 1.5})
    blocks = build_blocks(sc)
    k = 1234
    q_d, _ = blocks["gait"].desired(t[k] - short.columns["plant.last_impact_time"][k])
    assert q_d[0] == short.columns["gait.q_d[1]"][k]


def test_record_every_keeps_the_last_point():
    r = run_reference("two_link_no_estimate", overrides={"time.stop": 0.105, "cosim.record_every": 10})
    assert np.allclose(r.time, [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.1, 0.105], atol=1e-15)


def test_metrics_on_a_constructed_result():
    from fobiped_fmu.results.result import Result
    sc = load_scenario("two_link_fractional", {"time.stop": 2.0, "metrics.window": [0.0, 2.0]})
    t = 1e-3 * np.arange(2001)
    cols = {f"plant.q[{i}]": np.full_like(t, 0.1 * i) for i in (1, 2)}
    cols.update({f"gait.q_d[{i}]": np.full_like(t, 0.1 * i) + (0.01 if i == 1 else 0.0) for i in (1, 2)})
    cols.update({f"plant.qdot[{i}]": np.zeros_like(t) for i in (1, 2)})
    cols.update({f"gait.qdot_d[{i}]": np.where(t >= 1.0, 1.0, 0.0) * (i == 2) for i in (1, 2)})
    cols.update({f"plant.d_ext[{i}]": np.full_like(t, 3.0) for i in (1, 2)})
    cols.update({f"plant.d_model[{i}]": np.full_like(t, 1.0) for i in (1, 2)})
    cols.update({f"estimator.d_hat[{i}]": np.full_like(t, 2.0) for i in (1, 2)})
    cols.update({f"fsmc.tau[{i}]": np.sin(t) * i for i in (1, 2)})
    cols["plant.last_impact_time"] = np.where(t >= 1.0, 1.0, 0.0)
    cols["plant.fallen"] = np.zeros(len(t), dtype=bool)
    s = summarize(Result(time=t, columns=cols, steps=2000), sc)
    assert s["rmse"]["1"] == pytest.approx(0.01, abs=1e-15) and s["rmse"]["2"] == 0.0
    assert s["impacts"] == [1.0] and s["fallen"] is False
    assert s["estimator_error_rms"]["1"] == pytest.approx(2.0) and s["disturbance_rms"]["2"] == pytest.approx(4.0)
    # qdot error 1 rad/s on joint 2 for t >= 1 s except [1, 1.05): inside windows [2, 4) only
    assert s["velocity_error_rms_in_windows"]["2"] == pytest.approx(1.0)
    out = s["velocity_error_rms_outside"]["2"]
    n_after = np.sum((t >= 1.05) & (t < 2.0))
    n_all = np.sum(~((t >= 1.0) & (t < 1.05)) & (t < 2.0))     # t = 2.0 is inside [2, 4)
    assert out == pytest.approx(math.sqrt(n_after / n_all), rel=1e-12)
    assert s["peak_tau"]["2"] == pytest.approx(2 * np.max(np.sin(t)), rel=1e-12)


def test_fopid_sweep_classical_case_against_the_ode():
    """alpha = 1: (1 + Kd) e'' + Kp e' + Ki e = 0, e(0) = 1, e'(0) = -Kp / (1 + Kd); with the paper's
    gains Kp^2 = 4 (1 + Kd) Ki: critically damped, e = (1 + (e'(0) - r) t) exp(r t), r = -Kp / (2 (1 + Kd))."""
    out = run_fopid_sweep("fopid_alpha_sweep", alphas=[1.0])
    t, e = out["time"], out["traces"][1.0]
    Kp, Kd, Ki = 5.0, 1.5, 2.5
    assert Kp * Kp == 4 * (1 + Kd) * Ki
    r = -Kp / (2 * (1 + Kd))
    de0 = -Kp / (1 + Kd)
    exact = (1 + (de0 - r) * t) * np.exp(r * t)
    assert np.max(np.abs(e - exact)) < 5e-3
    row = out["rows"][0]
    assert row["undershoot"] == pytest.approx(max(0.0, -exact.min()), abs=5e-3)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["two_link_fractional", "two_link_no_estimate", "two_link_adaptive",
                                  "two_link_fractional:kappa_minus"])
def test_two_link_walks_ten_seconds(name):
    r = run_reference(name)
    s = r.summary
    assert not s["fallen"] and s["finite"]
    assert 9 <= s["n_impacts"] <= 10
    gaps = np.diff([0.0] + s["impacts"])
    assert np.all(np.abs(gaps - 1.0) < 0.01)          # one impact per 1 s step
    assert max(s["rmse"].values()) < 1e-3
