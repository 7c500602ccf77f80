"""The C fractional operators (kernels/fractional.c, fob_fractional.h) against closed forms and
against the Python engines of fobiped_fmu.blocks.fractional on the same sample sequences.

The operators are called directly through ctypes in the fopid kernel's shared library (it links
fractional.c; harness.load_library compiles and caches it).

Measured (this file's sequences, 3000 samples, channels 2, alpha 0.25 / 0.75 / 1, uniform, random
and burst grids): native vs Python max |diff| / max |output| <= 3.3e-15 for every engine; the
alpha = 1 engines are bit-identical. The SOE nodes are bit-identical to _soe.py's, the weights
agree to 2e-15 relative. The reasons for the residue: numpy's dot products are BLAS calls
(blocked sums, in another order than the index-order sums of the C), and Gamma / log Gamma come
from scipy (cephes) in Python and from the C library (tgamma, lgamma) here, which differ by an ulp
at some arguments.
"""

import ctypes
import math

import numpy as np
import pytest
from scipy.special import gamma

from fobiped_fmu.blocks.fractional import CaputoDerivative, RiemannLiouvilleIntegral, soe_kernel
from fobiped_fmu.native.harness import load_library

CAPUTO, RL = 0, 1
SOE, FULL = 0, 1
OK, DISCARD, ERROR = 0, 1, 2


class _Msg(ctypes.Structure):
    _fields_ = [("text", ctypes.c_char * 512)]


class _Writer(ctypes.Structure):
    _fields_ = [("p", ctypes.c_void_p), ("n", ctypes.c_size_t)]


class _Reader(ctypes.Structure):
    _fields_ = [("p", ctypes.c_void_p), ("left", ctypes.c_size_t), ("bad", ctypes.c_int)]


_P = ctypes.c_void_p
_D = ctypes.POINTER(ctypes.c_double)


@pytest.fixture(scope="module")
def lib():
    L = load_library("fopid", "two_link")
    sig = {
        "fob_frac_create": (ctypes.c_int, [ctypes.POINTER(_P), ctypes.c_int, ctypes.c_double, ctypes.c_int,
                                           ctypes.c_int, ctypes.c_size_t, ctypes.c_char_p, ctypes.POINTER(_Msg)]),
        "fob_frac_destroy": (None, [_P]),
        "fob_frac_reset": (None, [_P]),
        "fob_frac_step": (ctypes.c_int, [_P, _D, ctypes.c_double, _D, ctypes.POINTER(_Msg)]),
        "fob_frac_peek": (ctypes.c_int, [_P, _D, ctypes.c_double, _D, ctypes.POINTER(_Msg)]),
        "fob_frac_permute": (ctypes.c_int, [_P, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(_Msg)]),
        "fob_frac_samples": (ctypes.c_long, [_P]),
        "fob_frac_elapsed": (ctypes.c_double, [_P]),
        "fob_frac_terms": (ctypes.c_int, [_P]),
        "fob_frac_engine": (ctypes.c_char_p, [_P]),
        "fob_frac_soe_kernel": (ctypes.c_int, [_P, ctypes.POINTER(_D), ctypes.POINTER(_D)]),
        "fob_frac_state_size": (ctypes.c_size_t, [_P]),
        "fob_frac_save": (None, [_P, ctypes.POINTER(_Writer)]),
        "fob_frac_restore": (ctypes.c_int, [_P, ctypes.POINTER(_Reader), ctypes.POINTER(_Msg)]),
    }
    for name, (res, args) in sig.items():
        f = getattr(L, name)
        f.restype, f.argtypes = res, args
    return L


