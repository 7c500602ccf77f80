"""The fopid kernel (kernels/fopid.c) against the Python Fopid core (FMUs Fopid2, Fopid4).

Paper cases: the (t, h, inputs) sequences the FOPID saw in the reference run of each of the six
paper scenarios (tests/native/recording.py: 10 s, through every impact) replayed into
NativeCore and a fresh Python core. Measured: max |diff| / max |output| <= 1.9e-16 for qdot_r
(1.1e-16 .. 4.4e-16 absolute over the six cases), e_x and segment bit for
bit. The residue is the fractional operators' (test_fractional_native.py: BLAS summation order,
Gamma by the C library instead of scipy).
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError
from fobiped_fmu.blocks.catalogue import BLOCKS
from fobiped_fmu.native.harness import NativeCore, python_core

sys.path.insert(0, str(Path(__file__).resolve().parent))   # tests/native/recording.py
from recording import max_difference, record_block, replay  # noqa: E402

PAPER = ["two_link_fractional", "two_link_adaptive", "two_link_no_estimate",
         "rabbit_fractional", "rabbit_adaptive", "rabbit_no_estimate"]
TOL = 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("scenario", PAPER)
def test_paper_case_matches_python(scenario):
    """10 s of the paper case through its impacts: <= 1e-12 relative per output (measured ~1e-16)."""
    rec = record_block(scenario, "fopid")
    assert rec.impacts >= 5 and not rec.fallen
    native = replay(NativeCore(rec.model, **rec.params), rec.steps)
    ref = replay(python_core(rec.model, **rec.params), rec.steps)
    assert max_difference(rec.outputs, ref)["qdot_r"][0] == 0.0   # the replay is the reference run
    diff = max_difference(ref, native)
    print(scenario, {k: f"{v[0]:.2e} abs, {v[2]:.2e} rel" for k, v in diff.items()})
    for name, (d, scale, rel) in diff.items():
        assert rel <= TOL, f"{name}: {d:.3e} of {scale:.3e}"
    assert diff["e_x"][0] == 0.0 and diff["segment"][0] == 0.0


def _inputs(n, m, rng, impacts_every=300, stamps=False):
    """A synthetic input sequence with impacts; with stamps, segment_d lags impact_count for 3
    samples after every impact and t_d lags t by one sample (the Jacobi picture)."""
    seq = []
    h = 1e-3
    for k in range(n):
        t = k * h
        ic = k // impacts_every
        seg_d, t_d = -1, 0.0
        if stamps:
            seg_d = ic - 1 if (k % impacts_every) < 3 and ic > 0 else ic
            t_d = t - h
        seq.append((t, h, {"q": 0.1 * np.sin(t + np.arange(m)) + 0.01 * rng.normal(size=m),
                           "q_d": 0.1 * np.sin(t + np.arange(m) + 0.05), "qdot_d": 0.1 * np.cos(t + np.arange(m)),
                           "impact_count": ic, "segment_d": seg_d, "t_d": t_d}))
    return seq


@pytest.mark.parametrize("model", ["Fopid2", "Fopid4"])
@pytest.mark.parametrize("method", ["soe", "full"])
@pytest.mark.parametrize("policy", ["keep", "relabel", "reset"])
@pytest.mark.parametrize("Tf", [0.0, 0.01])
def test_codes_match_python(model, method, policy, Tf):
    """Every method and memory_policy code, with and without the derivative filter, with the
    stamps (holds after impacts, q_d corrected by its age) and alpha < 1 / alpha = 1: 1200 samples,
    4 impacts; <= 1e-12 relative (measured <= 1e-15)."""
    m = 2 if model == "Fopid2" else 4
    rng = np.random.default_rng(11)
    seq = _inputs(1200, m, rng, stamps=True)
    for alpha in (0.6, 1.0):
        kw = dict(alpha=alpha, method=method, memory_policy=policy, Tf=Tf, Kp=30.0, Kd=4.0, Ki=12.0)
        a = replay(python_core(model, **kw), seq)
        b = replay(NativeCore(model, **kw), seq)
        for name, (d, scale, rel) in max_difference(a, b).items():
            assert rel <= TOL, f"alpha={alpha} {name}: {d:.3e} of {scale:.3e}"
        if alpha == 1.0:
            assert max_difference(a, b)["qdot_r"][0] == 0.0   # backward difference / trapezoid: exact


def test_parameters_in_fmu_order():
    """preal = alpha, Kp, Kd, Ki, Tf; pint = method, memory_policy (the FMU's ParamSpec order);
    the kernel's pairwise channel_perm is both robots' (the catalogue's channels binding)."""
    n = NativeCore("Fopid4", method="full", memory_policy="relabel", Tf=0.02, Kd=3.0)
    assert n.params_flat == {"preal": [0.75, 40.0, 3.0, 15.0, 0.02], "pint": [1, 1], "pstr": []}
    for robot in ("two_link", "rabbit"):
        c = BLOCKS["fopid"].fixed(robot)
        assert list(c["channel_perm"]) == [i ^ 1 for i in range(c["channels"])]


@pytest.mark.parametrize("bad,word", [({"alpha": 1.5}, "alpha"), ({"alpha": 0.0}, "alpha"), ({"Kp": -1.0}, "Kp"),
                                      ({"Kd": 0.0}, "Kd"), ({"Ki": math.nan}, "Ki"), ({"Tf": 11.0}, "Tf"),
                                      ({"Tf": -0.1}, "Tf")])
def test_parameter_errors(bad, word):
    """Out-of-range parameters: an error naming the parameter, as the Python ParameterError."""
    with pytest.raises(ParameterError):
        python_core("Fopid2", **bad)
    with pytest.raises(ParameterError, match=word):
        NativeCore("Fopid2", **bad)


def test_tune_gains_like_the_fmu_rebuild():
    """Kp, Kd, Ki tunable: the pythonfmu FMU rebuilds the core with the new gains and carries the
    state over (get_state/set_state); the kernel's tune gives the same outputs (<= 1e-12)."""
    rng = np.random.default_rng(5)
    seq = _inputs(800, 2, rng)
    p = python_core("Fopid2", Tf=0.01)
    n = NativeCore("Fopid2", Tf=0.01)
    a = replay(p, seq[:400])
    b = replay(n, seq[:400])
    p2 = python_core("Fopid2", Tf=0.01, Kp=55.0, Kd=2.5, Ki=20.0)
    p2.set_state(p.get_state())
    n.tune(Kp=55.0, Kd=2.5, Ki=20.0)
    a += replay(p2, seq[400:])
    b += replay(n, seq[400:])
    for name, (d, scale, rel) in max_difference(a, b).items():
        assert rel <= TOL, f"{name}: {d:.3e} of {scale:.3e}"
    with pytest.raises(ParameterError, match="fixed"):
        n.tune(alpha=0.5)
    with pytest.raises(ParameterError, match="Kp"):
        n.tune(Kp=-2.0)


@pytest.mark.parametrize("method", ["soe", "full"])
def test_state_restore_continues_identically(method):
    """A state saved mid-run (after impacts) and restored into a fresh kernel continues bit for
    bit; a malformed blob is refused (StateError) and the state kept."""
    from fobiped_fmu.errors import StateError
    rng = np.random.default_rng(9)
    seq = _inputs(1500, 4, rng, stamps=True)
    n = NativeCore("Fopid4", method=method, Tf=0.01, memory_policy="relabel")
    replay(n, seq[:700])
    snap = n.get_state()
    rest = replay(n, seq[700:])
    m = NativeCore("Fopid4", method=method, Tf=0.01, memory_policy="relabel")
    m.set_state(snap)
    assert m.get_state() == snap
    assert max_difference(rest, replay(m, seq[700:]))["qdot_r"][0] == 0.0
    keep = m.get_state()
    for blob in (snap[:-5], b"x" * len(snap), snap + b"\0"):
        with pytest.raises(StateError):
            m.set_state(blob)
    assert m.get_state() == keep
    other = NativeCore("Fopid4", method=method, Tf=0.01, memory_policy="reset")
    with pytest.raises(StateError):
        other.set_state(snap)


def test_nonfinite_input_is_discard_state_unchanged():
    """NaN / inf in q, q_d, qdot_d, t_d (when stamped) and a bad h: InputError (FOB_DISCARD) naming
    the input, outputs and state unchanged; the next good step is as if the bad one never came."""
    rng = np.random.default_rng(2)
    seq = _inputs(400, 2, rng)
    n = NativeCore("Fopid2", Tf=0.01)
    ref = NativeCore("Fopid2", Tf=0.01)
    replay(n, seq[:200])
    replay(ref, seq[:200])
    before, out = n.get_state(), dict(n.outputs)
    t, h, good = seq[200]
    for port, idx, val in (("q", 0, math.nan), ("q_d", 1, math.inf), ("qdot_d", 0, -math.inf)):
        bad = dict(good)
        bad[port] = good[port].copy()
        bad[port][idx] = val
        with pytest.raises(InputError, match=rf"{port}\[{idx + 1}\]"):
            n.step(t, h, bad)
        assert n.get_state() == before
    with pytest.raises(InputError, match="t_d"):
        n.step(t, h, {**good, "segment_d": good["impact_count"], "t_d": math.nan})
    with pytest.raises(InputError, match="h ="):
        n.step(t, 0.0, good)
    assert n.get_state() == before
    assert all(np.array_equal(np.asarray(out[k]), np.asarray(n.outputs[k])) for k in out)
    assert max_difference(replay(n, seq[200:]), replay(ref, seq[200:]))["qdot_r"][0] == 0.0
    n2 = NativeCore("Fopid2", Tf=0.01)
    ref2 = NativeCore("Fopid2", Tf=0.01)
    replay(n2, seq[:200]); replay(ref2, seq[:200])
    with pytest.raises(InputError):
        n2.step(t, h, {**good, "q": np.array([math.nan, 0.0])})
    assert max_difference(replay(n2, seq[200:]), replay(ref2, seq[200:]))["qdot_r"][0] == 0.0
