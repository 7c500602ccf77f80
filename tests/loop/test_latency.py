"""The loop in parallel engines and under latency (docs/equations.md §3a, §8; docs/latency.md).

* initial outputs: in Initialization Mode every sampled FMU answers with the step-0 evaluation of its
  core from the inputs set so far (bit for bit), and our master propagates them;
* the Jacobi stepping emulated in the reference loop equals the FMU Jacobi co-simulation bit for bit,
  so the latency table (scripts/latency_table.py) can use the fast monolithic loop;
* a Jacobi two-link run walks, with continuous torques;
* the chattering index on signals whose sample-to-sample change is known;
* ``cosim.latency = L`` delays the torque by exactly L samples (core, reference loop, FMU);
* the departures are off at their printed values (Phi = 0 is sign/sig exactly), the hold across an
  impact commits nothing, and the FSMC's prediction is the nominal plant integrated ahead.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fobiped_fmu.blocks.control import Fopid, Fsmc, sig, sig_layer, sign_layer
from fobiped_fmu.blocks.core import evaluate
from fobiped_fmu.blocks.delay import Delay
from fobiped_fmu.errors import ParameterError
from fobiped_fmu.results.metrics import chattering_index
from fobiped_fmu.loop.reference import build_blocks, run_reference
from fobiped_fmu.scenario.file import load_scenario


# ------------------------------------------------------------------------------ initial outputs
def _slave(fmu_dir, name):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    path = fmu_dir / f"{name}.fmu"
    md = read_model_description(str(path))
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=name, instanceName=name)
    return s, md, {v.name: v for v in md.modelVariables}


@pytest.mark.parametrize("name, robot", [("Fopid2", "two_link"), ("FsmcTwoLink", "two_link"),
                                         ("TwoLinkGait", "two_link"), ("FsmcRabbit", "rabbit"),
                                         ("RabbitGait", "rabbit"), ("Fopid4", "rabbit")])
def test_initial_outputs_are_the_step0_evaluation(fmu_dir, name, robot):
    """Inputs set in Initialization Mode -> outputs = core.evaluate(t0, 1 ms, inputs), exactly; the
    outputs are declared initial="calculated" with InitialUnknowns; the first doStep gives the same."""
    sc = load_scenario("two_link_fractional" if robot == "two_link" else "rabbit_robustness_fractional")
    blocks = build_blocks(sc)
    block = {"Fopid": "fopid", "Fsmc": "fsmc", "TwoLinkGait": "gait", "RabbitGait": "gait"}[
        next(k for k in ("Fopid", "Fsmc", "TwoLinkGait", "RabbitGait") if name.startswith(k))]
    core = blocks[block]
    rng = np.random.default_rng(7)
    y = blocks["plant"].outputs
    values = {"q": y["q"] + 0.01 * rng.standard_normal(len(y["q"])), "p": y["p"] + 0.1 * rng.standard_normal(len(y["p"])),
              "qdot": y["qdot"], "impact_count": 0, "last_impact_time": 0.0, "segment_d": 0, "t_d": 0.0,
              "segment_r": 0, "segment_e": 0, "d_hat": rng.standard_normal(core.m if hasattr(core, "m") else 2)}
    s, md, var = _slave(fmu_dir, name)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    inputs = {}
    m = len(blocks["fopid"].outputs["qdot_r"])
    for port in core.input_ports():
        if port.name == "q" and block == "fopid":
            val = values["q"][:m]
        elif port.name in ("q_d", "qdot_d", "qdot_r"):
            val = 0.1 * rng.standard_normal(port.size)
        elif port.name == "d_hat":
            val = values["d_hat"][:port.size]
        else:
            val = values[port.name]
        inputs[port.name] = val
        names = port.element_names()
        vals = list(np.atleast_1d(val))
        for n_, v in zip(names, vals):
            (s.setReal if port.kind == "Real" else s.setInteger)([var[n_].valueReference], [v])
    s.enterInitializationMode()
    expect = evaluate(core, 0.0, 1e-3, inputs)
    for port in core.output_ports():
        got = [(s.getReal if port.kind == "Real" else s.getInteger)([var[n_].valueReference])[0]
               for n_ in port.element_names()]
        assert got == list(np.atleast_1d(expect[port.name]).tolist()), port.name
        assert all(var[n_].initial == "calculated" for n_ in port.element_names())
    unknowns = {u.variable.name for u in md.initialUnknowns}
    assert unknowns == {n_ for p in core.output_ports() for n_ in p.element_names()}
    s.exitInitializationMode()
    s.doStep(0.0, 1e-3)
    port = core.output_ports()[0]
    got = [s.getReal([var[n_].valueReference])[0] for n_ in port.element_names()]
    assert got == list(np.atleast_1d(expect[port.name]).tolist())
    s.terminate()
    s.freeInstance()


# ------------------------------------------------------------------------------ Jacobi
def test_jacobi_emulation_equals_the_fmu_jacobi_run(fmu_dir):
    """Reference loop with algorithm="jacobi" and a 2-sample delay = the FMUs under our Jacobi master,
    every recorded column bit for bit, through one impact (1.5 s)."""
    import fobiped_fmu

    ov = {"time.stop": 1.5, "cosim.latency": 2}
    a = fobiped_fmu.run("two_link_fractional", overrides=ov, algorithm="jacobi", fmu_dir=fmu_dir)
    b = run_reference("two_link_fractional", overrides=ov, algorithm="jacobi")
    assert a.summary["n_impacts"] == b.summary["n_impacts"] == 1
    assert len(a.time) == len(b.time) == 1501
    shared = [k for k in b.columns if k in a.columns]
    assert "delay.y[1]" in shared and "fopid.segment" in shared
    for k in shared:
        assert np.array_equal(np.asarray(a.columns[k], float), np.asarray(b.columns[k], float)), k


def test_jacobi_two_link_walks_with_continuous_torque(fmu_dir):
    """The paper's two-link case under our Jacobi master walks 3 s: 2 impacts, no fall, RMSE well under
    the paper's 1e-3 rad, chattering index under 1 N m per sample (the printed law falls here:
    docs/latency.md)."""
    import fobiped_fmu

    res = fobiped_fmu.run("two_link_fractional", overrides={"time.stop": 3.0}, algorithm="jacobi", fmu_dir=fmu_dir)
    s = res.summary
    assert not s["fallen"] and s["n_impacts"] == 2
    assert max(s["rmse"].values()) < 5e-4
    assert max(s["chattering"]["rms_dtau"].values()) < 1.0
    assert max(s["peak_tau"].values()) < 500.0


def test_printed_law_fails_under_jacobi():
    """The issue's finding, kept as a check that the departures are what makes Jacobi walk: the
    printed law (even with the stamps and a consistent start) loses the gait under Jacobi (measured:
    RMSE 0.19 rad, torque changes of ~2500 N m per sample in 3 s; it falls at 10 s)."""
    ov = {"time.stop": 3.0, "fopid.Tf": 0.0, "fsmc.Phi": 0.0, "fsmc.horizon": 0}
    s = run_reference("two_link_fractional", overrides=ov, algorithm="jacobi").summary
    assert min(s["rmse"].values()) > 1e-2
    assert min(s["chattering"]["rms_dtau"].values()) > 100.0


# ------------------------------------------------------------------------------ chattering index
def test_chattering_index_on_known_signals():
    h = 1e-3
    t = np.arange(0.0, 2.0 + h / 2, h)
    keep = np.ones(len(t), bool)
    # alternating +-a: every difference is 2a; all the power at the Nyquist frequency (500 Hz)
    a = 3.0
    alt = a * (-1.0) ** np.arange(len(t))
    # a slow sine: differences A w h cos(w t) -> RMS A w h / sqrt(2); no power above 50 Hz
    A, w = 10.0, 2 * math.pi * 1.0
    sine = A * np.sin(w * t)
    ch = chattering_index(t, np.column_stack([alt, sine]), keep, keep)
    assert ch["rms_dtau"]["1"] == pytest.approx(2 * a, rel=1e-12)
    assert ch["rms_dtau"]["2"] == pytest.approx(A * w * h / math.sqrt(2), rel=1e-3)   # sampling of cos^2
    assert ch["hf_fraction"]["1"] > 0.999
    assert ch["hf_fraction"]["2"] < 1e-6
    # excluded samples do not count: a single jump of 100 excluded leaves the index at 0
    step = np.where(t < 1.0, 0.0, 100.0)
    k2 = keep.copy()
    k2[np.argmax(t >= 1.0)] = False
    assert chattering_index(t, step[:, None], k2, keep)["rms_dtau"]["1"] == 0.0


# ------------------------------------------------------------------------------ latency
def test_delay_core_delays_by_exactly_L_samples():
    L = 3
    d = Delay(samples=L, channels=2)
    u = np.arange(20, dtype=float)[:, None] * np.array([1.0, -2.0])
    out = [d.outputs["y"].copy()]
    for k in range(len(u)):
        out.append(d.step(k * 1e-3, 1e-3, {"u": u[k]})["y"].copy())
    out = np.array(out)            # out[k] = output at t_k
    assert np.array_equal(out[:L], np.zeros((L, 2)))
    assert np.array_equal(out[L:len(u) + 1], u[:len(u) + 1 - L])
    st = d.get_state()
    nxt = d.step(0.02, 1e-3, {"u": np.ones(2)})["y"].copy()
    d.set_state(st)
    assert np.array_equal(d.step(0.02, 1e-3, {"u": np.ones(2)})["y"], nxt)
    with pytest.raises(ParameterError, match="samples"):
        Delay(samples=0)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_latency_key_delays_the_applied_torque(algorithm):
    """The torque the plant applies over [t_k, t_k+1) (delay.y at row k) is the FSMC's command of
    row k - L (Gauss-Seidel) or k - L - 1 (Jacobi: the plant reads the previous output)."""
    L = 2
    res = run_reference("two_link_fractional", overrides={"time.stop": 0.3, "cosim.latency": L},
                        algorithm=algorithm)
    shift = L + (1 if algorithm == "jacobi" else 0)
    for j in (1, 2):
        applied = res.columns[f"delay.y[{j}]"]
        cmd = res.columns[f"fsmc.tau[{j}]"]
        assert np.array_equal(applied[:L], np.zeros(L))          # the actuator pipeline starts empty
        assert np.array_equal(applied[shift:], cmd[:len(cmd) - shift])
        if algorithm == "jacobi":   # the first command the delay got is the initial output = row 0's
            assert applied[L] == cmd[0]
    sc = load_scenario("two_link_fractional", {"cosim.latency": L})
    assert sc.fsmc_horizon("gauss-seidel") == L and sc.fsmc_horizon("jacobi") == L + 1


def test_latency_walks_three_samples():
    """Latency goal: the two-link paper case walks with 3 added samples (Gauss-Seidel), RMSE <= 1e-3 rad,
    continuous torque (the prediction over the horizon is what does it: without it the torque chatters,
    docs/latency.md)."""
    res = run_reference("two_link_fractional", overrides={"time.stop": 3.0, "cosim.latency": 3})
    s = res.summary
    assert not s["fallen"] and s["n_impacts"] == 2
    assert max(s["rmse"].values()) < 1e-3
    assert max(s["chattering"]["rms_dtau"].values()) < 1.0


# ------------------------------------------------------------------------------ the pieces
def test_boundary_layer_is_off_at_zero_and_continuous():
    x = np.array([-2.0, -0.05, -0.01, -1e-300, 0.0, 1e-300, 0.01, 0.05, 2.0])
    assert np.array_equal(sig_layer(x, 0.5, 0.0), sig(x, 0.5))
    assert np.array_equal(sign_layer(x, 0.0), np.sign(x))
    phi = 0.05
    for f in (lambda v: sig_layer(v, 0.5, phi), lambda v: sign_layer(v, phi)):
        eps = 1e-12
        assert f(np.array([phi - eps]))[0] == pytest.approx(f(np.array([phi + eps]))[0], abs=1e-9)
        assert f(np.array([0.0]))[0] == 0.0
    assert sig_layer(np.array([0.01]), 0.5, phi)[0] == pytest.approx(0.01 * phi ** -0.5)
    assert sign_layer(np.array([0.01]), phi)[0] == pytest.approx(0.2)


def test_fopid_holds_across_an_impact_and_commits_nothing():
    f = Fopid()
    q = np.array([0.2, -0.4])
    base = {"q": q, "q_d": q + 0.01, "qdot_d": np.zeros(2), "impact_count": 0, "segment_d": 0, "t_d": 0.0}
    f.step(0.0, 1e-3, base)
    out1 = f.step(1e-3, 1e-3, {**base, "t_d": 1e-3})
    st = f.get_state()
    held = f.step(2e-3, 1e-3, {**base, "impact_count": 1, "segment_d": 0, "t_d": 2e-3})
    assert held is out1 and held["segment"] == 0
    st2 = f.get_state()
    assert st2["D"] == st["D"] and st2["I"] == st["I"] and st2["impact_count"] == 0
    # q_d is corrected for its age: (t - t_d) qdot_d
    g = Fopid(Kd=1e-300, Ki=1e-300, Kp=1.0, Tf=0.0)   # ~ proportional only: e_x shows the correction
    out = g.step(0.01, 1e-3, {**base, "qdot_d": np.array([1.0, 2.0]), "t_d": 0.009})
    assert np.allclose(out["e_x"], q - (q + 0.01 + 1e-3 * np.array([1.0, 2.0])), atol=1e-15)


def test_fsmc_prediction_is_the_nominal_plant_ahead():
    """horizon D: the law sees the state the nominal plant reaches after the D issued torques; with
    a zero torque history the prediction equals HybridPlant (kappa = 0, substep = h) D steps ahead."""
    from fobiped_fmu.blocks.plant import HybridPlant
    from fobiped_fmu.blocks.robots import get_robot

    model = get_robot("two_link")
    D, h = 3, 1e-3
    plant = HybridPlant(model, substep=h)
    y = plant.outputs
    q, p = y["q"].copy(), y["p"].copy()
    c = Fsmc(horizon=D, Phi=0.05)
    c._issued = [np.array([5.0, -3.0])] * D
    qp, pp = c._predict(q, p, h)
    for _ in range(D):
        plant.step(0.0, h, {"tau": np.array([5.0, -3.0]), "d_ext": np.zeros(2)})
    assert np.allclose(qp, plant.outputs["q"], atol=1e-12) and np.allclose(pp, plant.outputs["p"], atol=1e-10)
    with pytest.raises(ParameterError, match="horizon"):
        Fsmc(horizon=-1)
    with pytest.raises(ParameterError, match="Phi"):
        Fsmc(Phi=float("nan"))
