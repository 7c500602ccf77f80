"""Numerical engines behind CaputoDerivative / RiemannLiouvilleIntegral (docs/equations.md §7).

Grid: samples x_0 .. x_n at t_0 < t_1 < ... < t_n, steps h_k = t_k - t_{k-1} (any, per call).
Both schemes treat the samples as the piecewise-linear interpolant x~ and integrate it *exactly*
against the kernel:

* Caputo, L1 scheme (order 2 - a for smooth data):
      D^a x(t_n) = 1/Gamma(1-a) int_{t0}^{t_n} (t_n - s)^-a x~'(s) ds
                 = sum_k d_k [(b_k + h_k)^(1-a) - b_k^(1-a)] / Gamma(2-a),
  d_k = (x_k - x_{k-1}) / h_k, b_k = t_n - t_k. Only differences of samples enter, so x(t_0) is
  subtracted implicitly (the Caputo "subtract the initial value" of docs/equations.md §2). Note that a
  very short step amplifies noise on the samples by ~h^-a / Gamma(2-a): that is the operator, not
  the scheme.
* Riemann-Liouville integral, product trapezoid (order 2):
      D^-a x(t_n) = 1/Gamma(a) int_{t0}^{t_n} (t_n - s)^(a-1) x~(s) ds = sum_k A_k x_{k-1} + B_k x_k.

Engines:

* ``_CaputoFull`` / ``_RLFull``: store every sample and step size; O(n) work per step (a dot
  product with a cached weight table while the grid is uniform, freshly computed weights once it
  is not).
* ``_CaputoSOE`` / ``_RLSOE``: the kernel on [DELTA, TMAX] is the sum of exponentials of
  ``_soe`` (K ~ 75 modes). History intervals live in K exponential modes per channel,
  U_j(t) = int_hist exp(-s_j (t - s)) (slope or interpolant) ds, advanced exactly for
  piecewise-linear data on any grid: on every step each mode decays by exp(-s_j h), and an interval
  that leaves the recent window is added with its exact integral exp(-s_j b) h g(s_j h) (g0 for a
  slope, g1/g2 for the two end values). The recent window holds the newest interval plus any
  interval closer than DELTA to the current time (short steps at impacts); it is integrated exactly
  against the singular kernel. Cost and memory per step are O(K * channels), independent of time,
  as long as steps are >= DELTA; a burst of steps shorter than DELTA costs O(steps inside the last
  DELTA seconds) until it leaves the window.
* ``_BackwardDiff`` / ``_Trapezoid``: a = 1 (the same for both methods).

Hot path of the SOE engines: when the window is one interval of the same length as the new step
(and >= DELTA) every coefficient depends on h only and is cached for the last h. The modes and the
window's data share one (K + 1, ch) (Caputo) or (K + 2, ch) (RL) array so that the output is a
single dot product with cached weights. Which path runs depends on the state and h only, never on
the cache, so a restored state reproduces the outputs bit for bit.
"""

from __future__ import annotations

import math
import numbers

import numpy as np
from scipy.special import gamma

from fobiped_fmu.errors import InputError, StateError
from fobiped_fmu.blocks.fractional._soe import DELTA, soe_kernel
from fobiped_fmu.blocks.fractional._weights import g0, g1, g2, pdiff, rl_interval_weights

_F64 = np.dtype(np.float64)
_INF = math.inf
_isfinite = math.isfinite
_TABLE_MIN = 1024
_TINY = 1e-200
_CHUNK = 8192  # elements per BLAS call in the full-memory sums (see _dot)


# ----------------------------------------------------------------------------------------- helpers
def _bad_h(h) -> InputError:
    return InputError(f"h = {h!r} must be a finite number > 0 (the time since the previous sample, s)")


