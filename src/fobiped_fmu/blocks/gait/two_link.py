"""Time-indexed gait of the two-link walker (docs/equations.md §1a and §6, paper's two-link case).

Each step moves (q1, q2) from q_start = (12.5°, -27.5°) to q_end = (-27.5°, 12.5°) in T = 1 s
(absolute leg angles, §1a). Both ends lie on the impact surface σ = q1 + q2 + 2φ = 0 (φ the slope).
The path is built from the leg separation u = q1 - q2 and σ:

    u(τ) = cubic Hermite (u(0), u'(0); u(T), u'(T))           monotone decreasing, u(t_p) = 0
    σ(τ) = τ (τ - t_p)(T - τ) (a + b τ) + c τ² (T - τ)² (τ - t_p)
    a = -σ'(0) / (t_p T),   a + b T = -σ'(T) / (T (T - t_p)),   c = ``clearance`` ≥ 0
    q1 = (σ - 2φ + u) / 2,   q2 = (σ - 2φ - u) / 2             (and the same for the velocities)

with τ = t - last_impact_time (the phase, exact even when the impact fell inside a step). With
h(q) = -(2 l / cos φ) sin(σ/2) sin(u/2) (the guard of §1a rewritten), the desired swing foot is above
the ground on the whole step except at its ends and at the unavoidable mid-stance scuff τ = t_p
(legs side by side): σ < 0 while u > 0 and σ > 0 (i.e. q1 + q2 > -2φ) once the legs have passed.
σ'(0) < 0 (the new swing foot lifts off) and σ'(T) < 0 (the foot comes down at the impact, it does
not stop on the ground) are required.

Velocities at the ends: ``qdot_end`` (default (-0.8, 0.3) rad/s) at the impact configuration; the
start velocities ``qdot_start`` default to the impact map of the nominal robot applied to the end
state, qdot_start = Δ_s(q_end) qdot_end, so the desired trajectory itself is consistent with the
impact and the controller sees no jump of the reference momentum from the gait.

Late impact (τ > T): the trajectory continues linearly with the end velocity,
q_d = q(T) + q̇(T)(τ - T), q̇_d = q̇(T) (C¹; σ keeps decreasing, so the foot is driven into the
ground and the impact follows). τ < 0 cannot happen (last_impact_time ≤ t); it is clipped to 0.

Discrete time: a sampled block without memory; ``step(t_k, h, u_k)`` returns q_d(t_k), q̇_d(t_k).

Stamps (docs/equations.md §8, for engines that step blocks in parallel): the outputs carry
``segment`` (the impact count they were computed for) and ``t_sample`` (t_k), so a consumer that
reads them a sample late can tell their age and the step they belong to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fobiped_fmu.blocks.core import Port, check_step, params_from, require_positive, to_jsonable
from fobiped_fmu.blocks.core import COUNT, TIME, VELOCITY, Range, check_ranges
from fobiped_fmu.errors import InputError, ParameterError, StateError

DEG = math.pi / 180.0


def _pair(name: str, value: Any) -> tuple[float, float]:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} is not a pair of numbers") from None
    if len(v) != 2 or not all(math.isfinite(x) for x in v):
        raise ParameterError(f"{name} = {value!r} must be 2 finite numbers")
    return v


@dataclass(frozen=True)
class TwoLinkGaitParams:
    """Parameters of the two-link gait.

    q_start: (q1, q2) at the start of a step, just after an impact (rad).
    q_end: (q1, q2) at the end of a step, the impact configuration (rad).
    step_time: duration T of a step (s).
    slope: ground slope φ (rad); q_start and q_end must lie on q1 + q2 + 2φ = 0.
    qdot_end: (q̇1, q̇2) at the impact configuration (rad/s); q̇1 + q̇2 < 0.
    qdot_start: (q̇1, q̇2) at the start (rad/s); None = Δ_s(q_end) qdot_end of the nominal robot.
    clearance: extra lift c ≥ 0 of σ (rad/s^5), see the module docstring.
    robot_params: robot parameter overrides for the nominal model used for qdot_start = None.
    """

    q_start: Any = (12.5 * DEG, -27.5 * DEG)
    q_end: Any = (-27.5 * DEG, 12.5 * DEG)
    step_time: float = 1.0
    slope: float = 7.5 * DEG
    qdot_end: Any = (-0.8, 0.3)
    qdot_start: Any = None
    clearance: float = 5.0
    robot_params: Any = ()

    RANGES: ClassVar[dict[str, Range]] = {
        "q_start": Range(-math.pi, math.pi, why="a leg angle (rad)"), "q_end": Range(-math.pi, math.pi, why="a leg angle (rad)"),
        "step_time": Range(0.01, 100.0, why="the duration of a step (s)"),
        "slope": Range(-0.5 * math.pi, 0.5 * math.pi, True, True, why="a ground slope (rad)"),
        "qdot_end": VELOCITY, "qdot_start": VELOCITY,
        "clearance": Range(0.0, 1e3, why="the extra lift of the swing foot (rad/s^5)"),
    }

    def __post_init__(self):
        from fobiped_fmu.blocks.toolkit import robot_params_tuple
        object.__setattr__(self, "robot_params", robot_params_tuple(self.robot_params))
        for name in ("q_start", "q_end", "qdot_end"):
            object.__setattr__(self, name, _pair(name, getattr(self, name)))
        if self.qdot_start is not None:
            object.__setattr__(self, "qdot_start", _pair("qdot_start", self.qdot_start))
        require_positive("step_time", self.step_time)
        if not (math.isfinite(float(self.slope)) and abs(float(self.slope)) < 0.5 * math.pi):
            raise ParameterError(f"slope = {self.slope!r} rad must be inside (-pi/2, pi/2)")
        c = float(self.clearance)
        if not (math.isfinite(c) and c >= 0.0):
            raise ParameterError(f"clearance = {self.clearance!r} must be >= 0")
        for name in ("q_start", "q_end"):
            q = getattr(self, name)
            sig = q[0] + q[1] + 2.0 * self.slope
            if abs(sig) > 1e-9:
                raise ParameterError(f"{name} = {q!r} is not on the impact surface q1 + q2 + 2*slope = 0 "
                                     f"(q1 + q2 + 2*slope = {sig:.3g})")
        if not (self.q_start[0] > self.q_start[1] and self.q_end[0] < self.q_end[1]):
            raise ParameterError(f"q_start = {self.q_start!r}, q_end = {self.q_end!r}: the legs must pass "
                                 "(q1 > q2 at the start, q1 < q2 at the end)")
        if not sum(self.qdot_end) < 0.0:
            raise ParameterError(f"qdot_end = {self.qdot_end!r}: q1dot + q2dot must be < 0 (the foot comes down)")
        check_ranges(self)


def _hermite(y0, m0, y1, m1, T):
    """Coefficients (highest first) of the cubic with y(0)=y0, y'(0)=m0, y(T)=y1, y'(T)=m1."""
    A = np.array([[0, 0, 0, 1], [0, 0, 1, 0], [T ** 3, T ** 2, T, 1], [3 * T ** 2, 2 * T, 1, 0]], dtype=float)
    return np.linalg.solve(A, np.array([y0, m0, y1, m1], dtype=float))


class TwoLinkGait:
    """Two-link gait (sampled block): inputs impact_count, last_impact_time; outputs q_d, qdot_d, phase."""

    #: attributes set at construction only (blocks.core.checkpoint does not copy them)
    _CONFIG = frozenset(('params', 'qdot_start', 't_p', '_u', '_du', '_s', '_ds', '_two_phi', '_T', '_end', 'feedthrough'))

    n = m = 2

    def __init__(self, params: TwoLinkGaitParams | None = None, model=None, **overrides):
        params = params_from(TwoLinkGaitParams, params, overrides)
        self.params = P = params
        T = float(P.step_time)
        if P.qdot_start is None:
            if model is None:
                from fobiped_fmu.blocks.robots import get_robot
                model = get_robot("two_link", **dict(P.robot_params))
            qdot_start = tuple(float(x) for x in model.impact(np.array(P.q_end), np.array(P.qdot_end)).qdot_plus)
        else:
            qdot_start = P.qdot_start
        self.qdot_start = qdot_start
        qs, qe, ve = P.q_start, P.q_end, P.qdot_end
        u_c = _hermite(qs[0] - qs[1], qdot_start[0] - qdot_start[1], qe[0] - qe[1], ve[0] - ve[1], T)
        du_c = np.polyder(u_c)
        # the leg-passing time t_p: the real root of u in (0, T); u must decrease monotonically
        grid = np.linspace(0.0, T, 2001)
        if np.any(np.polyval(du_c, grid) >= 0.0):
            raise ParameterError(f"qdot_start = {qdot_start!r}, qdot_end = {ve!r}: the leg separation "
                                 "q1 - q2 does not decrease monotonically over the step")
        roots = [r.real for r in np.roots(u_c) if abs(r.imag) < 1e-12 and 0.0 < r.real < T]
        t_p = float(roots[0])
        ds0 = qdot_start[0] + qdot_start[1]
        dsT = ve[0] + ve[1]
        if not ds0 < 0.0:
            raise ParameterError(f"qdot_start = {qdot_start!r}: q1dot + q2dot must be < 0 (the swing foot lifts off)")
        a = -ds0 / (t_p * T)
        b = (-dsT / (T * (T - t_p)) - a) / T
        tt = np.poly1d([1.0, 0.0])
        sigma = tt * (tt - t_p) * (T - tt) * (a + b * tt) + float(P.clearance) * tt ** 2 * (T - tt) ** 2 * (tt - t_p)
        self.t_p = t_p
        self._u = [float(c) for c in u_c]
        self._du = [float(c) for c in du_c]
        self._s = [float(c) for c in sigma.coeffs]
        self._ds = [float(c) for c in np.polyder(sigma).coeffs]
        self._two_phi = 2.0 * float(P.slope)
        self._T = T
        self._end = self._eval(T)
        self.feedthrough = {"q_d": ("impact_count", "last_impact_time"), "qdot_d": ("impact_count", "last_impact_time"),
                            "phase": ("impact_count", "last_impact_time"), "segment": ("impact_count",),
                            "t_sample": ()}
        self.reset()

    @staticmethod
    def _horner(c, x):
        y = 0.0
        for a in c:
            y = y * x + a
        return y

    def _eval(self, tau: float):
        hz = self._horner
        u, du = hz(self._u, tau), hz(self._du, tau)
        s, ds = hz(self._s, tau), hz(self._ds, tau)
        return ((s - self._two_phi + u) * 0.5, (s - self._two_phi - u) * 0.5, (ds + du) * 0.5, (ds - du) * 0.5)

    def desired(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """(q_d, qdot_d) at phase tau (s) after the last impact."""
        tau = max(float(tau), 0.0)
        if tau <= self._T:
            q1, q2, v1, v2 = self._eval(tau)
        else:
            e1, e2, v1, v2 = self._end
            dt = tau - self._T
            q1, q2 = e1 + v1 * dt, e2 + v2 * dt
        return np.array([q1, q2]), np.array([v1, v2])

    def input_ports(self) -> list[Port]:
        return [Port("impact_count", 0, "Integer", "", "number of impacts so far (plant)", range=COUNT),
                Port("last_impact_time", 0, "Real", "s", "time of the last impact (plant; t0 before any)",
                     range=TIME)]

    def output_ports(self) -> list[Port]:
        return [Port("q_d", 2, "Real", "rad", "desired leg angles (stance, swing)"),
                Port("qdot_d", 2, "Real", "rad/s", "desired leg angular velocities"),
                Port("phase", 0, "Real", "s", "time since the last impact"),
                Port("segment", 0, "Integer", "", "stamp: the impact count these outputs were computed for"),
                Port("t_sample", 0, "Real", "s", "stamp: the time these outputs were computed for")]

    def reset(self) -> None:
        q_d, qdot_d = self.desired(0.0)
        self.outputs = {"q_d": q_d, "qdot_d": qdot_d, "phase": 0.0, "segment": 0, "t_sample": 0.0}

    def step(self, t: float, h: float, inputs: dict) -> dict:
        check_step(t, h)
        try:
            t_imp = float(inputs["last_impact_time"])
        except KeyError:
            raise InputError("missing input 'last_impact_time' (inputs: impact_count, last_impact_time)") from None
        if not math.isfinite(t_imp):
            raise InputError(f"non-finite input: last_impact_time = {t_imp}")
        tau = t - t_imp
        q_d, qdot_d = self.desired(tau)
        self.outputs = {"q_d": q_d, "qdot_d": qdot_d, "phase": max(tau, 0.0),
                        "segment": int(inputs.get("impact_count", 0)), "t_sample": float(t)}
        return self.outputs

    def get_state(self) -> dict:
        return to_jsonable({"block": "two_link_gait", "outputs": self.outputs})

    def set_state(self, state: dict) -> None:
        if state.get("block") != "two_link_gait":
            raise StateError(f"state of block {state.get('block')!r} given to a two-link gait")
        o = state["outputs"]
        self.outputs = {"q_d": np.array(o["q_d"], dtype=float), "qdot_d": np.array(o["qdot_d"], dtype=float),
                        "phase": float(o["phase"]), "segment": int(o.get("segment", 0)),
                        "t_sample": float(o.get("t_sample", 0.0))}
