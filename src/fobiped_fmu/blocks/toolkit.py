"""The block toolkit: the small pieces the numpy cores share (controllers, estimators, gaits, delay).

Beside ``core`` (the Port and the input/parameter checks of every block) this module holds what
several blocks of the control layer need, so that no core reaches into another core's private names:

* gains: ``diag_or_matrix`` (a diagonal gain applied element-wise) and ``mul_gain``;
* parameter freezing: ``freeze`` (lists -> tuples in frozen parameter dataclasses) and
  ``robot_params_tuple`` (a robot-parameter mapping as a sorted tuple of (name, value));
* checks: ``check_channels``, ``check_perm``, ``check_memory_policy``, ``check_method`` (input
  vectors: ``core.check_vector``);
* ``sig(x, a) = sign(x) |x|^a`` element-wise (docs/equations.md §3) and its boundary-layer forms
  ``sig_layer``/``sign_layer`` (§3a);
* ``MEMORY_POLICIES``/``DEFAULT_MEMORY_POLICY`` and ``ImpactBoundary``, the impact-count bookkeeping
  and memory policy (§5: "keep" | "relabel" | "reset") every block with memory applies when
  ``impact_count`` changes;
* ``METHODS``: the fractional operators' memory methods (defined in ``fobiped_fmu.blocks.fractional``).

The integer-order operators (backward difference, trapezoid integral) are the fractional operators
at α = 1 (``fractional.CaputoDerivative(1.0, ...)``, ``fractional.RiemannLiouvilleIntegral(1.0, ...)``),
exact for both methods.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.blocks.fractional import METHODS

MEMORY_POLICIES = ("keep", "relabel", "reset")
DEFAULT_MEMORY_POLICY = "reset"   # chosen by measurement, see docs/memory_policy.md


# ------------------------------------------------------------------ sig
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


# ------------------------------------------------------------------ parameters
def check_memory_policy(name: str, value: str) -> str:
    """One of MEMORY_POLICIES, else ParameterError naming the field."""
    if value not in MEMORY_POLICIES:
        raise ParameterError(f"{name} = {value!r} is not one of {MEMORY_POLICIES}")
    return value


def check_method(name: str, value: str) -> str:
    """One of METHODS (the fractional operators' memory), else ParameterError naming the field."""
    if value not in METHODS:
        raise ParameterError(f"{name} = {value!r} is not one of {METHODS}")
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
    """An integer >= 1 (a number of channels), else ParameterError naming the field."""
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} is not an integer") from None
    if v != value or v < 1:
        raise ParameterError(f"{name} = {value!r} must be an integer >= 1")
    return v


def freeze(value: Any) -> Any:
    """Lists (of lists) -> tuples so that the frozen parameter object holds no mutable data."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return value


def robot_params_tuple(value: Any) -> tuple:
    """Robot-parameter overrides (a mapping name -> number, pairs, or None) as a sorted tuple of
    (name, float) pairs, the hashable form a frozen parameter dataclass holds."""
    if value is None:
        return ()
    if isinstance(value, dict):
        return tuple(sorted((str(k), float(v)) for k, v in value.items()))
    try:
        return tuple(sorted((str(k), float(v)) for k, v in value))
    except (TypeError, ValueError):
        raise ParameterError(f"robot_params = {value!r} is not a mapping name -> number") from None


# ------------------------------------------------------------------ gains
def diag_or_matrix(mat: np.ndarray):
    """(gain, diagonal): a diagonal gain is applied as an element-wise product (faster and
    bit-identical), any other as a matrix product; see ``mul_gain``."""
    if np.count_nonzero(mat - np.diag(np.diag(mat))) == 0:
        return np.diag(mat).copy(), True
    return mat, False


def mul_gain(gain, x):
    """The gain of ``diag_or_matrix`` applied to x."""
    g, diagonal = gain
    return g * x if diagonal else g @ x


# ------------------------------------------------------------------ impacts (docs/equations.md §5)
class ImpactBoundary:
    """The impact count a block has seen and the memory policy it applies when the count changes.

    ``operators``: the block's fractional operators; at a crossing "relabel" calls
    ``permute_channels(perm)`` on each, "reset" calls ``reset()`` on each, "keep" nothing. What else
    the block keeps (filter states, initial values, step sizes) it handles itself after
    ``cross`` returned True, reading ``policy``.

        ic = boundary.read(inputs)        # the sample's impact count (the last one if not connected)
        if boundary.cross(ic): ...        # policy applied to the operators, ic recorded
    """

    _CHECKPOINT = True   # its count is state (blocks.core.checkpoint walks it)
    #: fixed at construction (the operators are the block's own, checkpointed with the block)
    _CONFIG = frozenset(("policy", "perm", "operators"))

    def __init__(self, policy: str, perm: Iterable[int] = (), operators: Iterable = ()):
        self.policy = check_memory_policy("memory_policy", policy)
        self.perm = list(perm)
        self.operators = tuple(operators)
        self.count: int | None = None   # the impact count of the last committed sample (None: none yet)

    def reset(self) -> None:
        self.count = None

    def read(self, inputs: dict) -> int:
        """``inputs["impact_count"]`` as an int; without it the last count seen (0 at the start)."""
        return int(inputs.get("impact_count", self.count if self.count is not None else 0))

    def cross(self, ic: int) -> bool:
        """Record ic; when it differs from the last count seen, apply the memory policy to the
        operators first and return True (the caller applies it to the rest of its memory)."""
        crossed = self.count is not None and ic != self.count
        if crossed:
            if self.policy == "relabel":
                for op in self.operators:
                    op.permute_channels(self.perm)
            elif self.policy == "reset":
                for op in self.operators:
                    op.reset()
        self.count = ic
        return crossed


__all__ = ["MEMORY_POLICIES", "DEFAULT_MEMORY_POLICY", "METHODS", "sig", "sig_layer", "sign_layer",
           "check_memory_policy", "check_method", "check_perm", "check_channels", "freeze", "robot_params_tuple",
           "diag_or_matrix", "mul_gain", "ImpactBoundary"]
