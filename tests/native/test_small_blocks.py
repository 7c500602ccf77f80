"""The small kernels against their Python cores: disturbance_source.c (Disturbance2/5) and pid.c
(Pid2), on long input sequences through windows, impacts, stamps and tuning.

Every comparison is exact (==): the kernels do the same IEEE operations in the same order as the
Python fast paths (libm cos/sin are the ones Python's math module calls)."""

import math

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError
from fobiped_fmu.native.harness import NativeCore, python_core

H = 1e-3
INF = math.inf


def _mat(n, k, entries, fill=0.0):
    m = [[fill] * k for _ in range(n)]
    for (j, t), v in entries.items():
        m[j][t] = v
    return tuple(tuple(r) for r in m)


def _disturbance_cases(n):
    k = 4
    return {
        "defaults": {},
        "paper-like": dict(
            amplitude=_mat(n, k, {(0, 0): 25.0, (0, 1): 5.0, (n - 1, 0): -10.0, (n - 1, 3): 0.3}),
            omega=_mat(n, k, {(0, 0): 2 * math.pi, (n - 1, 0): 3.0, (n - 1, 3): 50.0}),
            kind=_mat(n, k, {(0, 0): 1, (0, 1): 0, (n - 1, 0): 2, (n - 1, 3): 1}, 0),
            t_start=_mat(n, k, {(0, 0): 0.5, (0, 1): 1.0, (n - 1, 0): 0.0, (n - 1, 3): 2.0}),
            # a finite t_end far beyond the run at the top of its range (|t| <= 1e9 or inf,
            # blocks.core's time range; DBL_MAX is refused since the ranges of issue 26)
            t_end=_mat(n, k, {(0, 0): 3.0, (0, 1): INF, (n - 1, 0): 2.0, (n - 1, 3): 1e9})),
    }


@pytest.mark.parametrize("model,n", [("Disturbance2", 2), ("Disturbance5", 5)])
@pytest.mark.parametrize("case", ["defaults", "paper-like"])
@pytest.mark.parametrize("grid", [0.0, H])
def test_disturbance_equals_python(model, n, case, grid):
    kw = dict(_disturbance_cases(n)[case], grid_step=grid, t0=0.25)
    nat, ref = NativeCore(model, **kw), python_core(model, **kw)
    assert nat.outputs["d"].tolist() == ref.outputs["d"].tolist()
    t = 0.25
    for k in range(5000):
        # a host's time: accumulated (drifts from t0 + k h by ulps, what grid_step is for)
        a, b = nat.step(t, H, {}), ref.step(t, H, {})
        assert a["d"].tolist() == b["d"].tolist(), (k, t)
        t += H
    if case == "paper-like":
        assert np.any(nat.outputs["d"] != 0.0)


def test_disturbance_state_and_errors():
    kw = _disturbance_cases(2)["paper-like"]
    nat = NativeCore("Disturbance2", **kw)
    for k in range(700):
        nat.step(k * H, H, {})
    blob = nat.get_state()
    later = [nat.step((700 + k) * H, H, {})["d"].tolist() for k in range(5)]
    nat.set_state(blob)
    assert [nat.step((700 + k) * H, H, {})["d"].tolist() for k in range(5)] == later
    bad_kind = _mat(2, 4, {(1, 2): 3}, 0)
    with pytest.raises(ParameterError, match=r"kind\[2,3\] = 3"):
        NativeCore("Disturbance2", kind=bad_kind)
    with pytest.raises(ParameterError, match=r"non-finite parameter: t_end\[1,1\] = -inf"):
        NativeCore("Disturbance2", t_end=_mat(2, 4, {(0, 0): -INF}))
    with pytest.raises(ParameterError, match=r"amplitude\[2,4\] = nan"):
        NativeCore("Disturbance2", amplitude=_mat(2, 4, {(1, 3): math.nan}))
    with pytest.raises(ParameterError, match="grid_step"):
        NativeCore("Disturbance2", grid_step=-1e-3)
    with pytest.raises(ParameterError, match="t0"):
        NativeCore("Disturbance2", t0=math.inf)
    with pytest.raises(InputError, match="h = 0"):
        nat.step(0.0, 0.0, {})


