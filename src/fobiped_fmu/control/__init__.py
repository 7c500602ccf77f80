"""Controllers: the FOPID outer loop (docs/equations.md §2) and the fractional sliding-mode inner loop (§3).

This module also holds the small pieces the controllers and the estimators share:

* ``sig(x, a) = sign(x) |x|^a`` element-wise (§3; never a real power of a negative number);
* ``MEMORY_POLICIES`` and ``check_memory_policy`` (§5: "keep" | "relabel" | "reset");
* ``check_perm`` (a channel permutation such as the robot's ``channel_perm``);
* ``TrapezoidIntegral`` (∫ x dt, trapezoid rule) and ``BackwardDifference`` (dx/dt, backward
  difference): the integer-order members of the operator family, with the API of
  ``fobiped_fmu.fractional`` (``step(x, h)``, ``reset``, ``get_state``/``set_state``,
  ``permute_channels``). They are the α → 1 limits of the product-trapezoid D^-α and of the L1
  Caputo D^α schemes, so the FOPID at α = 1 is the classical PID on the same samples.
"""

from __future__ import annotations

import math

import numpy as np

from ..core import check_vector
from ..errors import ParameterError, StateError

MEMORY_POLICIES = ("keep", "relabel", "reset")
DEFAULT_MEMORY_POLICY = "reset"   # chosen by measurement, see docs/memory_policy.md


def sig(x: np.ndarray, a: float) -> np.ndarray:
    """sign(x) |x|^a element-wise (0 at 0)."""
    return np.sign(x) * np.abs(x) ** a


def sig_layer(x: np.ndarray, a: float, width: float) -> np.ndarray:
    """sig(x)^a with a boundary layer of half-width ``width`` (docs/equations.md §3a):
    sign(x)|x|^a for |x| >= width, x width^(a-1) inside (continuous, slope width^(a-1) at 0).
    width = 0 is sig(x)^a exactly."""
    if width <= 0.0:
        return sig(x, a)
    ax = np.abs(x)
    return np.where(ax >= width, np.sign(x) * ax ** a, x * width ** (a - 1.0))


def sign_layer(x: np.ndarray, width: float) -> np.ndarray:
    """sign(x) with a boundary layer: sat(x / width) (docs/equations.md §3a); width = 0 is sign(x)."""
    if width <= 0.0:
        return np.sign(x)
    return np.clip(x / width, -1.0, 1.0)


def fast_vector(name: str, value, size: int) -> np.ndarray:
    """``core.check_vector``, which has the fast path (a float64 vector of the right shape: one
    shape test and one finiteness test of the sum of its values)."""
    return check_vector(name, value, size)


def check_memory_policy(name: str, value: str) -> str:
    if value not in MEMORY_POLICIES:
        raise ParameterError(f"{name} = {value!r} is not one of {MEMORY_POLICIES}")
    return value


def check_perm(name: str, perm, size: int) -> tuple[int, ...]:
    """A permutation of range(size) given as a sequence of 0-based ints."""
    try:
        p = tuple(int(i) for i in perm)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {perm!r} is not a sequence of integers") from None
    if sorted(p) != list(range(size)):
        raise ParameterError(f"{name} = {perm!r} is not a permutation of 0..{size - 1}")
    return p


def check_channels(name: str, value) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} is not an integer") from None
    if v != value or v < 1:
        raise ParameterError(f"{name} = {value!r} must be an integer >= 1")
    return v


class _IntegerOperator:
    """Shared state handling of the two integer-order operators (one previous sample)."""

    kind = ""

    def __init__(self, channels: int = 1):
        self.channels = check_channels("channels", channels)
        self.reset()

    def reset(self) -> None:
        self._prev = None          # previous sample (ndarray) or None before the first sample
        self._acc = np.zeros(self.channels)

    def permute_channels(self, perm) -> None:
        p = list(check_perm("perm", perm, self.channels))
        if self._prev is not None:
            self._prev = self._prev[p]
        self._acc = self._acc[p]

    def get_state(self) -> dict:
        return {"kind": self.kind, "channels": self.channels,
                "prev": None if self._prev is None else self._prev.tolist(),
                "acc": self._acc.tolist()}

    def set_state(self, state: dict) -> None:
        if state.get("kind") != self.kind or state.get("channels") != self.channels:
            raise StateError(f"state of a {state.get('kind')!r} operator with {state.get('channels')} channels "
                             f"does not fit a {self.kind!r} operator with {self.channels} channels")
        self._prev = None if state["prev"] is None else np.array(state["prev"], dtype=float)
        self._acc = np.array(state["acc"], dtype=float)


class TrapezoidIntegral(_IntegerOperator):
    """I_k = I_{k-1} + h/2 (x_{k-1} + x_k), I_0 = 0 (the first sample after reset returns 0)."""

    kind = "trapezoid"

    def step(self, x, h: float) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(self.channels)
        if self._prev is not None:
            self._acc = self._acc + (0.5 * h) * (self._prev + x)
        self._prev = x.copy()
        return self._acc.copy()


class BackwardDifference(_IntegerOperator):
    """D_k = (x_k - x_{k-1}) / h, D_0 = 0 (Caputo convention: the first sample is the initial value)."""

    kind = "backward_difference"

    def step(self, x, h: float) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(self.channels)
        out = np.zeros(self.channels) if self._prev is None else (x - self._prev) / h
        self._prev = x.copy()
        self._acc = out
        return out.copy()


def is_integer_order(alpha: float) -> bool:
    return math.isclose(float(alpha), 1.0, rel_tol=0.0, abs_tol=0.0)


from .fopid import Fopid, FopidParams  # noqa: E402  (helpers above are imported by the submodules)
from .fsmc import Fsmc, FsmcParams  # noqa: E402

__all__ = ["Fopid", "FopidParams", "Fsmc", "FsmcParams", "sig", "sig_layer", "sign_layer", "MEMORY_POLICIES", "DEFAULT_MEMORY_POLICY",
           "check_memory_policy", "check_perm", "TrapezoidIntegral", "BackwardDifference"]
