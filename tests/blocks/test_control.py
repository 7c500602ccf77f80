"""FOPID (docs/equations.md §2) and FSMC (§3) cores: closed forms, classical limit, reaching, state."""

import json
import math

import numpy as np
import pytest

from fobiped_fmu.blocks.control import Fopid, Fsmc, sig
from fobiped_fmu.errors import InputError, ParameterError

H = 1e-3


def _run_fopid(core, e, h=H, qdot_d=None):
    out = []
    m = core.m
    for k, ek in enumerate(e):
        qd = np.zeros(m) if qdot_d is None else qdot_d[k]
        out.append(core.step(k * h, h, {"q": np.atleast_1d(ek), "q_d": np.zeros(m), "qdot_d": qd})["qdot_r"].copy())
    return np.array(out)


def test_sig_is_odd_and_real():
    x = np.array([-4.0, -0.25, 0.0, 0.25, 4.0])
    np.testing.assert_allclose(sig(x, 0.5), [-2.0, -0.5, 0.0, 0.5, 2.0], rtol=0, atol=1e-15)


def test_fopid_alpha_one_is_the_classical_pid():
    """alpha = 1: backward-difference D and trapezoid integral, a PID written out here."""
    Kp, Kd, Ki = 40.0, 5.0, 15.0
    t = H * np.arange(2000)
    e = np.stack([np.sin(3 * t) + 0.2 * t, np.cos(t) - 1.3], axis=1)
    core = Fopid(alpha=1.0, Kp=Kp, Kd=Kd, Ki=Ki, channels=2)
    got = _run_fopid(core, e)
    integ = np.zeros(2)
    exp = []
    for k in range(len(t)):
        de = np.zeros(2) if k == 0 else (e[k] - e[k - 1]) / H
        if k:
            integ = integ + 0.5 * H * (e[k] + e[k - 1])
        exp.append(-(Kp * e[k] + Kd * de + Ki * integ))
    np.testing.assert_allclose(got, np.array(exp), rtol=0, atol=1e-10)


def test_fopid_alpha_close_to_one_approaches_the_pid():
    t = H * np.arange(3000)
    e = np.sin(2 * t)
    pid = _run_fopid(Fopid(alpha=1.0, channels=1, channel_perm=(0,)), e)
    near = _run_fopid(Fopid(alpha=0.999, channels=1, channel_perm=(0,)), e)
    # the L1 / product-trapezoid weights are continuous in alpha: O(1e-3) relative change
    assert np.max(np.abs(near - pid)) < 0.02 * np.max(np.abs(pid))


@pytest.mark.parametrize("alpha", [0.4, 0.75])
def test_fopid_on_sin_against_closed_form(alpha):
    """e = sin t: D^a sin t = t^(1-a) E_{2,2-a}(-t^2), D^-a sin t = t^(1+a) E_{2,2+a}(-t^2) (§7)."""
    ml = pytest.importorskip("pymittagleffler")
    Kp, Kd, Ki = 40.0, 5.0, 15.0
    T = 6.0
    t = H * np.arange(int(round(T / H)) + 1)
    got = _run_fopid(Fopid(alpha=alpha, Kp=Kp, Kd=Kd, Ki=Ki, channels=1, channel_perm=(0,)), np.sin(t))[:, 0]
    sel = t >= 1.0
    ts = t[sel]
    E = lambda a, b, z: np.real(np.asarray(ml.mittag_leffler(z, a, b)))  # noqa: E731
    Da = ts ** (1 - alpha) * E(2.0, 2.0 - alpha, -ts ** 2)
    Ia = ts ** (1 + alpha) * E(2.0, 2.0 + alpha, -ts ** 2)
    exact = -(Kp * np.sin(ts) + Kd * Da + Ki * Ia)
    err = np.max(np.abs(got[sel] - exact))
    # L1 error O(h^(2-a)) on D^a (times Kd), product trapezoid O(h^2) on D^-a
    assert err < 5 * Kd * H ** (2 - alpha), err


def test_fopid_feedthrough_ports_and_output_sign():
    core = Fopid()
    assert [p.name for p in core.input_ports()] == ["q", "q_d", "qdot_d", "impact_count", "segment_d", "t_d"]
    assert [p.name for p in core.output_ports()][0] == "qdot_r"
    assert set(core.feedthrough["qdot_r"]) == {"q", "q_d", "qdot_d", "segment_d", "t_d"}
    out = core.step(0.0, H, {"q": [0.1, -0.2], "q_d": [0.0, 0.0], "qdot_d": [1.0, 2.0]})
    # first sample: D^a e = D^-a e = 0, so qdot_r = qdot_d - Kp e (negative feedback)
    np.testing.assert_allclose(out["qdot_r"], [1.0 - 4.0, 2.0 + 8.0], rtol=0, atol=1e-14)