def _pid_inputs(k, m, connected, rng_state):
    """q wiggles around q_d; an impact every 250 steps; with `connected`, the stamps follow the
    impact count except for two samples after each impact (a gait older than the impact)."""
    t = k * H
    q_d = np.array([0.2 * math.sin(2.0 * t + j) for j in range(m)])
    qdot_d = np.array([0.4 * math.cos(2.0 * t + j) for j in range(m)])
    q = q_d + np.array([0.01 * math.sin(7.0 * t + 3 * j) + 1e-4 * rng_state.normal() for j in range(m)])
    ic = k // 250
    inp = {"q": q, "q_d": q_d, "qdot_d": qdot_d, "impact_count": ic}
    if connected:
        stale = k % 250 in (0, 1) and ic > 0
        inp["segment_d"] = ic - 1 if stale else ic
        inp["t_d"] = t - (H if k % 3 == 0 else 0.0)
    else:
        inp["segment_d"] = -1
        inp["t_d"] = 0.0
    return inp


@pytest.mark.parametrize("policy", ["keep", "relabel", "reset"])
@pytest.mark.parametrize("connected", [False, True])
def test_pid_equals_python(policy, connected):
    kw = dict(Kp=40.0, Kd=0.2, Ki=15.0, memory_policy=policy)
    nat, ref = NativeCore("Pid2", **kw), python_core("Pid2", **kw)
    assert nat.params_flat == {"preal": [40.0, 0.2, 15.0], "pint": [["keep", "relabel", "reset"].index(policy)],
                               "pstr": []}
    rng = np.random.default_rng(7)
    for k in range(1200):
        inp = _pid_inputs(k, 2, connected, rng)
        a, b = nat.step(k * H, H, inp), ref.step(k * H, H, inp)
        assert a["qdot_r"].tolist() == b["qdot_r"].tolist(), k
        assert a["e_x"].tolist() == b["e_x"].tolist(), k
        assert a["segment"] == b["segment"], k


def test_pid_tuning_carries_the_state_like_the_fmu():
    """A tunable gain changed between steps: the pythonfmu FMU rebuilds the core with the new
    values and carries the state over; the kernel's tune must give the same numbers."""
    nat, ref = NativeCore("Pid2"), python_core("Pid2")
    rng = np.random.default_rng(3)
    for k in range(400):
        inp = _pid_inputs(k, 2, False, rng)
        if k == 200:
            nat.tune(Kp=55.0, Ki=9.0)
            state = ref.get_state()
            ref = python_core("Pid2", Kp=55.0, Ki=9.0)
            ref.set_state(state)
        a, b = nat.step(k * H, H, inp), ref.step(k * H, H, inp)
        assert a["qdot_r"].tolist() == b["qdot_r"].tolist(), k
    with pytest.raises(ParameterError, match="Kp"):
        nat.tune(Kp=-1.0)
    with pytest.raises(ParameterError, match="memory_policy"):
        NativeCore("Pid2", memory_policy=3)


def test_pid_state_and_nonfinite_input():
    nat = NativeCore("Pid2")
    rng = np.random.default_rng(5)
    for k in range(300):
        nat.step(k * H, H, _pid_inputs(k, 2, True, rng))
    blob = nat.get_state()
    inp = _pid_inputs(300, 2, True, rng)
    bad = dict(inp, q=np.array([0.1, math.nan]))
    with pytest.raises(InputError, match=r"q\[2\] = nan"):
        nat.step(0.3, H, bad)
    assert nat.get_state() == blob
    out = nat.step(0.3, H, inp)["qdot_r"].tolist()
    nat.set_state(blob)
    assert nat.step(0.3, H, inp)["qdot_r"].tolist() == out