class COp:
    """One C operator with the Python operator's step/peek/permute/get_state/set_state."""

    def __init__(self, L, kind, alpha, ch=1, method=SOE, name=None):
        self.L, self.ch = L, ch
        self.p = _P()
        self.msg = _Msg()
        st = L.fob_frac_create(ctypes.byref(self.p), kind, alpha, ch, method, 0, name, ctypes.byref(self.msg))
        self.status = st
        if st != OK:
            raise ValueError(self.msg.text.decode())
        self._x = (ctypes.c_double * ch)()
        self._y = (ctypes.c_double * ch)()

    def __del__(self):
        if getattr(self, "p", None) and self.p.value:
            self.L.fob_frac_destroy(self.p)

    def _call(self, fn, x, h):
        for i, v in enumerate(np.atleast_1d(np.asarray(x, dtype=float))):
            self._x[i] = v
        st = fn(self.p, self._x, h, self._y, ctypes.byref(self.msg))
        if st != OK:
            raise ValueError(f"status {st}: {self.msg.text.decode()}")
        return np.array(self._y[:])

    def step(self, x, h):
        return self._call(self.L.fob_frac_step, x, h)

    def peek(self, x, h):
        return self._call(self.L.fob_frac_peek, x, h)

    def permute(self, perm):
        arr = (ctypes.c_int * len(perm))(*perm)
        return self.L.fob_frac_permute(self.p, arr, ctypes.byref(self.msg))

    def get_state(self) -> bytes:
        n = self.L.fob_frac_state_size(self.p)
        buf = (ctypes.c_ubyte * n)()
        w = _Writer(ctypes.cast(buf, ctypes.c_void_p), 0)
        self.L.fob_frac_save(self.p, ctypes.byref(w))
        assert w.n == n
        return bytes(buf)

    def set_state(self, data: bytes) -> int:
        buf = (ctypes.c_ubyte * max(len(data), 1)).from_buffer_copy(data or b"\0")
        r = _Reader(ctypes.cast(buf, ctypes.c_void_p), len(data), 0)
        return self.L.fob_frac_restore(self.p, ctypes.byref(r), ctypes.byref(self.msg))

    def kernel(self):
        s, w = _D(), _D()
        K = self.L.fob_frac_soe_kernel(self.p, ctypes.byref(s), ctypes.byref(w))
        return np.array(s[:K]), np.array(w[:K])


PY = {CAPUTO: CaputoDerivative, RL: RiemannLiouvilleIntegral}
METHOD = {SOE: "soe", FULL: "full"}
ENGINES = [(k, a, m) for k in (CAPUTO, RL) for a in (0.25, 0.75, 1.0) for m in (SOE, FULL)]


def _grid(kind: str, n: int, rng) -> np.ndarray:
    if kind == "uniform":
        return np.full(n, 1e-3)
    if kind == "random":
        return rng.uniform(1e-4, 2e-3, n)
    # bursts of steps shorter than the SOE's DELTA = 1e-5 s (the impact case: the exact window)
    return np.where(rng.random(n) < 0.05, rng.uniform(1e-7, 5e-6, n), 1e-3)


def _signal(n: int, rng) -> np.ndarray:
    return np.cumsum(rng.normal(size=(n, 2)), axis=0) * 0.01 + np.sin(np.arange(n)[:, None] * 0.01)


# ------------------------------------------------------------------------------------- the SOE
@pytest.mark.parametrize("alpha", [0.1, 0.15, 0.25, 0.5, 0.75, 0.85, 0.9])
def test_soe_kernel_matches_python(lib, alpha):
    """The SOE built in C by _soe.py's construction: the same number of terms and nodes (bit for
    bit: exp of the same argument); weights to 4e-15 relative (measured 2e-15: lgamma vs scipy's
    gammaln, and 1/Gamma(1-a) by tgamma vs scipy's gamma, differ by an ulp)."""
    op = COp(lib, CAPUTO, alpha, 1, SOE)
    s, w = op.kernel()
    sp, wp = soe_kernel(alpha)
    assert len(s) == len(sp)
    assert np.array_equal(s, sp)
    wpy = wp / gamma(1.0 - alpha)
    assert np.max(np.abs(w / wpy - 1.0)) <= 4e-15


# ---------------------------------------------------------------------------- closed forms
@pytest.mark.parametrize("method", [SOE, FULL])
@pytest.mark.parametrize("alpha", [0.25, 0.5, 0.75])
def test_closed_forms_linear_data(lib, alpha, method):
    """On linear data both schemes are exact: D^a t = t^(1-a)/Gamma(2-a), D^-a 1 = t^a/Gamma(1+a),
    D^-a t = t^(1+a)/Gamma(2+a); 2000 samples at 1 ms, relative error <= 1e-9 for t >= 0.01 s
    (SOE kernel error 2e-10 relative; full: round-off only, 1e-12)."""
    h, n = 1e-3, 2001
    t = np.arange(n) * h
    D = COp(lib, CAPUTO, alpha, 2, method)
    I = COp(lib, RL, alpha, 2, method)
    yd = np.array([D.step([tk, 3.0 * tk], h) for tk in t])
    yi = np.array([I.step([1.0, tk], h) for tk in t])
    late = t >= 0.01
    tol = 1e-9 if method == SOE else 1e-12
    exact_d = t ** (1 - alpha) / math.gamma(2 - alpha)
    assert np.max(np.abs(yd[late, 0] / exact_d[late] - 1)) <= tol
    assert np.max(np.abs(yd[late, 1] / (3 * exact_d[late]) - 1)) <= tol
    assert np.max(np.abs(yi[late, 0] / (t[late] ** alpha / math.gamma(1 + alpha)) - 1)) <= tol
    assert np.max(np.abs(yi[late, 1] / (t[late] ** (1 + alpha) / math.gamma(2 + alpha)) - 1)) <= tol
    assert yd[0].tolist() == [0.0, 0.0] and yi[0].tolist() == [0.0, 0.0]


