"""Public fractional operators: streaming blocks and batch functions (docs/architecture.md).

    CaputoDerivative(alpha, channels=1, method="soe"|"full")          D^alpha,  0 < alpha <= 1
    RiemannLiouvilleIntegral(alpha, channels=1, method="soe"|"full")  D^-alpha, 0 < alpha <= 1
        .step(x, h) -> ndarray(channels)   x: sample at the new time; h: time since previous sample
        .peek(x, h)                        the same value without changing the state
        .reset()  .get_state()  .set_state(state)  .permute_channels(perm)
    caputo(x, h, alpha, method="soe")      rl_integral(x, h, alpha, method="soe")   (axis 0 = time)

Meaning of the first sample: the first ``step`` after construction or ``reset`` is the sample at t0;
its ``h`` is validated but not used. The Caputo derivative returns 0 there and remembers x(t0) (the
L1 scheme only uses differences, i.e. it subtracts x(t0)); the RL integral returns 0 there. Every
later ``step(x, h)`` is the sample at t_prev + h, and h may change from call to call.

Methods (docs/equations.md §7):

* ``"full"``: the reference, L1 scheme for D^alpha (order 2 - alpha) and product trapezoid for
  D^-alpha (order 2), both with piecewise-linear interpolation of the samples; stores the whole
  history (O(n) work per step).
* ``"soe"``: the same schemes with the history kernel replaced, on [1e-5 s, 1e5 s], by a sum of
  ~75 exponentials of relative error <= 2e-10; the recent interval(s) (at least the newest one,
  and all of them within 1e-5 s of now) are integrated exactly against the singular kernel.
  Constant cost and memory per step; agrees with "full" to ~1e-11 relative (at most 1.5e-9
  absolute on the 20 s test signals, whose values reach ~300).
* alpha = 1 is exact for both methods: the backward difference (x_n - x_{n-1}) / h_n for the
  derivative, the trapezoid rule for the integral.

State: ``get_state()`` returns plain JSON data (numbers, lists, dicts, strings); after
``set_state`` the next outputs are bit-for-bit those of the original run. ``permute_channels(perm)``
makes new channel i carry the history of old channel ``perm[i]`` (numpy's ``x[perm]``), which is
the "relabel" memory policy at an impact (docs/equations.md §5).
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.blocks.fractional._engines import ENGINES, EXACT_ENGINES

METHODS = ("soe", "full")


def _check_alpha(alpha) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real):
        raise ParameterError(f"alpha = {alpha!r} must be a real number in (0, 1]")
    a = float(alpha)
    if not (math.isfinite(a) and 0.0 < a <= 1.0):
        raise ParameterError(f"alpha = {alpha!r} is outside (0, 1]")
    return a


def _check_channels(channels) -> int:
    if isinstance(channels, bool) or not isinstance(channels, numbers.Integral) or channels < 1:
        raise ParameterError(f"channels = {channels!r} must be an integer >= 1")
    return int(channels)


def _check_method(method) -> str:
    if method not in METHODS:
        raise ParameterError(f"method = {method!r} is not one of {', '.join(repr(m) for m in METHODS)}")
    return method


class _FractionalOperator:
    _KIND = ""
    _NAME = ""
    #: fixed at construction: only the engine ``_impl`` is state (blocks.core.checkpoint)
    _CONFIG = frozenset(("_alpha", "_channels", "_method", "step", "peek"))

    def __init__(self, alpha, channels=1, method="soe"):
        self._alpha = _check_alpha(alpha)
        self._channels = _check_channels(channels)
        self._method = _check_method(method)
        if self._alpha == 1.0:
            self._impl = EXACT_ENGINES[self._KIND](self._alpha, self._channels)
        else:
            self._impl = ENGINES[(self._KIND, self._method)](self._alpha, self._channels)
        # bind the engine's step directly: no wrapper call in the hot path
        self.step = self._impl.step
        self.peek = self._impl.peek

    # read-only configuration
    @property
    def alpha(self) -> float:
        """Order alpha in (0, 1]."""
        return self._alpha

    @property
    def channels(self) -> int:
        """Number of signals processed at once."""
        return self._channels

    @property
    def method(self) -> str:
        """"soe" (sum of exponentials, constant cost) or "full" (full-memory reference)."""
        return self._method

    @property
    def samples(self) -> int:
        """Samples taken since construction/reset (the first one is t0)."""
        return self._impl._n

    @property
    def elapsed(self) -> float:
        """Time since t0 (s), the sum of the step sizes given."""
        return self._impl._t

    def step(self, x, h) -> np.ndarray:  # replaced per instance by the engine's step (same contract)
        """Take the sample x (shape (channels,), or a float when channels == 1) at t_prev + h."""
        return self._impl.step(x, h)

    def peek(self, x, h) -> np.ndarray:  # replaced per instance by the engine's peek
        """Value ``step(x, h)`` would return, without changing the state (for implicit schemes)."""
        return self._impl.peek(x, h)

    def reset(self) -> None:
        """Forget the history: the next step is the sample at t0."""
        self._impl.reset()

    def get_state(self) -> dict:
        """Plain JSON-serialisable snapshot of the whole memory."""
        st = {"type": type(self).__name__, "alpha": self._alpha, "channels": self._channels,
              "method": self._method}
        st.update(self._impl.get_state())
        return st

    def set_state(self, state: dict) -> None:
        """Restore a ``get_state()`` snapshot (StateError if it belongs to another block)."""
        if not isinstance(state, dict):
            raise StateError(f"state must be a dict, got {type(state).__name__}")
        for key, mine in (("type", type(self).__name__), ("alpha", self._alpha),
                          ("channels", self._channels), ("method", self._method)):
            if state.get(key) != mine:
                raise StateError(f"state[{key!r}] = {state.get(key)!r} does not fit this block ({key} = {mine!r})")
        self._impl.set_state(state)

    def permute_channels(self, perm) -> None:
        """New channel i takes the history of old channel perm[i] (e.g. [1, 0] swaps two)."""
        try:
            p = [int(v) for v in perm]
            ok = all(float(v) == int(v) for v in perm) and sorted(p) == list(range(self._channels))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ParameterError(f"perm = {perm!r} is not a permutation of 0..{self._channels - 1}")
        self._impl._permute(np.array(p, dtype=np.intp))

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(alpha={self._alpha!r}, channels={self._channels}, "
                f"method={self._method!r})")


class CaputoDerivative(_FractionalOperator):
    """Caputo derivative D^alpha of n channels at once, 0 < alpha <= 1 (alpha = 1: backward difference).

    L1 scheme on the piecewise-linear interpolant of the samples (docs/equations.md §7), on any grid.
    ``method="soe"`` (default) has constant cost per step; ``method="full"`` is the reference.
    """

    _KIND = "caputo"


class RiemannLiouvilleIntegral(_FractionalOperator):
    """Riemann-Liouville integral D^-alpha of n channels at once, 0 < alpha <= 1 (alpha = 1: trapezoid).

    Product trapezoid on the piecewise-linear interpolant of the samples (docs/equations.md §7), any grid.
    Pitfall (docs/equations.md §7): a non-zero x(t0) contributes x(t0) t^alpha / Gamma(1 + alpha) here,
    and e(0) t^-alpha / Gamma(1 - alpha) to its derivative; subtract it upstream if unwanted.
    """

    _KIND = "rl"


# ------------------------------------------------------------------------------------------ batch
def _batch(cls, x, h, alpha, method):
    a = _check_alpha(alpha)
    m = _check_method(method)
    try:
        arr = np.array(x, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"x = {x!r} is not a numeric array") from None
    if arr.ndim not in (1, 2) or arr.shape[0] < 1 or (arr.ndim == 2 and arr.shape[1] < 1):
        raise InputError(f"x: expected shape (N,) or (N, channels) with N >= 1, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise InputError(f"non-finite sample: x[{', '.join(map(str, idx))}] = {float(arr[idx])!r}")
    N = arr.shape[0]
    x2 = arr.reshape(N, -1)
    try:
        harr = np.array(h, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"h = {h!r} is not a number or an array of numbers") from None
    if harr.ndim == 0:
        hv = float(harr)
        if isinstance(h, bool) or not (math.isfinite(hv) and hv > 0.0):
            raise InputError(f"h = {h!r} must be a finite number > 0")
        steps = [hv] * N
    else:
        if harr.shape != (N - 1,):
            raise InputError(f"h: expected a scalar or {N - 1} step sizes (len(x) - 1), got shape {harr.shape}")
        bad = np.nonzero(~(np.isfinite(harr) & (harr > 0.0)))[0]
        if bad.size:
            raise InputError(f"h[{int(bad[0])}] = {float(harr[bad[0]])!r} must be a finite number > 0")
        steps = [1.0] + harr.tolist()  # the first sample's h is unused
    op = cls(a, x2.shape[1], m)
    out = np.empty_like(x2)
    step = op.step
    for i in range(N):
        out[i] = step(x2[i], steps[i])
    return out.reshape(arr.shape)


def caputo(x, h, alpha, method="soe") -> np.ndarray:
    """Caputo derivative of the samples x (axis 0 = time, shape (N,) or (N, channels)).

    h: the uniform step (s) or an array of the N - 1 step sizes. Returns an array shaped like x;
    row 0 (t0) is 0. Same numbers as feeding ``CaputoDerivative(alpha, channels, method)`` sample
    by sample.
    """
    return _batch(CaputoDerivative, x, h, alpha, method)


def rl_integral(x, h, alpha, method="soe") -> np.ndarray:
    """Riemann-Liouville integral of the samples x (axis 0 = time); see ``caputo`` for x and h."""
    return _batch(RiemannLiouvilleIntegral, x, h, alpha, method)