def _dot(w: np.ndarray, M: np.ndarray) -> np.ndarray:
    """w @ M for w (N,), M (N, ch), in single-threaded BLAS-sized chunks.

    OpenBLAS multithreads dot/gemv above ~9000 elements; on a busy or small machine its threads
    can spin so badly that one product takes milliseconds. Chunks of fewer elements keep every
    call single-threaded (and the result deterministic for a given N).
    """
    n = w.shape[0]
    step = max(1, _CHUNK // max(1, M.shape[1]))
    if n <= step:
        return w.dot(M)
    out = w[:step].dot(M[:step])
    for i in range(step, n, step):
        out += w[i : i + step].dot(M[i : i + step])
    return out


def _flushed(a: np.ndarray) -> np.ndarray:
    """Set coefficients below 1e-200 to 0 (in place) so that dead modes never produce subnormal
    numbers: subnormal arithmetic can be ~100 times slower, and such a mode contributes nothing."""
    a[a < _TINY] = 0.0
    return a


def _coerce_h(h) -> float:
    """float(h) for a real number (not bool); InputError otherwise."""
    if isinstance(h, (bool, np.bool_)) or not isinstance(h, numbers.Real):
        raise _bad_h(h)
    return float(h)


def _suffix_gaps(hs: list[float]) -> list[float]:
    """b_k = sum of the step sizes after interval k (0 for the last one)."""
    m = len(hs)
    b = [0.0] * m
    acc = 0.0
    for k in range(m - 2, -1, -1):
        acc = acc + hs[k + 1]
        b[k] = acc
    return b


def _as_float_list(name: str, value, length: int | None = None) -> list[float]:
    if not isinstance(value, (list, tuple)):
        raise StateError(f"state[{name!r}] must be a list, got {type(value).__name__}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise StateError(f"state[{name!r}][{i}] = {v!r} is not a finite number")
        out.append(float(v))
    if length is not None and len(out) != length:
        raise StateError(f"state[{name!r}] has {len(out)} entries, expected {length}")
    return out


def _as_matrix(name: str, value, cols: int, rows: int | None = None) -> np.ndarray:
    if not isinstance(value, (list, tuple)):
        raise StateError(f"state[{name!r}] must be a list of lists, got {type(value).__name__}")
    rows_ = [_as_float_list(f"{name}[{i}]", r, cols) for i, r in enumerate(value)]
    if rows is not None and len(rows_) != rows:
        raise StateError(f"state[{name!r}] has {len(rows_)} rows, expected {rows}")
    return np.array(rows_, dtype=float).reshape(len(rows_), cols)


def _state_int(state: dict, key: str, minimum: int = 0) -> int:
    v = state.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise StateError(f"state[{key!r}] = {v!r} must be an integer >= {minimum}")
    return v


def _state_float(state: dict, key: str) -> float:
    v = state.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise StateError(f"state[{key!r}] = {v!r} must be a finite number >= 0")
    return float(v)


# ------------------------------------------------------------------------------------------- base
class _Engine:
    """Input checks, reset, peek and common state of every engine."""

    kind = ""  # "caputo" | "rl"
    engine = ""

    def __init__(self, alpha: float, channels: int):
        self.alpha = alpha
        self.channels = channels
        self._shape = (channels,)
        self.reset()

    # -- inputs ----------------------------------------------------------------------------
    def _coerce(self, x) -> np.ndarray:
        """Slow path of the sample check: any array-like -> private float array (channels,)."""
        try:
            arr = np.array(x, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"x = {x!r} is not a numeric sample of {self.channels} value(s)") from None
        if arr.ndim == 0 and self.channels == 1:
            arr = arr.reshape(1)
        if arr.shape != self._shape:
            raise InputError(f"x: expected shape ({self.channels},), got shape {arr.shape} (x = {x!r})")
        return arr

    def _nonfinite(self, x: np.ndarray):
        bad = [f"x[{i}] = {v!r}" for i, v in enumerate(x.tolist()) if not math.isfinite(v)]
        if bad:  # (else: finite values so large that their sum overflowed)
            raise InputError(f"non-finite sample: {', '.join(bad)}")

    def _checked(self, x, h):
        """(validated sample: a float array (channels,), possibly the caller's, so copy it before
        keeping it; the same values as a list of floats; float(h)); raises InputError naming the
        culprit. The SOE hot paths inline this."""
        if type(x) is not np.ndarray or x.dtype is not _F64 or x.shape != self._shape:
            x = self._coerce(x)
        xl = x.tolist()
        if not _isfinite(sum(xl)):  # nan/inf iff a value is non-finite (or the sum overflows)
            self._nonfinite(x)
        if type(h) is not float:
            h = _coerce_h(h)
        if not 0.0 < h < _INF:
            raise _bad_h(h)
        return x, xl, h

    def _check(self, x, h):
        """(validated sample array, float(h)): :meth:`_checked` without the list."""
        x, _, h = self._checked(x, h)
        return x, h

    # -- common protocol -------------------------------------------------------------------
    def reset(self) -> None:
        self._n = 0  # samples taken (the first one is t0)
        self._t = 0.0  # time since t0 (s)
        self._reset()

    def peek(self, x, h) -> np.ndarray:
        """Output ``step(x, h)`` would return, leaving the state untouched (for implicit schemes)."""
        snap = self._snapshot()
        try:
            return self.step(x, h)
        finally:
            self._restore(snap)

    def _zeros_out(self) -> np.ndarray:
        return np.zeros(self.channels)

    def get_state(self) -> dict:
        st = {"engine": self.engine, "n": self._n, "t": self._t}
        if self._n:
            st.update(self._state())
        return st

    def set_state(self, state: dict) -> None:
        if not isinstance(state, dict):
            raise StateError(f"state must be a dict, got {type(state).__name__}")
        if state.get("engine") != self.engine:
            raise StateError(f"state['engine'] = {state.get('engine')!r} does not fit this block ({self.engine!r})")
        n = _state_int(state, "n")
        t = _state_float(state, "t")
        snap = self._snapshot()
        try:
            self.reset()
            if n:
                self._load(state, n)
            self._n, self._t = n, t
        except Exception:
            self._restore(snap)
            raise

    # subclasses: step, _reset, _snapshot, _restore, _state, _load, _permute


# ================================================================================ a = 1 (exact)
# The last sample (and any sum) as plain lists of floats: on a few channels numpy's per-call cost
# is most of a step, and the element-wise arithmetic on floats is the same IEEE operations in the
# same order as the array form.
class _BackwardDiff(_Engine):
    """a = 1 Caputo: (x_n - x_{n-1}) / h_n."""

    #: _snapshot/_restore cover everything step, reset and _permute change (blocks.core.checkpoint)
    _SNAPSHOT_COMPLETE = True

    kind, engine = "caputo", "backward_difference"

    def _reset(self):
        self._x = None

    def step(self, x, h):
        _, x, h = self._checked(x, h)
        if self._n == 0:
            self._x, self._n = x, 1
            return self._zeros_out()
        y = np.array([(a - b) / h for a, b in zip(x, self._x)])
        self._x = x
        self._n += 1
        self._t += h
        return y

    def _snapshot(self):
        return (self._n, self._t, self._x)

    def _restore(self, s):
        self._n, self._t, self._x = s

    def _state(self):
        return {"x_last": list(self._x)}

    def _load(self, state, n):
        self._x = _as_float_list("x_last", state.get("x_last"), self.channels)

    def _permute(self, perm):
        if self._x is not None:
            self._x = [self._x[i] for i in perm]


class _Trapezoid(_Engine):
    """a = 1 integral: y_n = y_{n-1} + h_n (x_n + x_{n-1}) / 2 (what scipy's cumulative_trapezoid does)."""

    #: _snapshot/_restore cover everything step, reset and _permute change (blocks.core.checkpoint)
    _SNAPSHOT_COMPLETE = True

    kind, engine = "rl", "trapezoid"

    def _reset(self):
        self._x = None
        self._acc = [0.0] * self.channels

    def step(self, x, h):
        _, x, h = self._checked(x, h)
        if self._n == 0:
            self._x, self._n = x, 1
            return self._zeros_out()
        acc = [a + h * (u + v) / 2.0 for a, u, v in zip(self._acc, x, self._x)]
        self._acc = acc
        self._x = x
        self._n += 1
        self._t += h
        return np.array(acc)

    def _snapshot(self):
        return (self._n, self._t, self._x, self._acc)

    def _restore(self, s):
        self._n, self._t, self._x, self._acc = s

    def _state(self):
        return {"x_last": list(self._x), "integral": list(self._acc)}

    def _load(self, state, n):
        self._x = _as_float_list("x_last", state.get("x_last"), self.channels)
        self._acc = _as_float_list("integral", state.get("integral"), self.channels)

    def _permute(self, perm):
        if self._x is not None:
            self._x = [self._x[i] for i in perm]
        self._acc = [self._acc[i] for i in perm]


# ============================================================================ full-memory engines
class _FullBase(_Engine):
    """Stores every sample x_k (rows of _X) and step h_k (_H[k], k >= 1)."""

    def _reset(self):
        self._X = np.empty((_TABLE_MIN, self.channels))
        self._H = np.empty(_TABLE_MIN)
        self._uniform = True  # all steps so far equal to _h0
        self._h0 = 0.0
        self._tab_h = None  # h of the weight tables
        self._reset_extra()

    def _reset_extra(self):
        pass

    def _grow(self, need: int):
        if need <= self._H.size:
            return
        cap = self._H.size
        while cap < need:
            cap *= 2
        for name in self._grow_names():
            old = getattr(self, name)
            new = np.empty((cap,) + old.shape[1:])
            new[: old.shape[0]] = old
            setattr(self, name, new)

    def _grow_names(self):
        return ("_X", "_H")

    def _table_size(self, need: int) -> int:
        """Deterministic table length: the smallest power-of-two multiple of _TABLE_MIN >= need."""
        size = _TABLE_MIN
        while size < need:
            size *= 2
        return size

    def _gaps(self, N: int, h: float):
        """Step sizes h_1..h_N (h_N = h, the new one) and b_k = t_N - t_k."""
        hs = np.empty(N)
        hs[: N - 1] = self._H[1:N]
        hs[N - 1] = h
        cs = np.cumsum(hs[::-1])[::-1]  # cs[i] = h_{i+1} + ... + h_N
        b = np.empty(N)
        b[: N - 1] = cs[1:]
        b[N - 1] = 0.0
        return hs, b

    def _commit(self, x, h, N):
        self._grow(N + 1)
        self._X[N] = x
        self._H[N] = h
        if N == 1:
            self._h0 = h
        elif h != self._h0:
            self._uniform = False
        self._n = N + 1
        self._t += h

    def _snapshot(self):
        return (self._n, self._t, self._uniform, self._h0)

    def _restore(self, s):
        self._n, self._t, self._uniform, self._h0 = s

    def _state(self):
        n = self._n
        return {"x": self._X[:n].tolist(), "h": self._H[1:n].tolist()}

    def _load(self, state, n):
        X = _as_matrix("x", state.get("x"), self.channels, n)
        H = _as_float_list("h", state.get("h"), n - 1)
        if any(v <= 0.0 for v in H):
            raise StateError("state['h'] contains a step size <= 0")
        self._grow(n)
        self._X[:n] = X
        self._H[1:n] = H
        if n >= 2:
            self._h0 = H[0]
            self._uniform = all(v == H[0] for v in H)
        self._load_extra(n)

    def _load_extra(self, n):
        pass

    def _permute(self, perm):
        self._X[: self._n] = self._X[: self._n][:, perm]


class _CaputoFull(_FullBase):
    """L1 scheme with full memory; weights c_k = pdiff(b_k, h_k, 1-a) / Gamma(2-a)."""

    kind, engine = "caputo", "l1_full"

    def _reset_extra(self):
        self._D = np.empty((_TABLE_MIN, self.channels))  # slopes d_k, k >= 1
        self._p = 1.0 - self.alpha
        self._c = 1.0 / gamma(2.0 - self.alpha)
        self._W = np.empty(0)

    def _grow_names(self):
        return ("_X", "_H", "_D")

    def _table(self, h: float, N: int) -> np.ndarray:
        if self._tab_h != h or self._W.size < N:
            size = self._table_size(N)
            self._W = pdiff(np.arange(size) * h, h, self._p) * self._c
            self._tab_h = h
        return self._W

    def step(self, x, h):
        x, h = self._check(x, h)
        N = self._n
        if N == 0:
            self._grow(1)
            self._X[0] = x
            self._n = 1
            return self._zeros_out()
        d = (x - self._X[N - 1]) / h
        if self._uniform and (N == 1 or h == self._h0):
            W = self._table(h, N)
            y = _dot(W[N - 1 : 0 : -1], self._D[1:N]) + W[0] * d
        else:
            hs, b = self._gaps(N, h)
            wts = pdiff(b, hs, self._p) * self._c
            y = _dot(wts[: N - 1], self._D[1:N]) + wts[N - 1] * d
        self._commit(x, h, N)
        self._D[N] = d
        return y

    def _load_extra(self, n):
        self._grow(n)
        for k in range(1, n):
            self._D[k] = (self._X[k] - self._X[k - 1]) / self._H[k]

    def _permute(self, perm):
        super()._permute(perm)
        if self._n > 1:
            self._D[1 : self._n] = self._D[1 : self._n][:, perm]


class _RLFull(_FullBase):
    """Product trapezoid with full memory; weights (A_k, B_k) of rl_interval_weights / Gamma(a)."""

    kind, engine = "rl", "product_trapezoid_full"

    def _reset_extra(self):
        self._ga = gamma(self.alpha)
        self._TA = self._TB = np.empty(0)

    def _table(self, h: float, N: int):
        if self._tab_h != h or self._TA.size < N:
            size = self._table_size(N)
            a, b = rl_interval_weights(np.arange(size) * h, h, self.alpha)
            self._TA, self._TB = a / self._ga, b / self._ga
            self._tab_h = h
        return self._TA, self._TB

    def step(self, x, h):
        x, h = self._check(x, h)
        N = self._n
        if N == 0:
            self._grow(1)
            self._X[0] = x
            self._n = 1
            return self._zeros_out()
        X = self._X
        if self._uniform and (N == 1 or h == self._h0):
            TA, TB = self._table(h, N)
            y = _dot(TA[N - 1 : 0 : -1], X[0 : N - 1]) + _dot(TB[N - 1 : 0 : -1], X[1:N])
            y += TA[0] * X[N - 1] + TB[0] * x
        else:
            hs, b = self._gaps(N, h)
            A, B = rl_interval_weights(b, hs, self.alpha)
            A /= self._ga
            B /= self._ga
            y = _dot(A[: N - 1], X[0 : N - 1]) + _dot(B[: N - 1], X[1:N])
            y += A[N - 1] * X[N - 1] + B[N - 1] * x
        self._commit(x, h, N)
        return y


# ============================================================================ sum-of-exponentials
class _SOEBase(_Engine):
    """Shared machinery of the SOE engines (see the module docstring)."""

    #: _snapshot/_restore cover everything step, reset and _permute change (blocks.core.checkpoint)
    _SNAPSHOT_COMPLETE = True

    _AUX = 0  # extra rows of the (K + AUX, ch) mode array holding the newest window interval

    def __init__(self, alpha: float, channels: int, beta: float, scale: float):
        s, w = soe_kernel(beta)
        self._K = s.size
        self._s = s
        self._scol = s[:, None]
        self._w = w * scale  # kernel ~ sum_j w_j exp(-s_j u) on [DELTA, TMAX]
        self._ch = None  # h of the cached fast-path coefficients
        super().__init__(alpha, channels)

    def _reset(self):
        K = self._K
        self._A = np.zeros((K + self._AUX, self.channels))
        self._make_views()
        self._wh: list[float] = []  # window step sizes, oldest first
        self._fast_h = 0.0  # = the window's only step size if it is one interval >= DELTA
        self._reset_window()

    _VIEWS = ("_U",)

    def _make_views(self):
        self._U = self._A[: self._K]  # modes (view)

    # copy/pickle: views of _A must be rebuilt on the copy, not copied as separate arrays
    def __getstate__(self):
        d = self.__dict__.copy()
        for name in self._VIEWS:
            d.pop(name, None)
        return d

    def __setstate__(self, d):
        self.__dict__.update(d)
        self._make_views()

    def _decay_col(self, h: float) -> np.ndarray:
        return _flushed(np.exp(-(self._s * h)))[:, None]

    def _merge_coef(self, b: float, hk: float, g) -> np.ndarray:
        """exp(-s b) * hk * g(s hk), shape (K, 1) (RL; the Caputo engine drops the hk)."""
        return _flushed(np.exp(-(self._s * b)) * (hk * g(self._s * hk)))[:, None]

    def _after_general(self, wh_rem: list[float]):
        self._wh = wh_rem
        self._fast_h = wh_rem[0] if len(wh_rem) == 1 and wh_rem[0] >= DELTA else 0.0

    def _modes_state(self):
        return {"terms": self._K, "modes": self._U.tolist(), "window_h": list(self._wh)}

    def _load_modes(self, state):
        terms = state.get("terms")
        if terms != self._K:
            raise StateError(f"state['terms'] = {terms!r} does not fit this block ({self._K} exponential modes)")
        self._U[:] = _as_matrix("modes", state.get("modes"), self.channels, self._K)
        wh = _as_float_list("window_h", state.get("window_h"))
        if any(v <= 0.0 for v in wh):
            raise StateError("state['window_h'] contains a step size <= 0")
        return wh


class _CaputoSOE(_SOEBase):
    """L1 scheme, history in K exponential modes.

    The window keeps the *differences* dx_k = x_k - x_{k-1} (slope times h_k), so the hot path has
    no division: the mode gain of an interval is exp(-s b) g0(s h_k) dx_k and its exact window
    weight pdiff(b_k, h_k, 1-a) / (Gamma(2-a) h_k). Row K of _A: dx of the newest window interval.
    """

    kind, engine = "caputo", "l1_soe"
    _AUX = 1

    def __init__(self, alpha: float, channels: int):
        self._p = 1.0 - alpha
        self._c = 1.0 / gamma(2.0 - alpha)
        super().__init__(alpha, channels, alpha, 1.0 / gamma(1.0 - alpha))

    _VIEWS = ("_U", "_drow", "_d")

    def _make_views(self):
        K = self._K
        self._U = self._A[:K]
        self._drow = self._A[K : K + 1]  # (1, ch) view: dx of the newest window interval
        self._d = self._A[K]  # (ch,) view of the same row

    def _reset_window(self):
        self._wd: list[np.ndarray] = []  # dx of the older window intervals, oldest first
        self._x = None

    def _cache(self, h: float):
        z = self._s * h
        e = _flushed(np.exp(-z))
        self._fE = np.ascontiguousarray(np.broadcast_to(e[:, None], (self._K, self.channels)))
        self._fM = _flushed(e * g0(z))[:, None]
        self._fw = np.concatenate((self._w, pdiff(np.zeros(1), h, self._p) * self._c / h))
        self._ch = h

    def step(self, x, h):
        # inlined _check (hot path)
        if type(x) is not np.ndarray or x.dtype is not _F64 or x.shape != self._shape:
            x = self._coerce(x)
        if not _isfinite(sum(x.tolist())):
            self._nonfinite(x)
        if type(h) is not float:
            h = _coerce_h(h)
        if not 0.0 < h < _INF:
            raise _bad_h(h)
        if h == self._fast_h:  # window = one interval of this length: cached coefficients
            if h != self._ch:
                self._cache(h)
            U = self._U
            U *= self._fE
            U += self._fM.dot(self._drow)  # the window interval joins the history
            np.subtract(x, self._x, out=self._d)
            self._x = x.copy()
            self._n += 1
            self._t += h
            return self._fw.dot(self._A)
        return self._general(x.copy(), h)

    def _general(self, x, h):
        if self._n == 0:
            self._x, self._n = x, 1
            return self._zeros_out()
        wh = self._wh + [h]
        wd = self._wd + ([self._d.copy()] if self._wh else []) + [x - self._x]
        b = _suffix_gaps(wh)
        m = len(wh)
        U = self._U * (self._fE[:, :1] if h == self._ch else self._decay_col(h))
        j = 0
        while j < m - 1 and b[j] >= DELTA:
            U += self._merge_coef(b[j], wh[j], g0) * wd[j]
            j += 1
        hw = np.array(wh[j:])
        cw = pdiff(np.array(b[j:]), hw, self._p) * self._c / hw
        y = self._w.dot(U) + cw.dot(np.array(wd[j:]))
        self._U[:] = U
        self._d[:] = wd[-1]
        self._wd = wd[j:-1]
        self._after_general(wh[j:])
        self._x = x
        self._n += 1
        self._t += h
        return y

    def _merge_coef(self, b: float, hk: float, g) -> np.ndarray:
        """exp(-s b) * g0(s hk) (times dx_k = hk * slope), shape (K, 1)."""
        return _flushed(np.exp(-(self._s * b)) * g(self._s * hk))[:, None]

    def _snapshot(self):
        return (self._n, self._t, self._A.copy(), list(self._wh), list(self._wd), self._x, self._fast_h)

    def _restore(self, s):
        self._n, self._t, A, self._wh, self._wd, self._x, self._fast_h = s
        self._A[:] = A

    def _state(self):
        st = self._modes_state()
        st["x_last"] = self._x.tolist()
        st["window_dx"] = [v.tolist() for v in self._wd] + ([self._d.tolist()] if self._wh else [])
        return st

    def _load(self, state, n):
        wh = self._load_modes(state)
        self._x = np.array(_as_float_list("x_last", state.get("x_last"), self.channels))
        wd = _as_matrix("window_dx", state.get("window_dx"), self.channels, len(wh))
        if (n == 1) != (len(wh) == 0):
            raise StateError(f"state['window_h'] has {len(wh)} entries, which does not fit n = {n}")
        if len(wh):
            self._d[:] = wd[-1]
        self._wd = [wd[i].copy() for i in range(len(wh) - 1)]
        self._after_general(wh)

    def _permute(self, perm):
        self._A[:] = self._A[:, perm]
        if self._x is not None:
            self._x = self._x[perm]
        self._wd = [v[perm] for v in self._wd]


class _RLSOE(_SOEBase):
    """Product trapezoid, history in K exponential modes.

    Rows K and K+1 of _A hold the two end values of the newest window interval; which row is the
    older one alternates (``_po``) so that the hot path writes one row instead of shifting two.
    """

    kind, engine = "rl", "product_trapezoid_soe"
    _AUX = 2

    def __init__(self, alpha: float, channels: int):
        self._ga = gamma(alpha)
        super().__init__(alpha, channels, 1.0 - alpha, 1.0 / self._ga)

    _VIEWS = ("_U", "_aux")

    def _make_views(self):
        self._U = self._A[: self._K]
        self._aux = self._A[self._K :]  # (2, ch) view of the aux rows

    def _reset_window(self):
        self._po = self._K  # row of the older end value x_{n-1}
        self._swap = 2 * self._K + 1  # po -> the other aux row
        self._wx: list[np.ndarray] = []  # samples of the window older than the last two

    def _cache(self, h: float):
        K = self._K
        z = self._s * h
        e = _flushed(np.exp(-z))
        self._fE = np.ascontiguousarray(np.broadcast_to(e[:, None], (K, self.channels)))
        ma, mb = _flushed(e * (h * g1(z))), _flushed(e * (h * g2(z)))
        a, b = rl_interval_weights(np.zeros(1), h, self.alpha)
        a, b = a[0] / self._ga, b[0] / self._ga
        # keyed by the row of the older end value: K -> (older, newer) order, K + 1 -> swapped
        self._fM = {K: np.stack((ma, mb), axis=1), K + 1: np.stack((mb, ma), axis=1)}
        self._fw = {K: np.concatenate((self._w, [a, b])), K + 1: np.concatenate((self._w, [b, a]))}
        self._ch = h

    def step(self, x, h):
        # inlined _check (hot path); x is copied into _A, never kept
        if type(x) is not np.ndarray or x.dtype is not _F64 or x.shape != self._shape:
            x = self._coerce(x)
        if not _isfinite(sum(x.tolist())):
            self._nonfinite(x)
        if type(h) is not float:
            h = _coerce_h(h)
        if not 0.0 < h < _INF:
            raise _bad_h(h)
        if h == self._fast_h:
            if h != self._ch:
                self._cache(h)
            A = self._A
            po = self._po
            U = self._U
            U *= self._fE
            U += self._fM[po].dot(self._aux)  # the window interval joins the history
            A[po] = x  # the older end value is no longer needed: the new sample takes its row
            po = self._swap - po  # the previous newer value is now the older one
            self._po = po
            self._n += 1
            self._t += h
            return self._fw[po].dot(A)
        return self._general(x, h)

    def _nodes(self) -> list[np.ndarray]:
        """Samples of the current window, oldest first (one sample when the window is empty)."""
        K, po = self._K, self._po
        pn = 2 * K + 1 - po
        if not self._wh:
            return [self._A[pn].copy()]
        return self._wx + [self._A[po].copy(), self._A[pn].copy()]

    def _general(self, x, h):
        K = self._K
        if self._n == 0:
            self._A[K + 1] = x
            self._po = K
            self._n = 1
            return self._zeros_out()
        nodes = self._nodes() + [x]
        wh = self._wh + [h]
        b = _suffix_gaps(wh)
        m = len(wh)
        U = self._U * (self._fE[:, :1] if h == self._ch else self._decay_col(h))
        j = 0
        while j < m - 1 and b[j] >= DELTA:
            U += self._merge_coef(b[j], wh[j], g1) * nodes[j] + self._merge_coef(b[j], wh[j], g2) * nodes[j + 1]
            j += 1
        ca, cb = rl_interval_weights(np.array(b[j:]), np.array(wh[j:]), self.alpha)
        X = np.array(nodes[j:])
        y = self._w.dot(U) + (ca / self._ga).dot(X[:-1]) + (cb / self._ga).dot(X[1:])
        self._U[:] = U
        self._A[K] = nodes[-2]
        self._A[K + 1] = nodes[-1]
        self._po = K
        self._wx = nodes[j:-2]
        self._after_general(wh[j:])
        self._n += 1
        self._t += h
        return y

    def _snapshot(self):
        return (self._n, self._t, self._A.copy(), list(self._wh), list(self._wx), self._po, self._fast_h)

    def _restore(self, s):
        self._n, self._t, A, self._wh, self._wx, self._po, self._fast_h = s
        self._A[:] = A

    def _state(self):
        st = self._modes_state()
        st["window_x"] = [v.tolist() for v in self._nodes()]
        st["older_row"] = self._po - self._K
        return st

    def _load(self, state, n):
        K = self._K
        wh = self._load_modes(state)
        if (n == 1) != (len(wh) == 0):
            raise StateError(f"state['window_h'] has {len(wh)} entries, which does not fit n = {n}")
        nodes = _as_matrix("window_x", state.get("window_x"), self.channels, len(wh) + 1)
        older = state.get("older_row")
        if older not in (0, 1) or isinstance(older, bool):
            raise StateError(f"state['older_row'] = {older!r} must be 0 or 1")
        self._po = K + older
        pn = 2 * K + 1 - self._po
        self._A[pn] = nodes[-1]
        if len(wh):
            self._A[self._po] = nodes[-2]
        self._wx = [nodes[i].copy() for i in range(len(wh) - 1)]
        self._after_general(wh)

    def _permute(self, perm):
        self._A[:] = self._A[:, perm]
        self._wx = [v[perm] for v in self._wx]


ENGINES = {
    ("caputo", "soe"): _CaputoSOE,
    ("caputo", "full"): _CaputoFull,
    ("rl", "soe"): _RLSOE,
    ("rl", "full"): _RLFull,
}
EXACT_ENGINES = {"caputo": _BackwardDiff, "rl": _Trapezoid}