@pytest.mark.parametrize("Tf", [0.0, 0.02])
def test_fopid_diagonal_fast_path_is_the_matrix_form_bit_for_bit(Tf):
    """Diagonal gains run on plain floats (with or without the derivative filter T_f); the result
    must be the array form's, bit for bit (the same IEEE operations in the same order)."""
    rng = np.random.default_rng(7)
    kw = dict(channels=2, Tf=Tf, Kp=[3.0, 4.0], Kd=[1.5, 2.0], Ki=[0.5, 0.7])
    fast, matrix = Fopid(**kw), Fopid(**kw)
    assert fast._diag_lists is not None
    matrix._diag_lists = None            # force the array form on the same parameters
    for k in range(300):
        ins = {"q": rng.normal(size=2), "q_d": rng.normal(size=2), "qdot_d": rng.normal(size=2),
               "impact_count": k // 100}   # two impacts: the filter restarts at each segment
        a, b = fast.step(k * 1e-3, 1e-3, ins), matrix.step(k * 1e-3, 1e-3, ins)
        assert np.array_equal(a["qdot_r"], b["qdot_r"]), k
    assert np.any(a["qdot_r"] != 0.0)


@pytest.mark.parametrize("kw,needle", [
    ({"alpha": 1.5}, "alpha = 1.5"), ({"alpha": 0.0}, "alpha = 0.0"), ({"alpha": -0.2}, "alpha = -0.2"),
    ({"Kp": -1.0}, "Kp"), ({"Kd": [1.0, 2.0, 3.0]}, "Kd"), ({"Ki": [[1.0, 2.0], [0.0, 1.0]]}, "Ki"),
    ({"method": "oustaloup"}, "method"), ({"memory_policy": "forget"}, "memory_policy"),
    ({"channel_perm": (0, 0)}, "channel_perm"), ({"channels": 0}, "channels"),
])
def test_fopid_bad_parameters(kw, needle):
    with pytest.raises(ParameterError, match=needle.replace("[", r"\[").replace(".", r"\.")):
        Fopid(**kw)


def test_fopid_bad_inputs():
    core = Fopid()
    with pytest.raises(InputError, match="q_d"):
        core.step(0.0, H, {"q": [0.0, 0.0], "q_d": [0.0, math.nan], "qdot_d": [0.0, 0.0]})
    with pytest.raises(InputError, match="q"):
        core.step(0.0, H, {"q": [0.0], "q_d": [0.0, 0.0], "qdot_d": [0.0, 0.0]})


def test_fopid_memory_policies_at_an_impact():
    """relabel permutes the history, reset restarts it (no D^a kick from a jump of e)."""
    e = [np.array([0.01 * k, -0.02 * k]) for k in range(50)]
    res = {}
    for pol in ("keep", "relabel", "reset"):
        core = Fopid(memory_policy=pol)
        for k, ek in enumerate(e):
            core.step(k * H, H, {"q": ek, "q_d": [0, 0], "qdot_d": [0, 0], "impact_count": 0})
        x = e[-1][::-1].copy()      # the error relabelled by the impact
        res[pol] = core.step(50 * H, H, {"q": x, "q_d": [0, 0], "qdot_d": [0, 0], "impact_count": 1})["qdot_r"]
    fresh = Fopid()
    np.testing.assert_allclose(res["reset"], fresh.step(0.0, H, {"q": e[-1][::-1], "q_d": [0, 0], "qdot_d": [0, 0]})["qdot_r"],
                               rtol=0, atol=1e-14)
    # relabel: continuing the swapped channels equals a run on swapped data
    sw = Fopid(memory_policy="keep")
    for k, ek in enumerate(e):
        sw.step(k * H, H, {"q": ek[::-1], "q_d": [0, 0], "qdot_d": [0, 0]})
    ref = sw.step(50 * H, H, {"q": e[-1][::-1], "q_d": [0, 0], "qdot_d": [0, 0]})["qdot_r"]
    np.testing.assert_allclose(res["relabel"], ref, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(res["keep"] - res["relabel"])) > 1.0


@pytest.mark.parametrize("kw,needle", [
    ({"sigma": 1.2}, "sigma"), ({"sigma": 0.0}, "sigma"), ({"zeta": 1.0}, "zeta"), ({"mu": 0.0}, "mu"),
    ({"beta": -1.0}, "beta"), ({"Ks1": -25.0}, "Ks1"), ({"Ks3": [[1.0, 2.0], [2.0, 1.0]]}, "Ks3"),
    ({"Ks4": [1.0, 2.0, 3.0]}, "Ks4"), ({"use_estimate": 1}, "use_estimate"), ({"robot": "cassie"}, "robot"),
    ({"memory_policy": "x"}, "memory_policy"),
])
def test_fsmc_bad_parameters(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        Fsmc(**kw)


def test_fsmc_first_sample_is_the_equivalent_torque():
    """At t0 (s = 0, no history) B_a tau = S grad_qH - D^(1-s)f|t0 - d_hat with the model's own numbers."""
    from fobiped_fmu.blocks.robots import get_robot
    model = get_robot("two_link")
    core = Fsmc()
    q = np.array([0.2, -0.4])
    qdot = np.array([-0.6, -0.1])
    p = model.M(q) @ qdot
    qdot_r = qdot + np.array([0.05, -0.02])
    d_hat = np.array([1.0, -2.0])
    out = core.step(0.0, H, {"q": q, "p": p, "qdot_r": qdot_r, "d_hat": d_hat})
    e_v = p - model.M(q) @ qdot_r
    np.testing.assert_allclose(out["e_v"], e_v, rtol=0, atol=1e-14)
    assert np.all(out["s"] == 0.0) and out["V_s"] == 0.0
    f = 25 * sig(e_v, 0.5) + 5 * np.sign(e_v)
    rl0 = f * H ** 0.85 / (H * math.gamma(1.85))      # mean of f t^(s-1)/Gamma(s) over [0, h)
    tau = np.linalg.solve(model.B, model.grad_qH(q, p) - rl0 - d_hat)
    np.testing.assert_allclose(out["tau"], tau, rtol=1e-12, atol=1e-10)


def test_sliding_variable_reaches_the_band_within_theorem2_bound():
    """Exact model, no disturbance, 0.3 / -0.2 rad/s initial velocity error: s peaks, then enters
    |s| < 0.05 and stays there for the rest of the step; the time from the peak is below the
    paper's Theorem 2 bound t_r <= 1/(2 l3 (1-mu)) ln((l3 V^((1-mu)/beta) + l4)/l4)."""
    from fobiped_fmu.loop.reference import run_reference
    from fobiped_fmu.scenario.file import load_scenario
    sc = load_scenario("two_link_no_estimate").to_dict()
    sc["plant"]["kappa"] = 0.0
    sc["disturbance"] = []
    sc["time"]["stop"] = 0.9
    sc["plant"]["qdot0"] = [sc["plant"]["qdot0"][0] + 0.3, sc["plant"]["qdot0"][1] - 0.2]
    sc["fsmc"]["Phi"] = 0.0       # Theorem 2 is about the printed law (no boundary layer)
    sc["fopid"]["Tf"] = 0.0
    res = run_reference(sc)
    assert res.summary["n_impacts"] == 0
    s = np.stack([res.columns["fsmc.s[1]"], res.columns["fsmc.s[2]"]], axis=1)
    V = res.columns["fsmc.V_s"]
    kp = int(np.argmax(V))
    band = 0.05
    outside = np.nonzero(np.max(np.abs(s), axis=1) > band)[0]
    t_reach = res.time[outside[-1] + 1] - res.time[kp]
    l3, l4, mu, beta = 15.0, 10.0, 0.75, 1.75
    bound = 1 / (2 * l3 * (1 - mu)) * math.log((l3 * V[kp] ** ((1 - mu) / beta) + l4) / l4)
    assert np.max(np.abs(s)) > 20 * band           # a real reaching phase
    assert 0.0 < t_reach < bound, (t_reach, bound)
    assert np.max(np.abs(s[kp + int(round(bound / 1e-3)):])) < band


def _states_json(blocks):
    return json.dumps({k: b.get_state() for k, b in blocks.items() if b is not None})


def _continue(blocks, sc, k0, k1):
    """Run the loop's connection table in process (the reference loop's CoreLoop) from step k0 to k1
    on existing blocks; return every output row."""
    from fobiped_fmu.loop.reference import core_loop
    loop = core_loop(sc, blocks)
    b = blocks
    rows = []
    for k in range(k0, k1):
        loop.step(sc.start + k * sc.step, sc.step)
        rows.append(np.concatenate([b["gait"].outputs["q_d"], b["fopid"].outputs["qdot_r"], b["fsmc"].outputs["tau"],
                                    b["fsmc"].outputs["s"], b["estimator"].outputs["d_hat"], b["plant"].outputs["q"]]))
    return np.array(rows)


@pytest.mark.parametrize("name,policy", [("two_link_fractional", "relabel"), ("two_link_adaptive", "reset"),
                                         ("two_link_fractional", "keep")])
def test_state_round_trip_through_json_is_bit_exact(name, policy):
    """Save every core mid-run (t = 0.95 s), continue through the impact at 1 s; restoring the JSON
    state in fresh cores reproduces the continuation bit for bit."""
    from fobiped_fmu.loop.reference import build_blocks
    from fobiped_fmu.scenario.file import load_scenario
    sc = load_scenario(name, {"fopid.memory_policy": policy, "fsmc.memory_policy": policy,
                              "estimator_params.memory_policy": policy, "time.stop": 1.2})
    blocks = build_blocks(sc)
    _continue(blocks, sc, 0, 950)
    saved = _states_json(blocks)
    first = _continue(blocks, sc, 950, 1100)
    assert blocks["plant"].outputs["impact_count"] == 1
    fresh = build_blocks(sc)
    for k, st in json.loads(saved).items():
        fresh[k].set_state(st)
    again = _continue(fresh, sc, 950, 1100)
    assert np.array_equal(first, again)
