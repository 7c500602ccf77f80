"""The fractional_estimator kernel (kernels/fractional_estimator.c) against the Python
FractionalEstimator core (FMUs FractionalEstimator2, FractionalEstimator4).

Paper cases with the fractional estimator (two_link_fractional, rabbit_fractional; the other four
paper cases have no FractionalEstimator): the recorded (t, h, s, impact_count) of the reference
run (tests/native/recording.py, 10 s through the impacts). Measured: d_hat max |diff| / max
|d_hat| = 4.4e-16 (two-link, 1.2e-14 absolute of 28) and 3.8e-16 (RABBIT, 7.1e-14 of 186); segment
bit for bit. The residue is the Caputo operator's (test_fractional_native.py).
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.native.harness import NativeCore, python_core

sys.path.insert(0, str(Path(__file__).resolve().parent))   # tests/native/recording.py
from recording import max_difference, record_block, replay  # noqa: E402

TOL = 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["two_link_fractional", "rabbit_fractional"])
def test_paper_case_matches_python(scenario):
    rec = record_block(scenario, "estimator")
    assert rec.model.startswith("FractionalEstimator") and rec.impacts >= 5
    native = replay(NativeCore(rec.model, **rec.params), rec.steps)
    ref = replay(python_core(rec.model, **rec.params), rec.steps)
    assert max_difference(rec.outputs, ref)["d_hat"][0] == 0.0   # the replay is the reference run
    diff = max_difference(ref, native)
    print(scenario, {k: f"{v[0]:.2e} abs, {v[2]:.2e} rel" for k, v in diff.items()})
    for name, (d, scale, rel) in diff.items():
        assert rel <= TOL, f"{name}: {d:.3e} of {scale:.3e}"


def _inputs(n, m, rng, impacts_every=250):
    return [(k * 1e-3, 1e-3, {"s": np.sin(k * 1e-2 + np.arange(m)) * 0.3 + 0.02 * rng.normal(size=m)
                              + (k % 97 == 0) * 0.0, "impact_count": k // impacts_every}) for k in range(n)]


@pytest.mark.parametrize("model", ["FractionalEstimator2", "FractionalEstimator4"])
@pytest.mark.parametrize("method", ["soe", "full"])
@pytest.mark.parametrize("policy", ["keep", "relabel", "reset"])
def test_codes_match_python(model, method, policy):
    """Every method and memory_policy code: 1000 samples with 3 impacts, s crossing 0 (sig(s)^mu at
    0); <= 1e-12 relative (measured <= 1e-15)."""
    m = 2 if model.endswith("2") else 4
    seq = _inputs(1000, m, np.random.default_rng(4))
    seq[10][2]["s"][0] = 0.0
    kw = dict(method=method, memory_policy=policy, rho=0.2, sigma=0.8, mu=0.6, Ks3=12.0, Ks4=7.0)
    a = replay(python_core(model, **kw), seq)
    b = replay(NativeCore(model, **kw), seq)
    for name, (d, scale, rel) in max_difference(a, b).items():
        assert rel <= TOL, f"{name}: {d:.3e} of {scale:.3e}"


def test_parameters_and_errors():
    """preal = rho, sigma, mu, Ks3, Ks4; pint = memory_policy, method (the FMU's order, which is
    not the FOPID's); out-of-range values are errors naming the parameter; nothing is tunable."""
    n = NativeCore("FractionalEstimator2", method="full", memory_policy="keep", rho=0.3)
    assert n.params_flat == {"preal": [0.3, 0.85, 0.75, 15.0, 10.0], "pint": [0, 1], "pstr": []}
    for bad, word in (({"rho": 0.0}, "rho"), ({"sigma": 1.0}, "sigma"), ({"mu": 0.0}, "mu"),
                      ({"Ks3": -1.0}, "Ks3"), ({"Ks4": math.inf}, "Ks4")):
        with pytest.raises(ParameterError):
            python_core("FractionalEstimator2", **bad)
        with pytest.raises(ParameterError, match=word):
            NativeCore("FractionalEstimator2", **bad)
    with pytest.raises(ParameterError, match="fixed"):
        n.tune(rho=0.5)


def test_integrating_block_and_state():
    """Outputs 0 before the first step (an integrating block); a state saved mid-run continues bit
    for bit in a fresh kernel; malformed blobs are refused with the state kept; NaN input is
    InputError with the state unchanged."""
    seq = _inputs(900, 4, np.random.default_rng(8))
    n = NativeCore("FractionalEstimator4", memory_policy="relabel")
    assert not n.sampled and n.outputs["d_hat"].tolist() == [0.0] * 4
    replay(n, seq[:450])
    snap = n.get_state()
    rest = replay(n, seq[450:])
    m = NativeCore("FractionalEstimator4", memory_policy="relabel")
    m.set_state(snap)
    assert max_difference(rest, replay(m, seq[450:]))["d_hat"][0] == 0.0
    keep = m.get_state()
    for blob in (snap[:-1], b"\0" * len(snap)):
        with pytest.raises(StateError):
            m.set_state(blob)
    assert m.get_state() == keep
    t, h, good = seq[-1]
    bad = {**good, "s": np.array([0.0, math.nan, 0.0, 0.0])}
    with pytest.raises(InputError, match=r"s\[2\]"):
        m.step(t + h, h, bad)
    assert m.get_state() == keep