@pytest.mark.parametrize("method", [SOE, FULL])
@pytest.mark.parametrize("alpha", [0.25, 0.75])
def test_caputo_of_t_squared_converges(lib, alpha, method):
    """D^a t^2 = 2 t^(2-a)/Gamma(3-a): the L1 error at t = 1 falls like h^(2-a) (measured order
    within 0.15 of 2 - a when h halves from 4 ms to 1 ms)."""
    errs = []
    for h in (4e-3, 2e-3, 1e-3):
        n = int(round(1.0 / h)) + 1
        D = COp(lib, CAPUTO, alpha, 1, method)
        y = [D.step((k * h) ** 2, h)[0] for k in range(n)]
        errs.append(abs(y[-1] - 2.0 / math.gamma(3 - alpha)))
    orders = [math.log2(errs[0] / errs[1]), math.log2(errs[1] / errs[2])]
    assert all(abs(o - (2 - alpha)) <= 0.15 for o in orders), orders


@pytest.mark.parametrize("alpha", [0.5, 0.75])
def test_mittag_leffler_relaxation(lib, alpha):
    """D^a y = -y, y(0) = 1, solved implicitly with peek (the L1 value is affine in the new
    sample): y = E_a(-t^a) within 5e-4 on [1, 5] s at 1 ms (the L1 scheme's error, as the Python
    test), and the C solution equals the Python one to 1e-13."""
    from pymittagleffler import mittag_leffler
    h, n = 1e-3, 5001
    op = COp(lib, CAPUTO, alpha, 1, SOE)
    py = CaputoDerivative(alpha, 1, "soe")
    y = np.empty(n)
    yp = np.empty(n)
    y[0] = yp[0] = 1.0
    op.step(1.0, h)
    py.step(1.0, h)
    for k in range(1, n):
        f0 = op.peek(0.0, h)[0]
        c = op.peek(1.0, h)[0] - f0
        y[k] = -f0 / (1.0 + c)
        op.step(y[k], h)
        g0 = py.peek(0.0, h)[0]
        gc = py.peek(1.0, h)[0] - g0
        yp[k] = -g0 / (1.0 + gc)
        py.step(yp[k], h)
    t = np.arange(n) * h
    exact = np.real(mittag_leffler(-(t ** alpha), alpha, 1.0))
    assert np.max(np.abs(y - exact)[t >= 1.0]) <= 5e-4
    assert np.max(np.abs(y - yp)) <= 1e-13


# ------------------------------------------------------------------------ native vs Python
@pytest.mark.parametrize("grid", ["uniform", "random", "bursts"])
@pytest.mark.parametrize("kind,alpha,method", ENGINES)
def test_engines_match_python(lib, kind, alpha, method, grid):
    """3000 samples of a random walk plus a sine on 2 channels: max |C - Python| / max |Python| <=
    1e-13 (measured <= 3.3e-15; module docstring for why not 0); alpha = 1 bit for bit. Full
    memory passes its initial 1024-sample table (growth in step)."""
    rng = np.random.default_rng(hash((kind, alpha, method, grid)) % 2**32)
    n = 3000
    hs, X = _grid(grid, n, rng), _signal(n, rng)
    c = COp(lib, kind, alpha, 2, method)
    p = PY[kind](alpha, 2, METHOD[method])
    yc = np.array([c.step(x, h) for x, h in zip(X, hs)])
    yp = np.array([p.step(x, h) for x, h in zip(X, hs)])
    d = np.max(np.abs(yc - yp))
    scale = np.max(np.abs(yp))
    if alpha == 1.0:
        assert d == 0.0
    assert d / scale <= 1e-13, f"{d:.3e} of {scale:.3e}"
    assert lib.fob_frac_samples(c.p) == p.samples == n
    assert lib.fob_frac_elapsed(c.p) == p.elapsed
    assert lib.fob_frac_engine(c.p).decode() == p._impl.engine


