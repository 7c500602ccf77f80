"""Fractional operators (docs/equations.md §7): closed forms, SOE vs full memory, convergence order,
non-uniform grids, state round trip, reset, channel permutation, bad input, alpha = 1.

Cost: the full-memory (O(N^2)) method runs over 20 s at h = 1e-3 through the batch interface
(one call per alpha and operator, all test signals as channels of one array, results shared by the
tests through module-scoped fixtures); streaming runs of the full method use shorter spans.
"""

from __future__ import annotations

import json
import math
import re
import time

import numpy as np
import pytest
from pymittagleffler import mittag_leffler
from scipy.integrate import cumulative_trapezoid
from scipy.special import gamma

from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.blocks.fractional import (
    SOE_MAX_TIME,
    SOE_MIN_GAP,
    SOE_TOL,
    CaputoDerivative,
    RiemannLiouvilleIntegral,
    caputo,
    rl_integral,
    soe_info,
    soe_kernel,
)

ALPHAS = [0.15, 0.25, 0.5, 0.6, 0.75, 0.85, 0.9]
METHODS = ["soe", "full"]
H = 1e-3
T_END = 20.0
N = int(round(T_END / H)) + 1
TIME = np.arange(N) * H
LATE = TIME >= 1.0  # docs/equations.md §7: tolerances on t >= 1 s


def ml(z, a, b):
    """Mittag-Leffler E_{a,b}(z) for real z (pymittagleffler returns complex)."""
    val = mittag_leffler(np.asarray(z, dtype=float), a, b)
    assert np.all(np.abs(np.imag(val)) < 1e-12)
    return np.real(val)


def closed_caputo(t, a):
    """Closed forms of docs/equations.md §7, columns: D^a t, D^a t^2, D^a sin t."""
    return np.column_stack([
        t ** (1 - a) / gamma(2 - a),
        2 * t ** (2 - a) / gamma(3 - a),
        t ** (1 - a) * ml(-(t**2), 2, 2 - a),
    ])


def closed_rl(t, a):
    """Columns: D^-a 1, D^-a t, D^-a sin t (= t^(1+a) E_{2,2+a}(-t^2))."""
    return np.column_stack([
        t**a / gamma(1 + a),
        t ** (1 + a) / gamma(2 + a),
        t ** (1 + a) * ml(-(t**2), 2, 2 + a),
    ])


def signals_caputo(t):
    return np.column_stack([t, t**2, np.sin(t)])


def signals_rl(t):
    return np.column_stack([np.ones_like(t), t, np.sin(t)])


@pytest.fixture(scope="module")
def batch20():
    """Batch results over 20 s at h = 1e-3 for every alpha and method (computed once)."""
    cache = {}

    def get(kind, a, method):
        key = (kind, a, method)
        if key not in cache:
            if kind == "caputo":
                cache[key] = caputo(signals_caputo(TIME), H, a, method)
            else:
                cache[key] = rl_integral(signals_rl(TIME), H, a, method)
        return cache[key]

    return get


# ------------------------------------------------------------------------------ closed forms
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("a", ALPHAS)
def test_caputo_closed_forms(batch20, a, method):
    y = batch20("caputo", a, method)
    ex = closed_caputo(TIME, a)
    assert np.all(y[0] == 0.0)
    err = np.abs(y - ex)[LATE].max(axis=0)
    assert err[0] <= 1e-8, f"D^a t: {err[0]:.3e}"
    assert err[1] <= 1e-3, f"D^a t^2: {err[1]:.3e}"
    assert err[2] <= H ** (2 - a), f"D^a sin t: {err[2]:.3e} > h^(2-a) = {H ** (2 - a):.3e}"


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("a", ALPHAS)
def test_rl_closed_forms(batch20, a, method):
    y = batch20("rl", a, method)
    ex = closed_rl(TIME, a)
    assert np.all(y[0] == 0.0)
    err = np.abs(y - ex)[LATE].max(axis=0)
    assert err[0] <= 1e-8, f"D^-a 1: {err[0]:.3e}"
    assert err[1] <= 1e-8, f"D^-a t: {err[1]:.3e}"
    assert err[2] <= H**2, f"D^-a sin t: {err[2]:.3e}"  # product trapezoid is O(h^2)


