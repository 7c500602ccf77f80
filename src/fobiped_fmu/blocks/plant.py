"""HybridPlant: the hybrid port-Hamiltonian biped as an integrating block (docs/equations.md §1).

Continuous phase (flow), with x = (q, p) and the inputs held over the communication step:

    qdot = M(q)^-1 p,     pdot = -grad_q H + B tau + d_x + d_ext,     d_x = kappa grad_q H

(kappa is the plant's model error; the controllers use the nominal model, kappa = 0).

Jump (impact): when the guard h(q) (swing-foot height above the ground line) crosses zero from
above while the swing foot is ahead of the stance foot by more than ``min_swing_ahead`` and moving
down, q+ = Delta_n q-, qdot+ = Delta_s(q-) qdot-, p+ = M(q+) qdot+ (RobotModel.impact, the
floating-base map). The mid-stance scuff (h = 0 with the legs side by side, or the trailing foot
dipping just after lift-off) is not an impact: there the swing foot is not ahead of the stance foot.
For RABBIT this is the design's "ignore the first half of the step": in the first half the swing
foot is behind the stance foot.

Numerics: classical RK4 with equal substeps of at most ``substep`` (default 1 ms) inside each
communication step (substep times t + h j / N, never accumulated). The guard is checked at every
substep end; a sign change is located by Brent's method on the guard along RK4 re-integrations of
variable length from the substep start (event time to 1e-13 s in the bracket), the impact map is
applied there and the rest of the substep is integrated from the post-impact state, so any number
of impacts per communication step is handled.

Falls (non-finite state, hip below ``fall_height`` above the ground, a point other than the feet
below the ground) set ``fallen`` and ``fall_reason``; the plant then keeps its last valid state.
World positions: the robot frame is the world frame translated to the stance foot; the stance
foot's world position moves to the impact point at each impact; ``stance_leg`` names the physical
leg (1 or 2) across relabellings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar
from operator import mul as _mul

import numpy as np
from scipy.optimize import brentq

from fobiped_fmu.blocks.core import Port, check_step, check_vector, require_positive, to_jsonable
from fobiped_fmu.blocks.core import ANGLE, TIME, TORQUE, VELOCITY, Range, check_ranges
from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.blocks.robots import RobotModel
from fobiped_fmu.blocks.robots.descriptions import DEFAULT_Q0  # the robots' default initial coordinates


#: Guard height (m) below which a swing foot coming down counts as touching the ground. A master
#: that steps exactly to an impact instant it was told (event-synchronised co-simulation) ends the
#: step with the guard a few 1e-17 m above zero; 1e-12 m is 1e-11 s of foot travel at 0.1 m/s,
#: far inside the 1e-9 s event-time requirement.
GUARD_TOL = 1e-12

#: the plant integrates at most this many RK4 substeps per communication step: substep >= h / this
#: (checked at each step; the scenario layer checks it against time.step before the run)
MAX_SUBSTEPS = 1000
#: the smallest RK4 substep (s), whatever the step
MIN_SUBSTEP = 1e-6


@dataclass(frozen=True)
class PlantParams:
    """Plant options (the robot's physical parameters live in RobotModel.params).

    kappa: model-error factor, d_x = kappa grad_q H (1).
    substep: largest RK4 substep (s).
    fall_height: hip height above the ground below which the robot has fallen (m); None = half the
    hip height of the initial posture q0.
    min_swing_ahead: the swing foot must be this far ahead of the stance foot for an impact (m);
    the margin keeps the mid-stance scuff (feet side by side, ahead = 0 up to rounding) out.
    stance_leg: physical leg (1 or 2) on the ground at t0.
    t0: start time (s), the initial last_impact_time.
    foot0: world position (x, y) of the initial stance foot (m).
    """

    kappa: float = 0.0
    substep: float = 1e-3
    fall_height: float | None = None
    min_swing_ahead: float = 0.01
    stance_leg: int = 1
    t0: float = 0.0
    foot0: tuple[float, float] = (0.0, 0.0)

    RANGES: ClassVar[dict[str, Range]] = {
        "kappa": Range(-10.0, 10.0, why="a model-error factor"),
        "substep": Range(MIN_SUBSTEP, 1.0, why=f"an RK4 substep (s), also >= step/{MAX_SUBSTEPS}"),
        "fall_height": Range(0.0, 100.0, why="a hip height (m)"),
        "min_swing_ahead": Range(-10.0, 10.0, why="a distance (m)"),
        "stance_leg": Range(1, 2, why="a leg (1 or 2)"),
        "t0": TIME, "foot0": Range(-1e6, 1e6, why="a position (m)"),
    }
    #: the ranges of HybridPlant's other construction arguments (robot coordinates)
    START_RANGES: ClassVar[dict[str, Range]] = {"q0": ANGLE, "qdot0": VELOCITY}


class HybridPlant:
    """Integrating block for a :class:`RobotModel`; see the module docstring.

    HybridPlant(model, kappa=0.0, q0=None, qdot0=None, substep=1e-3, fall_height=None,
                min_swing_ahead=0.01, stance_leg=1, t0=0.0, foot0=(0, 0))
    """

    #: attributes set at construction only (blocks.core.checkpoint does not copy them)
    _CONFIG = frozenset(('model', 'q0', 'qdot0', 'params', 'kappa', '_zeros_n', '_i_hip', '_i_swing', '_i_body', 'feedthrough'))

    def __init__(self, model: RobotModel, kappa: float = 0.0, q0=None, qdot0=None, *,
                 params: PlantParams | None = None, **overrides):
        if not isinstance(model, RobotModel):
            raise ParameterError(f"model = {model!r} is not a RobotModel")
        self.model = model
        n = model.n
        base = params or PlantParams()
        opts = dict(overrides)
        opts["kappa"] = kappa if kappa is not None else base.kappa
        try:
            base = PlantParams(**{**base.__dict__, **opts})
        except TypeError as exc:
            raise ParameterError(f"HybridPlant: {exc}") from None
        k = float(base.kappa)
        if not math.isfinite(k):
            raise ParameterError(f"kappa = {base.kappa!r} is not finite")
        require_positive("substep", base.substep)
        if base.stance_leg not in (1, 2):
            raise ParameterError(f"stance_leg = {base.stance_leg!r} is not 1 or 2")
        if q0 is None:
            if model.name not in DEFAULT_Q0:
                raise ParameterError(f"q0 is required for robot {model.name!r}")
            q0 = DEFAULT_Q0[model.name]
        self.q0 = check_vector("q0", q0, n).copy()
        self.qdot0 = check_vector("qdot0", np.zeros(n) if qdot0 is None else qdot0, n).copy()
        for name, vec in (("q0", self.q0), ("qdot0", self.qdot0)):
            for i, x in enumerate(vec.tolist()):
                PlantParams.START_RANGES[name].check(f"{name}[{i + 1}]", x)
        fh = base.fall_height
        if fh is None:
            fh = max(0.0, 0.5 * float(model.height(model.hip(self.q0))))
        if not (math.isfinite(fh) and fh >= 0.0):
            raise ParameterError(f"fall_height = {base.fall_height!r} must be >= 0")
        if not math.isfinite(base.min_swing_ahead):
            raise ParameterError(f"min_swing_ahead = {base.min_swing_ahead!r} is not finite")
        foot0 = check_vector("foot0", base.foot0, 2)
        self.params = PlantParams(kappa=k, substep=float(base.substep), fall_height=float(fh),
                                  min_swing_ahead=float(base.min_swing_ahead),
                                  stance_leg=int(base.stance_leg), t0=float(base.t0),
                                  foot0=(float(foot0[0]), float(foot0[1])))
        check_ranges(self.params)
        self.kappa = k
        self._zeros_n = np.zeros(n)   # d_ext when not given (read only)
        self._memo_x, self._memo_t = None, None   # state_terms of the last state (see _terms)
        base = 2 * n + 1   # index of the first point in the state terms
        self._i_hip = base + 2 * model.hip_index
        self._i_swing = base + 2 * model.point_names.index(model.description.swing_foot)
        self._i_body = [base + 2 * k for k in model.body_points]
        self.feedthrough = {}
        self.fall_reason = ""
        self.reset()

    # ---- ports ---------------------------------------------------------------------------------
    def input_ports(self) -> list[Port]:
        m, n = self.model.m, self.model.n
        return [Port("tau", m, "Real", "N.m", "actuator torques (B tau enters pdot)", range=TORQUE),
                Port("d_ext", n, "Real", "N.m", "external generalised disturbance d_t", range=TORQUE)]

    def output_ports(self) -> list[Port]:
        n = self.model.n
        return [
            Port("q", n, "Real", "rad", "generalised coordinates"),
            Port("qdot", n, "Real", "rad/s", "generalised velocities"),
            Port("p", n, "Real", "kg.m2/s", "generalised momenta M(q) qdot"),
            Port("H", 0, "Real", "J", "Hamiltonian (nominal model)"),
            Port("guard", 0, "Real", "m", "swing-foot height above the ground"),
            Port("impact_count", 0, "Integer", "", "number of impacts so far"),
            Port("last_impact_time", 0, "Real", "s", "time of the last impact (t0 before any)"),
            Port("stance_leg", 0, "Integer", "", "physical leg on the ground (1 or 2)", 1),
            Port("hip_x", 0, "Real", "m", "hip x, world"),
            Port("hip_y", 0, "Real", "m", "hip y, world"),
            Port("foot_x", 0, "Real", "m", "stance foot x, world"),
            Port("foot_y", 0, "Real", "m", "stance foot y, world"),
            Port("fallen", 0, "Boolean", "", "the robot has fallen; the plant no longer advances"),
            Port("d_model", n, "Real", "N.m", "model error kappa grad_q H"),
            Port("impulse_n", 0, "Real", "N.s", "normal ground impulse of the last impact"),
            Port("impulse_t", 0, "Real", "N.s", "tangential ground impulse of the last impact"),
            Port("friction_violation", 0, "Boolean", "",
                 "an impact had a non-positive normal impulse or left the friction cone"),
        ]

    # ---- protocol ------------------------------------------------------------------------------
    def reset(self) -> None:
        model = self.model
        p0 = model.M(self.q0) @ self.qdot0
        self._x = np.concatenate([self.q0, p0])
        self._foot = np.array(self.params.foot0, dtype=float)
        self._count = 0
        self._last_impact = self.params.t0
        self._stance = self.params.stance_leg
        self._fallen = False
        self.fall_reason = ""
        self._impulse = np.zeros(2)
        self._friction_violation = False
        self._update_outputs()
        self._check_fall(self._x)
        self._update_outputs()

    def step(self, t: float, h: float, inputs: dict) -> dict:
        """Advance over [t, t+h] with tau and d_ext held; return the outputs at t + h."""
        check_step(t, h)
        m, n = self.model.m, self.model.n
        if "tau" not in inputs:
            raise InputError("inputs: 'tau' is missing")
        tau = check_vector("tau", inputs["tau"], m)
        d_ext = check_vector("d_ext", inputs["d_ext"], n) if "d_ext" in inputs else self._zeros_n
        if not self.params.substep >= h / MAX_SUBSTEPS:   # the same rule and message as the native kernel
            raise InputError(f"substep = {self.params.substep!r} is below h / {MAX_SUBSTEPS} = {h / MAX_SUBSTEPS!r} s "
                             f"(at most {MAX_SUBSTEPS} RK4 substeps per communication step: a larger substep or "
                             "a shorter step)")
        if self._fallen:
            return self.outputs
        f = (self.model.B @ tau + d_ext).tolist()
        N = max(1, math.ceil(h / self.params.substep - 1e-9))
        x = self._x.tolist()          # the substeps work on plain lists of floats (x = (q, p))
        g_old = self._guard_of(self._terms(x))
        for j in range(N):
            ta = t + h * j / N
            tb = t + h * (j + 1) / N
            x, g_old = self._advance(x, g_old, ta, tb, f)
            if self._fallen:
                break
        if not self._fallen:
            self._x = np.array(x)
        self._update_outputs()
        return self.outputs

    def get_state(self) -> dict:
        return to_jsonable({
            "robot": self.model.name, "x": self._x, "foot": self._foot, "impact_count": self._count,
            "last_impact_time": self._last_impact, "stance_leg": self._stance,
            "fallen": self._fallen, "fall_reason": self.fall_reason, "impulse": self._impulse,
            "friction_violation": self._friction_violation,
        })

    def set_state(self, state: dict) -> None:
        try:
            if state["robot"] != self.model.name:
                raise StateError(f"state robot = {state['robot']!r}, this plant is {self.model.name!r}")
            x = np.array(state["x"], dtype=float)
            foot = np.array(state["foot"], dtype=float)
            impulse = np.array(state["impulse"], dtype=float)
            if x.shape != (2 * self.model.n,) or foot.shape != (2,) or impulse.shape != (2,):
                raise StateError(f"state shapes x {x.shape}, foot {foot.shape}, impulse {impulse.shape} do not fit")
            stance = int(state["stance_leg"])
            if stance not in (1, 2):
                raise StateError(f"stance_leg = {stance!r} is not 1 or 2")
            self._x, self._foot, self._impulse = x, foot, impulse
            self._count = int(state["impact_count"])
            self._last_impact = float(state["last_impact_time"])
            self._stance = stance
            self._fallen = bool(state["fallen"])
            self.fall_reason = str(state["fall_reason"])
            self._friction_violation = bool(state["friction_violation"])
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, StateError):
                raise
            raise StateError(f"bad plant state: {exc!r}") from None
        self._update_outputs()

    # ---- the three pieces of the hybrid system (Drake's CompassGait style) ----------------------
    def dynamics(self, x: np.ndarray, f: np.ndarray) -> np.ndarray:
        """Flow: dx/dt with generalised forces f = B tau + d_ext and the model error kappa grad_q H."""
        return self.model.rhs_fast(x.tolist(), f, 1.0 - self.kappa)

    def guard(self, x: np.ndarray) -> float:
        """Event indicator h(q): swing-foot height above the ground (m)."""
        return self.model.contact_fast(x[: self.model.n].tolist())[0]

    def is_impact(self, x: np.ndarray) -> bool:
        """A zero of the guard is an impact iff the swing foot is ahead and moving down."""
        n = self.model.n
        q = x[:n]
        _, ahead = self.model.contact_fast(q.tolist())
        if ahead <= self.params.min_swing_ahead:
            return False
        qdot = self.model.solve(q, x[n:])
        return self.model.guard_rate(q, qdot) < 0.0

    def reset_map(self, x: np.ndarray):
        """Jump: (x+, ImpactResult) for the pre-impact state x-."""
        n = self.model.n
        q = x[:n]
        qdot = self.model.solve(q, x[n:])
        res = self.model.impact(q, qdot)
        return np.concatenate([res.q_plus, res.p_plus]), res

    # ---- for an external integrator (FMI Model Exchange: fobiped_fmu.fmi.fmi3) ------------------------
    def set_continuous_state(self, x, check_fall: bool = True) -> bool:
        """Take x = (q, p) from an external integrator: the fall check of a substep end, then the
        outputs. Returns ``fallen``; a fallen plant keeps its last state and ignores x.
        check_fall=False: no fall check (outputs as pure functions of x; Model Exchange outside
        Event Mode, where a discrete state must not change)."""
        x = np.array(x, dtype=float)
        if x.shape != (2 * self.model.n,):
            raise StateError(f"continuous state has shape {x.shape}, expected ({2 * self.model.n},)")
        if not self._fallen and not (check_fall and self._check_fall(x)):
            self._x = x
        self._update_outputs()
        return self._fallen

    def apply_impact(self, t: float) -> np.ndarray:
        """Jump at time t from the current state (an event located by an external integrator):
        reset_map and the bookkeeping of step() (impact_count, last_impact_time, stance_leg, foot,
        impulses, friction flag), then the fall check; returns x+. The caller tests is_impact."""
        x_plus = self._apply_impact(self._x, float(t))
        if not self._check_fall(x_plus):
            self._x = x_plus
        self._update_outputs()
        return self._x.copy()

    # ---- integration ---------------------------------------------------------------------------
    def _terms(self, x: list) -> tuple:
        """The generated state_terms at x (qdot, grad_qH, V, points), remembered for the last x: a
        substep ends where the next one starts, and the outputs are taken there."""
        if x == self._memo_x:
            return self._memo_t
        t = self.model.generated.state_terms(x, self.model.constants)
        self._memo_x, self._memo_t = x, t
        return t

    def hip_margin(self, x) -> float:
        """Hip height above the ground line minus ``fall_height`` (m) at the state x = (q, p) (a list
        of floats): the fall test of this plant and the ME plant's fall indicator (negative: fallen)."""
        return self._hip_height(self._terms(x)) - self.params.fall_height

    def _hip_height(self, terms: tuple) -> float:
        i = self._i_hip
        return terms[i + 1] + terms[i] * self.model.slope_tan

    def _guard_of(self, terms: tuple) -> float:
        """Guard h(q) (swing-foot height above the ground line) from state terms."""
        i = self._i_swing
        return terms[i + 1] + terms[i] * self.model.slope_tan

    def _rk4(self, x: list, dt: float, f: list) -> list:
        """One classical RK4 step on plain lists (x = (q, p), f = B tau + d_ext): the same
        element-wise operations as x + (dt/6)(k1 + 2(k2 + k3) + k4) on arrays, bit for bit.
        k1 = (qdot, f - gs grad_qH) from the state terms at x, the other stages from the generated rhs."""
        rhs, P, gs = self.model.generated.rhs, self.model.constants, 1.0 - self.kappa
        n = self.model.n
        hd = 0.5 * dt
        t = self._terms(x)
        k1 = list(t[:n]) + [a - gs * b for a, b in zip(f, t[n:2 * n])]
        k2 = rhs([a + hd * b for a, b in zip(x, k1)], f, P, gs)
        k3 = rhs([a + hd * b for a, b in zip(x, k2)], f, P, gs)
        k4 = rhs([a + dt * b for a, b in zip(x, k3)], f, P, gs)
        d6 = dt / 6.0
        return [a + d6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]

    def _advance(self, x: list, g_old, ta, tb, f):
        """One substep [ta, tb] from x (a list; guard g_old there), with event location; returns (x, g)."""
        dt = tb - ta
        x_new = self._rk4(x, dt, f)
        if not all(map(math.isfinite, x_new)):
            self._fall(np.array(x), "non-finite state")
            return x, g_old
        guard, terms = self._guard_of, self._terms
        g_new = guard(terms(x_new))
        tol = GUARD_TOL
        if g_old > tol and g_new <= tol:
            def g_of(s):
                return guard(terms(self._rk4(x, s, f)))

            # a substep that ends on the guard (within GUARD_TOL) has its event at its end: a
            # master stepping exactly to a reported impact instant must see the impact applied
            s = dt if g_new >= 0.0 else brentq(g_of, 0.0, dt, xtol=1e-13, maxiter=200)
            x_ev = np.array(self._rk4(x, s, f))
            if self.is_impact(x_ev):
                t_ev = ta + s
                x_plus = self._apply_impact(x_ev, t_ev)
                if self._check_fall(x_plus):
                    return x_plus.tolist(), 0.0
                x_plus = x_plus.tolist()
                if s < dt:
                    return self._advance(x_plus, guard(terms(x_plus)), t_ev, tb, f)
                return x_plus, guard(terms(x_plus))
        self._check_fall(x_new)
        return x_new, g_new

    def _apply_impact(self, x_ev: np.ndarray, t_ev: float) -> np.ndarray:
        n = self.model.n
        sw = self.model.swing_foot(x_ev[:n])
        x_plus, res = self.reset_map(x_ev)
        self._foot = self._foot + sw
        self._count += 1
        self._last_impact = float(t_ev)
        self._stance = 3 - self._stance
        self._impulse = res.impulse.copy()
        if not res.in_friction_cone:
            self._friction_violation = True
        return x_plus

    def _fall(self, x: np.ndarray, reason: str) -> None:
        self._fallen = True
        self.fall_reason = reason
        self._x = x.copy()

    def _check_fall(self, x) -> bool:
        """Set fallen (keeping x) if x is non-finite, the hip is too low or a body point is under ground.
        x: an array or a list of floats (the substeps' form)."""
        if self._fallen:
            return True
        model = self.model
        xl = x.tolist() if isinstance(x, np.ndarray) else x
        if not all(map(math.isfinite, xl)):
            self._fall(self._x, "non-finite state")
            return True
        pts = self._terms(xl)   # points from index 2n + 1 on: (x0, y0, x1, y1, ...)
        tn = model.slope_tan
        fh = self.params.fall_height
        hip_h = self._hip_height(pts)
        if hip_h < fh:
            self._fall(np.array(xl), f"hip height {hip_h:.9g} m below fall_height = {fh:.9g} m (by {fh - hip_h:.3g} m)")
            return True
        heights = [pts[k + 1] + pts[k] * tn for k in self._i_body]
        if heights and min(heights) < 0.0:
            k = heights.index(min(heights))
            name = model.point_names[model.body_points[k]]
            self._fall(np.array(xl), f"{name} below the ground ({heights[k]:.4g} m)")
            return True
        return False

    def _update_outputs(self) -> None:
        model = self.model
        n = model.n
        xl = self._x.tolist()
        pts = self._terms(xl)   # (qdot, grad_qH, V, points)
        q, p, qdot = np.array(xl[:n]), np.array(xl[n:]), np.array(pts[:n])
        i = self._i_hip
        k = self.kappa
        d_model = np.array([k * g for g in pts[n:2 * n]]) if k != 0.0 else np.zeros(n)
        H = 0.5 * sum(map(_mul, xl[n:], pts[:n])) + pts[2 * n]
        fx, fy = self._foot.tolist()
        self.outputs = {
            "q": q, "qdot": qdot, "p": p, "H": H, "guard": self._guard_of(pts),
            "impact_count": int(self._count), "last_impact_time": float(self._last_impact),
            "stance_leg": int(self._stance), "hip_x": fx + pts[i],
            "hip_y": fy + pts[i + 1], "foot_x": fx,
            "foot_y": fy, "fallen": bool(self._fallen), "d_model": d_model,
            "impulse_n": float(self._impulse[1]), "impulse_t": float(self._impulse[0]),
            "friction_violation": bool(self._friction_violation),
        }