@pytest.mark.parametrize("kind,alpha,method", ENGINES)
def test_peek_permute_and_state(lib, kind, alpha, method):
    """peek leaves the state alone; permute is Python's permute_channels; a saved state restored
    into a fresh operator continues bit for bit; NaN / bad h are Discard with the state unchanged;
    a malformed blob is Error, the state kept."""
    rng = np.random.default_rng(7)
    n = 1500
    hs, X = _grid("bursts", n, rng), _signal(n, rng)
    c = COp(lib, kind, alpha, 2, method)
    p = PY[kind](alpha, 2, METHOD[method])
    for k in range(n // 2):
        c.step(X[k], hs[k])
        p.step(X[k], hs[k])
    before = c.get_state()
    assert np.array_equal(c.peek(X[n // 2], hs[n // 2]), c.peek(X[n // 2], hs[n // 2]))
    assert c.get_state() == before
    # non-finite input / bad h
    for x, h, word in (([np.nan, 0.0], 1e-3, "x[0]"), ([0.0, np.inf], 1e-3, "x[1]"), ([0.0, 0.0], 0.0, "h"),
                       ([0.0, 0.0], np.nan, "h")):
        with pytest.raises(ValueError, match=r"status 1: .*" + word.replace("[", r"\[")):
            c.step(x, h)
    assert c.get_state() == before
    # relabel
    assert c.permute([1, 0]) == OK
    p.permute_channels([1, 0])
    assert c.permute([0, 0]) == ERROR
    # a snapshot taken now, restored into a new operator after the original ran on
    snap = c.get_state()
    c2 = COp(lib, kind, alpha, 2, method)
    y1, y2 = [], []
    for k in range(n // 2, n):
        y1.append(c.step(X[k], hs[k]))
    assert c2.set_state(snap) == OK
    for k in range(n // 2, n):
        y2.append(c2.step(X[k], hs[k]))
    assert np.array_equal(np.array(y1), np.array(y2))
    yp = np.array([p.step(X[k], hs[k]) for k in range(n // 2, n)])
    assert np.max(np.abs(np.array(y1) - yp)) <= 1e-13 * max(1.0, np.max(np.abs(yp)))
    # malformed blobs keep the state
    st = c2.get_state()
    assert c2.set_state(snap[:-3]) == ERROR
    assert c2.set_state(b"garbage!" + snap[8:]) == ERROR
    other = COp(lib, kind, 0.5 if alpha != 0.5 else 0.6, 2, method)
    assert c2.set_state(other.get_state()) == ERROR
    assert c2.get_state() == st
    # reset: back to a fresh operator
    lib.fob_frac_reset(c2.p)
    fresh = COp(lib, kind, alpha, 2, method)
    assert c2.get_state() == fresh.get_state()


def test_parameter_errors(lib):
    """alpha outside (0, 1], channels < 1, bad method: Error naming the parameter (as the Python
    ParameterError)."""
    for alpha in (0.0, 1.5, -0.2, float("nan")):
        with pytest.raises(ValueError, match="sigma"):
            COp(lib, CAPUTO, alpha, 1, SOE, name=b"sigma")
    with pytest.raises(ValueError, match="channels"):
        COp(lib, RL, 0.5, 0, SOE)
    with pytest.raises(ValueError, match="method"):
        COp(lib, RL, 0.5, 1, 7)


def test_full_memory_grows_past_reserve(lib):
    """Full memory keeps every sample: 5000 samples (past 1024 and 2048 and 4096) at a uniform
    step, then one other step (the non-uniform path over the whole history), as the Python."""
    rng = np.random.default_rng(3)
    n = 5000
    X = _signal(n + 1, rng)
    hs = np.full(n + 1, 1e-3)
    hs[-1] = 7e-4
    for kind in (CAPUTO, RL):
        c = COp(lib, kind, 0.6, 2, FULL)
        p = PY[kind](0.6, 2, "full")
        yc = np.array([c.step(x, h) for x, h in zip(X, hs)])
        yp = np.array([p.step(x, h) for x, h in zip(X, hs)])
        assert np.max(np.abs(yc - yp)) <= 1e-13 * np.max(np.abs(yp))
        assert len(c.get_state()) > 8 * 2 * n
