"""Signal sources as blocks: the scenario's external disturbance d_ext(t) as a core (and an FMU).

Our master feeds the plant's ``d_ext[j]`` as :class:`~fobiped_fmu.cosim.ExternalInput` functions
(``systems.JointDisturbance``). A system exported to another tool (``fobiped_fmu.interop.ssp``) has no
inputs on its boundary, so the same signal comes from a small FMU instead: ``Disturbance2``
(two-link, n = 2) and ``Disturbance5`` (RABBIT, n = 5), both on the core below.

    d[j](t) = sum over the terms k of joint j of  Disturbance(j, kind, amplitude, omega, t_start, t_end).value(t)

evaluated by :func:`joint_disturbance` (:meth:`Disturbance.value` in term order from 0.0), the one
function ``Scenario.d_ext`` (the reference loop), ``systems.JointDisturbance`` (the master's
external inputs) and :class:`DisturbanceSource` call, hence bit-identical values. ``Disturbance``
(one term) is defined here and is the scenario's ``scenario.Disturbance``.

Parameters (FMI names; matrices are ``name[j,k]``, joint j = 1..n, term k = 1..terms):

    amplitude[j,k]  (N.m)  omega[j,k] (rad/s)  t_start[j,k], t_end[j,k] (s)
    kind[j,k]       Integer: 0 = const (amplitude), 1 = cos (amplitude cos(omega t)), 2 = sin
    t0              (s) start time of the experiment = origin of the time grid (default 0)
    grid_step       (s) the master's communication step h (0 = no grid, see below)

A term is active on [t_start, t_end); unused terms keep amplitude 0 and an empty window
(t_start = t_end = 0). ``terms`` (default :data:`MAX_TERMS` = 4 per joint) is fixed by the FMU.
The FMU side (the FMU scripts' factory, the FMI parameter values of a scenario's disturbances,
t_end = inf written as the largest double) is ``fobiped_fmu.fmi.disturbance``; this module knows
nothing of FMI.

Discrete time: a source with no input (no direct feedthrough). Its output at each communication
point t_k is d(t_k): before the first step ``outputs`` holds d(t0); ``step(t_k, h)`` returns
d(t_{k+1}). Like an integrating block, so every master - Jacobi or Gauss-Seidel, ours, libcosim's
or ecos's - hands the plant d(t_k) over the step [t_k, t_k + h), exactly as the master's external
input does: the source adds no delay.

The time grid: with ``grid_step`` > 0, t_{k+1} is evaluated as t0 + i grid_step, i = round((t_k + h
- t0) / grid_step) (when that is within 1e-6 grid_step of t_k + h; otherwise t_k + h is used as
is) - the master's own t_k = t0 + k h, bit for bit. Hosts differ in the last bits: libcosim counts
time in nanoseconds and passes t_k = k ns in double and h = t_{k+1} - t_k, so t_k + h differs from
t0 + k h by an ulp or so (measured on the paper case: d off by up to a few 1e-13 N m, and a window
edge could be crossed one step apart); on the grid the values are the master's exactly (tested).
A grid built from the host's own h is worse (measured: 1.9999999999997797 instead of 2.0, the
window [2, 4) opening one step late), hence the parameter. ``grid_step`` = 0 (default) evaluates at t_k + h.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fobiped_fmu.blocks.core import Port, check_step, params_from, to_jsonable
from fobiped_fmu.blocks.core import TIME, Range, check_ranges
from fobiped_fmu.errors import ParameterError, StateError

MAX_TERMS = 4
KIND_CODES = {"const": 0, "cos": 1, "sin": 2}
KIND_NAMES = {v: k for k, v in KIND_CODES.items()}
DISTURBANCE_KINDS = tuple(KIND_CODES)
_MATRICES = ("amplitude", "omega", "kind", "t_start", "t_end")


@dataclass(frozen=True)
class Disturbance:
    """d_ext[joint] += amplitude * (cos | sin | 1)(omega t) for t_start <= t < t_end (joint 1-based)."""

    joint: int
    kind: str = "const"
    amplitude: float = 0.0
    omega: float = 0.0
    t_start: float = 0.0
    t_end: float = math.inf

    def value(self, t: float) -> float:
        if not (self.t_start <= t < self.t_end):
            return 0.0
        if self.kind == "cos":
            return self.amplitude * math.cos(self.omega * t)
        if self.kind == "sin":
            return self.amplitude * math.sin(self.omega * t)
        return self.amplitude


def joint_disturbance(terms, t: float) -> float:
    """The disturbance on one joint at t: the sum of its terms' ``Disturbance.value(t)``, in their
    order, from 0.0 (the one sum of the reference loop, the master's inputs and the source FMU)."""
    v = 0.0
    for d in terms:
        v += d.value(t)
    return v


def terms_by_joint(disturbances, n: int) -> list[list[Disturbance]]:
    """Each joint's terms in their order (1-based ``joint``), for :func:`joint_disturbances`."""
    return [[d for d in disturbances if d.joint == j + 1] for j in range(n)]


def joint_disturbances(groups, t: float) -> np.ndarray:
    """d(t), one entry per joint: :func:`joint_disturbance` of each joint's terms (``groups``, as
    :func:`terms_by_joint` gives them; a caller that asks often groups once)."""
    return np.array([joint_disturbance(terms, t) for terms in groups], dtype=float)


def disturbance_vector(disturbances, t: float, n: int) -> np.ndarray:
    """d_ext(t), shape (n,): :func:`joint_disturbances` of the terms grouped by joint (1-based ``joint``)."""
    return joint_disturbances(terms_by_joint(disturbances, n), t)


@dataclass(frozen=True)
class DisturbanceParams:
    """Parameters of the disturbance source (matrices are joints x terms, row j = joint j + 1).

    amplitude: amplitude of each term (N.m).
    omega: angular frequency of each term (rad/s).
    kind: waveform code of each term: 0 const, 1 cos, 2 sin.
    t_start: start of each term's window (s).
    t_end: end of each term's window, excluded (s).
    t0: start time of the experiment, origin of the time grid t0 + k h (s).
    grid_step: communication step h of the grid t0 + k h, 0 = evaluate at t_k + h as given (s).
    joints: number n of plant coordinates (fixed by the FMU).
    terms: number of terms per joint (fixed by the FMU).
    """

    amplitude: Any = None
    omega: Any = None
    kind: Any = None
    t_start: Any = None
    t_end: Any = None
    t0: float = 0.0
    grid_step: float = 0.0
    joints: int = 2
    terms: int = MAX_TERMS

    RANGES: ClassVar[dict[str, Range]] = {
        "amplitude": Range(-1e6, 1e6, why="a disturbance amplitude (N.m)"),
        "omega": Range(-1e6, 1e6, why="an angular frequency (rad/s)"),
        "kind": Range(0, 2, why="a waveform code: 0 const, 1 cos, 2 sin"),
        "t_start": TIME, "t_end": Range(TIME.lo, TIME.hi, why="a time (s); inf = no end", inf=True),
        "t0": TIME, "grid_step": Range(0.0, 1e3, why="a communication step (s); 0 = no grid"),
        "joints": Range(1, 50, why="a number of joints"), "terms": Range(1, 50, why="a number of terms per joint"),
    }

    def __post_init__(self):
        n, k = self.joints, self.terms
        for name, value in (("joints", n), ("terms", k)):
            if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1):
                raise ParameterError(f"{name} = {value!r} must be an integer >= 1")
        if not math.isfinite(float(self.t0)):
            raise ParameterError(f"t0 = {self.t0!r} is not a finite number")
        if not (math.isfinite(float(self.grid_step)) and float(self.grid_step) >= 0.0):
            raise ParameterError(f"grid_step = {self.grid_step!r} must be a finite number >= 0")
        for name in _MATRICES:
            value = getattr(self, name)
            if value is None:
                value = np.zeros((n, k))
            arr = np.asarray(value, dtype=float)
            if arr.shape != (n, k):
                raise ParameterError(f"{name}: shape {arr.shape}, expected ({n}, {k}) (joints x terms)")
            bad = [f"{name}[{i + 1},{j + 1}] = {arr[i, j]!r}" for i in range(n) for j in range(k)
                   if not math.isfinite(arr[i, j]) and not (name == "t_end" and arr[i, j] == math.inf)]
            if bad:
                raise ParameterError(f"non-finite parameter: {', '.join(bad)}")
            if name == "kind":
                codes = {int(c) for c in arr.ravel()}
                if any(c != v for c, v in zip(arr.ravel(), np.rint(arr).ravel())) or not codes <= set(KIND_NAMES):
                    raise ParameterError(f"kind = {arr.tolist()!r}: codes must be 0 (const), 1 (cos), 2 (sin)")
                frozen = tuple(tuple(int(v) for v in row) for row in arr)
            else:
                frozen = tuple(tuple(float(v) for v in row) for row in arr)
            object.__setattr__(self, name, frozen)
        check_ranges(self)