@pytest.mark.parametrize("kind", ["caputo", "rl"])
@pytest.mark.parametrize("a", ALPHAS)
def test_soe_matches_full_over_20s(batch20, kind, a):
    diff = np.abs(batch20(kind, a, "soe") - batch20(kind, a, "full")).max()
    assert diff <= 1e-8, f"{kind} alpha={a}: |soe - full| = {diff:.3e}"


@pytest.mark.parametrize("kind", ["caputo", "rl"])
def test_soe_matches_full_rough_signal(kind):
    """A non-smooth multi-channel signal (random walk + steps), 20 s, both methods."""
    rng = np.random.default_rng(7)
    x = np.cumsum(rng.normal(scale=0.05, size=(N, 3)), axis=0)
    x[N // 3 :, 1] += 2.0
    fn = caputo if kind == "caputo" else rl_integral
    for a in (0.25, 0.75):
        d = np.abs(fn(x, H, a, "soe") - fn(x, H, a, "full")).max()
        assert d <= 1e-8, f"alpha={a}: {d:.3e}"


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("a", ALPHAS)
def test_mittag_leffler_relaxation(a, method):
    """D^a y = -y, y(0) = 1 solved implicitly with the streaming operator: y = E_a(-t^a) (5e-4).

    The full method runs over 5 s (O(N^2) with two peeks per step), the SOE one over 20 s.
    """
    t_end = 20.0 if method == "soe" else 5.0
    n = int(round(t_end / H)) + 1
    op = CaputoDerivative(a, 1, method)
    y = np.empty(n)
    y[0] = 1.0
    op.step(1.0, H)
    for k in range(1, n):
        f0 = op.peek(0.0, H)[0]  # the operator is affine in the new sample
        c = op.peek(1.0, H)[0] - f0
        y[k] = -f0 / (1.0 + c)
        out = op.step(y[k], H)
        assert abs(out[0] + y[k]) <= 1e-9 * (1 + abs(y[k]))
    t = np.arange(n) * H
    err = np.abs(y - ml(-(t**a), a, 1.0))[t >= 1.0].max()
    assert err <= 5e-4, f"{err:.3e}"


# -------------------------------------------------------------------------- convergence order
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("a", [0.15, 0.5, 0.9])
def test_convergence_order(a, method):
    """Halve h twice (1e-2 -> 2.5e-3) on sin t over [0, 2]: L1 order 2 - a, product trapezoid 2."""
    ec, er = [], []
    for h in (1e-2, 5e-3, 2.5e-3):
        n = int(round(2.0 / h)) + 1
        t = np.arange(n) * h
        late = t >= 1.0 - 1e-12
        ec.append(np.abs(caputo(np.sin(t), h, a, method) - closed_caputo(t, a)[:, 2])[late].max())
        er.append(np.abs(rl_integral(np.sin(t), h, a, method) - closed_rl(t, a)[:, 2])[late].max())
    for e, order in ((ec, 2 - a), (er, 2.0)):
        measured = [math.log2(e[0] / e[1]), math.log2(e[1] / e[2])]
        assert all(abs(m - order) <= 0.1 for m in measured), f"orders {measured}, theory {order}"
        assert measured[1] >= measured[0] - 0.02  # approaching the asymptotic order


# ---------------------------------------------------------------------------- non-uniform grid
def random_grid(seed, t_end):
    """Steps uniform in [1e-4, 2e-3] plus some 1e-9 steps and a burst of 30 steps of 1e-7."""
    rng = np.random.default_rng(seed)
    hs = list(rng.uniform(1e-4, 2e-3, size=int(t_end / 1.05e-3)))
    for pos in sorted(rng.choice(np.arange(10, len(hs) - 10), size=12, replace=False), reverse=True):
        hs.insert(int(pos), 1e-9)
        if pos % 3 == 0:
            hs.insert(int(pos), 1e-9)  # two tiny steps in a row
    hs[len(hs) // 2 : len(hs) // 2] = [1e-7] * 30
    # Quantise to multiples of 2^-40 s (~1e-12 s) so that the times t_k = sum of steps are exact and
    # x = t has x_k - x_{k-1} == h_k exactly: with rounded times the slope over a 1e-9 s step would
    # carry a relative error ~eps*t/h ~ 1e-7, a property of the data, not of the operator.
    q = 2.0**-40
    hs = np.round(np.array(hs) / q) * q
    t = np.concatenate([[0.0], np.cumsum(hs)])
    assert np.array_equal(np.diff(t), hs)
    return hs, t


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("a", [0.25, 0.6, 0.9])
def test_nonuniform_grid_closed_forms(a, method):
    hs, t = random_grid(1, 3.0)
    assert 1e-9 <= hs.min() < 1.001e-9 and t[-1] > 2.5
    late = t >= 1.0
    yc = caputo(signals_caputo(t), hs, a, method)
    ec = np.abs(yc - closed_caputo(t, a))[late].max(axis=0)
    assert ec[0] <= 1e-8, f"D^a t: {ec[0]:.3e}"
    assert ec[1] <= 1e-3, f"D^a t^2: {ec[1]:.3e}"
    assert ec[2] <= 2e-3 ** (2 - a), f"D^a sin t: {ec[2]:.3e}"  # h_max^(2-a)
    yr = rl_integral(signals_rl(t), hs, a, method)
    er = np.abs(yr - closed_rl(t, a))[late].max(axis=0)
    assert er[0] <= 1e-8 and er[1] <= 1e-8, f"{er}"
    assert er[2] <= 2e-3**2, f"D^-a sin t: {er[2]:.3e}"
    # right after every tiny step the exact cases stay exact
    tiny = np.nonzero(hs < 1e-6)[0] + 1
    assert np.abs(yc[tiny, 0] - closed_caputo(t[tiny], a)[:, 0]).max() <= 1e-8
    assert np.abs(yr[tiny, :2] - closed_rl(t[tiny], a)[:, :2]).max() <= 1e-8


@pytest.mark.parametrize("a", [0.25, 0.6, 0.9])
def test_nonuniform_soe_matches_full(a):
    hs, t = random_grid(2, 3.0)
    rng = np.random.default_rng(3)
    x = np.column_stack([np.sin(3 * t), np.cumsum(rng.normal(scale=0.05, size=t.size))])
    for fn in (caputo, rl_integral):
        d = np.abs(fn(x, hs, a, "soe") - fn(x, hs, a, "full")).max()
        assert d <= 1e-8, f"{fn.__name__}: {d:.3e}"


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_streaming_equals_batch(cls, method):
    hs, t = random_grid(4, 0.5)
    x = np.column_stack([np.cos(t), t**2])
    fn = caputo if cls is CaputoDerivative else rl_integral
    yb = fn(x, hs, 0.6, method)
    op = cls(0.6, 2, method)
    ys = [op.step(x[0], 123.0)] + [op.step(x[k], hs[k - 1]) for k in range(1, t.size)]
    assert np.array_equal(np.array(ys), yb)
    # 1-D input with channels == 1, floats accepted
    op1 = cls(0.6, 1, method)
    y1 = [op1.step(float(x[0, 0]), 1.0)] + [op1.step(float(x[k, 0]), float(hs[k - 1])) for k in range(1, t.size)]
    assert np.array_equal(np.array(y1)[:, 0], fn(x[:, 0], hs, 0.6, method))


# ------------------------------------------------------------------------------------- SOE
@pytest.mark.parametrize("beta", [0.01, 0.1, 0.15, 0.25, 0.4, 0.5, 0.6, 0.75, 0.85, 0.9, 0.99])
def test_soe_kernel_accuracy(beta):
    s, w = soe_kernel(beta)
    info = soe_info(beta)
    assert info["max_rel_err"] <= SOE_TOL and info["terms"] == s.size
    assert SOE_MIN_GAP == 1e-5 and SOE_MAX_TIME >= 1e5
    assert np.all(s >= 0) and np.all(w > 0)
    u = np.exp(np.random.default_rng(0).uniform(np.log(SOE_MIN_GAP), np.log(SOE_MAX_TIME), 20000))
    rel = np.abs((np.exp(-np.outer(u, s)) @ w) * u**beta - 1.0).max()
    assert rel <= 1.05 * SOE_TOL
    assert s.size <= 90


def test_soe_constant_memory():
    """The saved state (all the memory there is) does not grow with the number of steps."""
    rng = np.random.default_rng(0)
    for cls in (CaputoDerivative, RiemannLiouvilleIntegral):
        op = cls(0.5, 5, "soe")
        sizes = []
        for k in range(20001):
            op.step(rng.normal(size=5), 1e-3)
            if k in (100, 20000):
                st = op.get_state()
                sizes.append((len(st["modes"]), len(st["window_h"])))
        assert sizes[0] == sizes[1]


@pytest.mark.parametrize("a", [0.25, 0.75])
def test_soe_long_horizon(a):
    """The SOE kernel holds to 1e5 s: linear data (exact for both schemes), h = 1 s, 1e5 steps."""
    t = np.arange(100_001) * 1.0
    rel_c = np.abs(caputo(t, 1.0, a)[1:] / (t[1:] ** (1 - a) / gamma(2 - a)) - 1).max()
    rel_r = np.abs(rl_integral(np.ones_like(t), 1.0, a)[1:] / (t[1:] ** a / gamma(1 + a)) - 1).max()
    assert rel_c <= 1e-9 and rel_r <= 1e-9, (rel_c, rel_r)


# -------------------------------------------------------------------------------- state
def drive(op, rng, steps, tiny_every=37):
    out = []
    for k in range(steps):
        h = 1e-9 if k % tiny_every == 5 else (2e-3 if k % 11 == 0 else 1e-3)
        out.append(op.step(rng.normal(size=op.channels), h))
    return np.array(out)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("a", [0.6, 1.0])
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_state_round_trip_bit_exact(cls, a, method):
    op = cls(a, 3, method)
    drive(op, np.random.default_rng(1), 400)
    text = json.dumps(op.get_state())  # plain JSON, floats as repr
    clone = cls(a, 3, method)
    clone.set_state(json.loads(text))
    assert json.dumps(clone.get_state()) == text
    ref = drive(op, np.random.default_rng(2), 300)
    assert np.array_equal(drive(clone, np.random.default_rng(2), 300), ref)
    # restoring into the same object (after it moved on) replays the same outputs too
    op.set_state(json.loads(text))
    assert np.array_equal(drive(op, np.random.default_rng(2), 300), ref)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_state_at_start_and_after_first_sample(cls, method):
    for warm in (0, 1, 2):
        op = cls(0.4, 2, method)
        drive(op, np.random.default_rng(5), warm)
        st = json.loads(json.dumps(op.get_state()))
        clone = cls(0.4, 2, method)
        clone.set_state(st)
        a = drive(op, np.random.default_rng(6), 50)
        assert np.array_equal(drive(clone, np.random.default_rng(6), 50), a)


def test_state_mismatch_raises():
    op = CaputoDerivative(0.5, 2, "soe")
    drive(op, np.random.default_rng(0), 10)
    st = op.get_state()
    with pytest.raises(StateError, match="alpha"):
        CaputoDerivative(0.6, 2, "soe").set_state(st)
    with pytest.raises(StateError, match="channels"):
        CaputoDerivative(0.5, 3, "soe").set_state(st)
    with pytest.raises(StateError, match="method"):
        CaputoDerivative(0.5, 2, "full").set_state(st)
    with pytest.raises(StateError, match="type"):
        RiemannLiouvilleIntegral(0.5, 2, "soe").set_state(st)
    bad = json.loads(json.dumps(st))
    bad["modes"][0][0] = "x"
    target = CaputoDerivative(0.5, 2, "soe")
    before = json.dumps(target.get_state())
    with pytest.raises(StateError, match="modes"):
        target.set_state(bad)
    assert json.dumps(target.get_state()) == before  # a rejected state leaves the block as it was


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_copy_pickle_and_no_aliasing(cls, method):
    import copy
    import pickle

    op = cls(0.4, 2, method)
    buf = np.zeros(2)
    for k in range(60):  # the caller reuses its buffer: the block must not keep a reference to it
        buf[:] = (math.sin(0.1 * k), 0.01 * k)
        op.step(buf, 1e-3)
    ref = cls(0.4, 2, method)
    for k in range(60):
        ref.step([math.sin(0.1 * k), 0.01 * k], 1e-3)
    clones = [copy.deepcopy(op), pickle.loads(pickle.dumps(op))]
    expected = drive(ref, np.random.default_rng(8), 40)
    assert np.array_equal(drive(op, np.random.default_rng(8), 40), expected)
    for c in clones:
        assert np.array_equal(drive(c, np.random.default_rng(8), 40), expected)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_reset(cls, method):
    op = cls(0.7, 2, method)
    drive(op, np.random.default_rng(1), 200)
    op.reset()
    assert op.samples == 0 and op.elapsed == 0.0
    fresh = cls(0.7, 2, method)
    assert np.array_equal(drive(op, np.random.default_rng(9), 100), drive(fresh, np.random.default_rng(9), 100))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_first_sample_semantics(cls, method):
    op = cls(0.5, 2, method)
    with pytest.raises(InputError, match="h = "):
        op.step([1.0, 2.0], 0.0)  # h of the first sample is validated ...
    assert np.array_equal(op.step([3.0, -4.0], 77.0), [0.0, 0.0])  # ... but unused; output 0 at t0
    y = op.step([3.0, -4.0], 1e-3)
    if cls is CaputoDerivative:
        assert np.array_equal(y, [0.0, 0.0])  # x(t0) subtracted: a constant has derivative 0
    else:
        ex = np.array([3.0, -4.0]) * 1e-3**0.5 / gamma(1.5)  # D^-a const
        assert np.allclose(y, ex, rtol=1e-13, atol=0)


# -------------------------------------------------------------------------- permute channels
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("a", [0.6, 1.0])
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_permute_channels(cls, a, method):
    """After permute_channels(perm), channel i carries old channel perm[i]'s history."""
    perm = [1, 0, 3, 2]  # RABBIT's relabelling
    rng = np.random.default_rng(3)
    xs = rng.normal(size=(300, 4))
    hs = [1e-3 if k % 17 else 1e-9 for k in range(300)]
    ref, op = cls(a, 4, method), cls(a, 4, method)
    for k in range(150):
        ref.step(xs[k], hs[k])
        op.step(xs[k], hs[k])
    op.permute_channels(perm)
    for k in range(150, 300):
        y_ref = ref.step(xs[k], hs[k])
        y = op.step(xs[k][perm], hs[k])
        np.testing.assert_allclose(y, y_ref[perm], rtol=1e-13, atol=1e-13)
    with pytest.raises(ParameterError, match="perm"):
        op.permute_channels([0, 1, 2])
    with pytest.raises(ParameterError, match="perm"):
        op.permute_channels([0, 0, 1, 2])
    with pytest.raises(ParameterError, match="perm"):
        op.permute_channels([0, 1, 2, 3.5])


# ------------------------------------------------------------------------------- alpha = 1
@pytest.mark.parametrize("method", METHODS)
def test_alpha_one_is_backward_difference_and_trapezoid(method):
    rng = np.random.default_rng(11)
    t = np.arange(2001) * H
    x = np.column_stack([np.sin(5 * t), rng.normal(size=t.size)])
    d = caputo(x, H, 1.0, method)
    assert np.array_equal(d[1:], np.diff(x, axis=0) / H) and np.all(d[0] == 0)
    i = rl_integral(x, H, 1.0, method)
    assert np.array_equal(i, cumulative_trapezoid(x, dx=H, axis=0, initial=0))
    # non-uniform grid
    hs = rng.uniform(1e-4, 2e-3, size=t.size - 1)
    hs[::50] = 1e-9
    d = caputo(x, hs, 1.0, method)
    assert np.array_equal(d[1:], np.diff(x, axis=0) / hs[:, None])
    i = rl_integral(x, hs, 1.0, method)
    ex = np.concatenate([np.zeros((1, 2)), np.cumsum(hs[:, None] * (x[1:] + x[:-1]) / 2.0, axis=0)])
    assert np.array_equal(i, ex)


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_bad_parameters(cls):
    for bad in (0.0, -0.1, 1.5, 1.0000001, math.nan, math.inf):
        with pytest.raises(ParameterError, match=rf"alpha = {re.escape(repr(bad))} is outside \(0, 1\]"):
            cls(bad)
    for bad in ("0.5", None, True):
        with pytest.raises(ParameterError, match="alpha = "):
            cls(bad)
    with pytest.raises(ParameterError, match=r"method = 'fast' is not one of 'soe', 'full'"):
        cls(0.5, method="fast")
    for bad in (0, -2, 1.5, "3"):
        with pytest.raises(ParameterError, match=rf"channels = {re.escape(repr(bad))}"):
            cls(0.5, channels=bad)
    assert issubclass(ParameterError, ValueError) and issubclass(InputError, ValueError)
    op = cls(0.5, 3)
    assert (op.alpha, op.channels, op.method) == (0.5, 3, "soe")
    with pytest.raises(AttributeError):
        op.alpha = 0.7


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_bad_step_input(cls, method):
    op = cls(0.5, 2, method)
    op.step([0.0, 0.0], 1e-3)
    op.step([1.0, 2.0], 1e-3)
    st = json.dumps(op.get_state())
    for h in (0.0, -1e-3, math.nan, math.inf, "1e-3", None):
        with pytest.raises(InputError, match=rf"h = {re.escape(repr(h))} must be a finite number > 0"):
            op.step([1.0, 2.0], h)
    with pytest.raises(InputError, match=r"x\[1\] = nan"):
        op.step([1.0, math.nan], 1e-3)
    with pytest.raises(InputError, match=r"x\[0\] = inf"):
        op.step(np.array([math.inf, 0.0]), 1e-3)
    with pytest.raises(InputError, match=r"expected shape \(2,\), got shape \(3,\)"):
        op.step([1.0, 2.0, 3.0], 1e-3)
    with pytest.raises(InputError, match=r"got shape \(\)"):
        op.step(1.0, 1e-3)
    with pytest.raises(InputError, match="x = "):
        op.step(["a", "b"], 1e-3)
    assert json.dumps(op.get_state()) == st  # rejected samples leave no trace
    with pytest.raises(InputError, match=r"x\[0\] = nan"):
        op.peek([math.nan, 1.0], 1e-3)


def test_bad_batch_input():
    x = np.linspace(0, 1, 11)
    with pytest.raises(InputError, match=r"h\[3\] = -0.1"):
        caputo(x, np.r_[[0.1] * 3, -0.1, [0.1] * 6], 0.5)
    with pytest.raises(InputError, match=r"h: expected a scalar or 10 step sizes"):
        rl_integral(x, np.full(11, 0.1), 0.5)
    with pytest.raises(InputError, match=r"h = 0.0 must be"):
        rl_integral(x, 0.0, 0.5)
    with pytest.raises(InputError, match=r"h\[0\] = nan"):
        rl_integral(x, np.r_[np.nan, [0.1] * 9], 0.5)
    xb = x.copy()
    xb[4] = np.inf
    with pytest.raises(InputError, match=r"x\[4\] = inf"):
        caputo(xb, 0.1, 0.5)
    with pytest.raises(InputError, match=r"expected shape \(N,\) or \(N, channels\)"):
        caputo(np.zeros((3, 2, 2)), 0.1, 0.5)
    with pytest.raises(InputError, match=r"expected shape"):
        caputo([], 0.1, 0.5)
    with pytest.raises(ParameterError, match=r"alpha = 2"):
        caputo(x, 0.1, 2)
    with pytest.raises(ParameterError, match=r"'soe', 'full'"):
        rl_integral(x, 0.1, 0.5, method="oustaloup")


# ---------------------------------------------------------------------------------- timing
@pytest.mark.parametrize("cls", [CaputoDerivative, RiemannLiouvilleIntegral])
def test_soe_cost_constant_in_time(cls):
    """Per-step cost after 1e5 steps within 1.2x of the cost within the first 1e4 steps.

    Robust to a busy machine: an "old" operator (stepping on to 1e5 steps) and a "young" one (reset
    every 1e4 steps) run interleaved, block by block, so both see the same load; the medians of
    their block times are compared. Only the old operator's last 1e4 steps are compared.
    """
    xs = np.random.default_rng(0).normal(size=(1000, 5))
    old, young = cls(0.75, 5, "soe"), cls(0.75, 5, "soe")
    t_old, t_young = [], []
    block = 250
    clock = time.process_time
    for b in range(100_000 // block):
        if (b * block) % 10_000 == 0:
            young.reset()
        for op, acc in ((old, t_old), (young, t_young)):
            step = op.step
            t0 = clock()
            for k in range(block):
                step(xs[k % 1000], 1e-3)
            acc.append(clock() - t0)
    assert old.samples == 100_000
    n_last = 10_000 // block
    ratio = np.median(t_old[-n_last:]) / np.median(t_young[-n_last:])
    print(f"{cls.__name__}: ratio {ratio:.3f}")
    assert ratio <= 1.2, f"cost per step after 1e5 steps / within 1e4 steps = {ratio:.3f}"