class DisturbanceSource:
    """The scenario's disturbances as a source block: no input; output d (joints) in N.m."""

    def __init__(self, params: DisturbanceParams | None = None, **overrides):
        params = params_from(DisturbanceParams, params, overrides)
        self.params = p = params
        self.n = p.joints
        # one Disturbance per term: the same value() as the scenario and the master use
        self._terms = [[Disturbance(joint=j + 1, kind=KIND_NAMES[p.kind[j][k]], amplitude=p.amplitude[j][k],
                                    omega=p.omega[j][k], t_start=p.t_start[j][k], t_end=p.t_end[j][k])
                        for k in range(p.terms)] for j in range(p.joints)]
        self.feedthrough: dict[str, tuple[str, ...]] = {"d": ()}
        self.reset()

    def input_ports(self) -> list[Port]:
        return []

    def output_ports(self) -> list[Port]:
        return [Port("d", self.n, "Real", "N.m", "external disturbance d_ext(t_k) for the plant (piecewise sinusoid)")]

    def value(self, t: float) -> np.ndarray:
        """d(t) (joints,): per joint, :func:`joint_disturbance` of its terms."""
        return joint_disturbances(self._terms, t)

    def grid_time(self, t: float, h: float) -> float:
        """t + h put on the grid t0 + i grid_step (see the module docstring)."""
        t_next = t + h
        g = self.params.grid_step
        if g == 0.0:
            return t_next
        t0 = self.params.t0
        tg = t0 + round((t_next - t0) / g) * g
        return tg if abs(tg - t_next) <= 1e-6 * g else t_next

    def reset(self) -> None:
        self.outputs = {"d": self.value(self.params.t0)}

    def step(self, t: float, h: float, inputs: dict | None = None) -> dict:
        check_step(t, h)
        self.outputs = {"d": self.value(self.grid_time(t, h))}
        return self.outputs

    def get_state(self) -> dict:
        return to_jsonable({"block": "disturbance", "outputs": {"d": self.outputs["d"]}})

    def set_state(self, state: dict) -> None:
        if state.get("block") != "disturbance":
            raise StateError(f"state of block {state.get('block')!r} given to a disturbance source")
        d = np.array(state["outputs"]["d"], dtype=float)
        if d.shape != (self.n,):
            raise StateError(f"disturbance state has {d.shape} outputs, expected ({self.n},)")
        self.outputs = {"d": d}


__all__ = ["Disturbance", "DisturbanceSource", "DisturbanceParams", "joint_disturbance", "joint_disturbances", "disturbance_vector",
           "terms_by_joint",
           "MAX_TERMS", "KIND_CODES", "DISTURBANCE_KINDS"]
