"""RABBIT gait: virtual constraints on a phase variable and their hybrid zero dynamics.

A point-foot robot with an unactuated torso cannot follow a gait indexed by time alone (docs/rabbit_gait.md,
"RABBIT gait"; docs/equations.md §1b, §6). The desired actuated joint angles are functions of a phase
variable measured from the state (Westervelt et al. 2007, ch. 5-6):

    theta = c . q + c0              (the robot's ``phase(q)``; RABBIT: pi - q1 - q31 - q41/2, the
                                     hip-to-toe angle of the stance leg)
    s     = (theta - theta_plus) / (theta_minus - theta_plus)           normalised phase, 0 -> 1
    h_d(theta) = sum_k alpha_k C(M, k) s^k (1 - s)^(M - k)              degree M = 5 Bezier, alpha_k in R^4
    q_d    = h_d(theta)
    qdot_d = (d h_d / d theta) theta_dot,   theta_dot = c . qdot                     (outer loop input)

On the constraint surface S q = h_d(theta) the full configuration is q = Phi(theta), obtained from
[S; c] q = [h_d(theta); theta - c0]; Phi' and Phi'' follow by differentiating the same linear system.

Hybrid zero dynamics (exact for RABBIT: M does not depend on the absolute torso angle q_u and the
torso row of B is zero). With sigma = p_u (the momentum conjugate to the absolute coordinate, the
angular momentum about the stance toe) and I(theta) = M_u(Phi) Phi' (so sigma = I theta_dot):

    d(sigma^2/2)/d theta = -G_u(Phi(theta)) I(theta)
    zeta(theta) = zeta_plus - V_zero(theta),   V_zero(theta) = int_{theta+}^{theta} G_u I dtheta'
    impact: sigma_plus = delta sigma_minus,     delta = p_u^+ / sigma^-  (linear in the velocity)
    step-to-step map on zeta_minus = sigma_minus^2 / 2:
        zeta_minus' = delta^2 zeta_minus - V_zero(theta_minus)
    fixed point zeta* = -V_zero(theta_minus) / (1 - delta^2), eigenvalue delta^2 (needs |delta| < 1,
    V_zero(theta_minus) < 0, and zeta_plus - max V_zero > 0 so that theta_dot never vanishes).

Impact invariance is built into the coefficients: given alpha_2..alpha_5, the pre-impact
configuration is q^- = Phi(theta^-) with S q^- = alpha_5 and the torso angle that puts the swing toe on
the ground; q^+ = Delta_n q^- gives alpha_0 = S q^+, and the post-impact velocity direction
qdot^+ = Delta_s(q^-) Phi'(theta^-) gives alpha_1 = alpha_0 + (theta^- - theta^+)/M S qdot^+ / (c qdot^+).

Torque on the gait (B u = M qddot + C(q, qdot) qdot + G, the unactuated row fixing theta_ddot) and
the stance-toe reaction (total mass times centre-of-mass acceleration plus weight) are computed by
:class:`HybridZeroDynamics` for the optimisation script and the tests.

``RabbitGait`` is a sampled block (docs/architecture.md): ``step(t, h, inputs)`` computes q_d, qdot_d,
theta and s_phase at t from q, qdot at t. It has no memory of its own apart from counting impacts.
Departure from the paper (§6, "RABBIT"): the paper's 2 s kinematic step is replaced by the optimised
phase-based gait of ``data/rabbit_gait.json`` (period about 0.7 s); see docs/rabbit_gait.md.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib.resources import files
from operator import mul as _mul
from typing import Any

import numpy as np

from ..core import Port, check_step, check_vector, to_jsonable
from ..errors import InputError, ParameterError, StateError

DEGREE = 5
DEFAULT_GAIT_FILE = "rabbit_gait.json"


# ----------------------------------------------------------------------------------- Bezier polynomials
def _binomials(degree: int) -> np.ndarray:
    return np.array([math.comb(degree, k) for k in range(degree + 1)], dtype=float)


def bezier(alpha: np.ndarray, s: float | np.ndarray, derivative: int = 0) -> np.ndarray:
    """Bezier polynomial b(s) = sum_k alpha_k C(M,k) s^k (1-s)^(M-k) or its 1st/2nd s-derivative.

    alpha: (M+1, k) coefficients. s: scalar or (N,) array. Returns (k,) for a scalar s, else (N, k).
    Derivatives use the difference coefficients: b' = M sum (alpha_{k+1} - alpha_k) B_{k,M-1},
    b'' = M (M-1) sum (alpha_{k+2} - 2 alpha_{k+1} + alpha_k) B_{k,M-2}.
    """
    a = np.asarray(alpha, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    deg = a.shape[0] - 1
    factor = 1.0
    for _ in range(derivative):
        a = np.diff(a, axis=0)
        factor *= deg
        deg -= 1
    scalar = np.ndim(s) == 0
    ss = np.atleast_1d(np.asarray(s, dtype=float))
    k = np.arange(deg + 1)
    basis = _binomials(deg)[None, :] * ss[:, None] ** k[None, :] * (1.0 - ss[:, None]) ** (deg - k)[None, :]
    out = factor * basis @ a
    return out[0] if scalar else out


# ---------------------------------------------------------------------------------------- gait data
@dataclass(frozen=True)
class RabbitGaitData:
    """An optimised RABBIT gait as stored in ``data/rabbit_gait.json``.

    alpha: (6, 4) Bezier coefficients of the actuated joints (rad), rows alpha_0..alpha_5.
    theta_plus, theta_minus: phase at the start / end of a step (rad).
    period (s), speed (m/s), step_length (m): of the fixed point.
    eigenvalue: step-to-step eigenvalue delta^2 of the hybrid zero dynamics (dimensionless).
    q_plus, qdot_plus (rad, rad/s): fixed point just after impact; q_minus, qdot_minus just before.
    info: everything else stored in the file (constraint residuals, optimiser record).
    """

    alpha: np.ndarray
    theta_plus: float
    theta_minus: float
    period: float
    speed: float
    step_length: float
    eigenvalue: float
    q_plus: np.ndarray
    qdot_plus: np.ndarray
    q_minus: np.ndarray
    qdot_minus: np.ndarray
    info: dict

    @classmethod
    def from_dict(cls, d: dict) -> "RabbitGaitData":
        try:
            fp = d["fixed_point"]
            alpha = np.asarray(d["alpha"], dtype=float)
            data = cls(alpha=alpha, theta_plus=float(d["theta_plus"]), theta_minus=float(d["theta_minus"]),
                       period=float(d["period"]), speed=float(d["speed"]), step_length=float(d["step_length"]),
                       eigenvalue=float(d["eigenvalue"]),
                       q_plus=np.asarray(fp["q_plus"], dtype=float), qdot_plus=np.asarray(fp["qdot_plus"], dtype=float),
                       q_minus=np.asarray(fp["q_minus"], dtype=float),
                       qdot_minus=np.asarray(fp["qdot_minus"], dtype=float), info=dict(d))
        except KeyError as exc:
            raise ParameterError(f"gait data: missing key {exc}") from None
        if alpha.shape != (DEGREE + 1, 4):
            raise ParameterError(f"gait data: alpha has shape {alpha.shape}, expected {(DEGREE + 1, 4)}")
        if not data.theta_minus != data.theta_plus:
            raise ParameterError(f"gait data: theta_plus = theta_minus = {data.theta_plus}")
        return data


def load_rabbit_gait(path: str | None = None) -> RabbitGaitData:
    """Load a gait file; ``None`` or "" loads the packaged ``data/rabbit_gait.json``."""
    if path:
        try:
            with open(path, encoding="utf-8") as fh:
                d = json.load(fh)
        except OSError as exc:
            raise ParameterError(f"gait_file = {path!r} cannot be read: {exc}") from None
    else:
        d = json.loads((files(__package__) / "data" / DEFAULT_GAIT_FILE).read_text("utf-8"))
    return RabbitGaitData.from_dict(d)


# ------------------------------------------------------------------------------- virtual constraints
def phase_coefficients(model) -> tuple[np.ndarray, float]:
    """theta = c . q + c0 from the robot's ``phase(q)`` (checked to be linear)."""
    n = model.n
    c0 = float(model.phase(np.zeros(n)))
    c = np.array([float(model.phase(e)) - c0 for e in np.eye(n)])
    q_test = np.linspace(0.3, -0.7, n)
    if abs(float(model.phase(q_test)) - (c @ q_test + c0)) > 1e-9:
        raise ParameterError(f"robot {model.name!r}: phase(q) is not linear in q")
    return c, c0


class VirtualConstraints:
    """h_d(theta) as a Bezier polynomial in s, and the constraint surface q = Phi(theta).

    alpha: (M+1, m) coefficients; theta_plus, theta_minus (rad); model: a RobotModel (phase, controlled).
    """

    def __init__(self, alpha, theta_plus: float, theta_minus: float, model):
        self.alpha = np.asarray(alpha, dtype=float)
        self.theta_plus = float(theta_plus)
        self.theta_minus = float(theta_minus)
        self.dtheta = self.theta_minus - self.theta_plus
        if self.dtheta == 0.0:
            raise ParameterError(f"theta_minus = theta_plus = {theta_plus}")
        self.model = model
        self.c, self.c0 = phase_coefficients(model)
        n = model.n
        self.controlled = np.asarray(model.controlled, dtype=int)
        self.H0 = np.eye(n)[self.controlled]
        self.Hq = np.vstack([self.H0, self.c])
        if abs(np.linalg.det(self.Hq)) < 1e-9:
            raise ParameterError("phase variable and controlled joints do not form coordinates")
        self.Hq_inv = np.linalg.inv(self.Hq)

    def s(self, theta):
        return (np.asarray(theta, dtype=float) - self.theta_plus) / self.dtheta

    def h(self, theta):
        return bezier(self.alpha, self.s(theta))

    def dh(self, theta):
        """d h_d / d theta."""
        return bezier(self.alpha, self.s(theta), 1) / self.dtheta

    def d2h(self, theta):
        return bezier(self.alpha, self.s(theta), 2) / self.dtheta ** 2

    def phi(self, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Phi(theta), Phi'(theta), Phi''(theta): full q on the constraint surface (arrays (N, n))."""
        th = np.atleast_1d(np.asarray(theta, dtype=float))
        one = np.ones((th.size, 1))
        q = np.hstack([self.h(th), (th - self.c0)[:, None]]) @ self.Hq_inv.T
        dq = np.hstack([self.dh(th), one]) @ self.Hq_inv.T
        d2q = np.hstack([self.d2h(th), 0 * one]) @ self.Hq_inv.T
        return q, dq, d2q


# ------------------------------------------------------------------------------ hybrid zero dynamics
def coriolis(model, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """C(q, qdot) qdot = sum_k qdot_k dM_k qdot - 1/2 [qdot' dM_i qdot]_i."""
    dM = np.asarray(model.dM(q))
    mdot = np.tensordot(qdot, dM, axes=(0, 0))
    return mdot @ qdot - 0.5 * np.einsum("j,ijk,k->i", qdot, dM, qdot)


def centre_of_mass(model):
    """(com(q) -> (2,) in m, total mass in kg) from the model's link COMs and masses.

    Link masses are the parameter names of the robot description (RABBIT: m_torso, m_femur, m_tibia).
    """
    links = model.description.links
    try:
        masses = np.array([float(getattr(model.params, link.mass)) for link in links])
    except (AttributeError, TypeError):
        raise ParameterError(f"robot {model.name!r}: link masses are not plain parameter names") from None
    total = float(masses.sum())

    def com(q):
        return masses @ np.asarray(model.coms(q), dtype=float) / total

    return com, total


class HybridZeroDynamics:
    """Zero dynamics, impact map and step-to-step fixed point of a set of virtual constraints.

    ``evaluate(n_grid)`` returns a dict with the fixed point, eigenvalue, period, speed, torques,
    ground reaction, swing-toe trajectory, all on a grid of n_grid points of s in [0, 1].
    ``com(q)`` (m) and ``total_mass`` (kg), needed for the stance-toe reaction, default to
    :func:`centre_of_mass` of the model.
    """

    def __init__(self, vc: VirtualConstraints, com=None, total_mass: float | None = None):
        self.vc = vc
        self.model = vc.model
        n = self.model.n
        unact = [i for i in range(n) if i not in set(vc.controlled.tolist())]
        if len(unact) != 1:
            raise ParameterError(f"zero dynamics need exactly one unactuated coordinate, got {unact}")
        self.u_idx = unact[0]
        if com is None or total_mass is None:
            com, total_mass = centre_of_mass(self.model)
        self.com, self.total_mass = com, total_mass
        self.B = np.asarray(self.model.B, dtype=float)

    def evaluate(self, n_grid: int = 61, detail: bool = True, robust: bool = False) -> dict[str, Any]:
        """Fixed point and gait quantities on n_grid points of s in [0, 1].

        robust=True (for the optimiser): where no fixed point exists, the energy zeta is floored so
        that every quantity stays finite; ``exists`` then reports False.
        """
        vc, model, iu = self.vc, self.model, self.u_idx
        s = np.linspace(0.0, 1.0, n_grid)
        th = vc.theta_plus + s * vc.dtheta
        Q, DQ, D2Q = vc.phi(th)
        Mu = np.array([np.asarray(model.M(q))[iu] for q in Q])
        Gu = np.array([np.asarray(model.G(q))[iu] for q in Q])
        I = np.einsum("ij,ij->i", Mu, DQ)
        integrand = Gu * I
        Vz = np.concatenate([[0.0], np.cumsum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(th))])
        # impact of the unit-speed pre-impact velocity along the gait (the map is linear in velocity)
        q_minus, dq_minus = Q[-1], DQ[-1]
        imp1 = model.impact(q_minus, dq_minus)
        qp = np.asarray(imp1.q_plus, dtype=float)
        qdp1 = np.asarray(imp1.qdot_plus, dtype=float)
        sigma_plus_1 = float((np.asarray(model.M(qp)) @ qdp1)[iu])
        delta = sigma_plus_1 / I[-1]
        lam = delta ** 2
        out: dict[str, Any] = {"s": s, "theta": th, "I": I, "V_zero": Vz, "delta": delta, "eigenvalue": lam,
                               "q_minus": q_minus, "q_plus": qp}
        if lam < 1.0 and Vz[-1] < 0.0:
            zeta_minus = -Vz[-1] / (1.0 - lam)
        elif robust:
            zeta_minus = max(-Vz[-1], 1e-3) / max(1.0 - lam, 1e-2)
        else:
            zeta_minus = float("nan")
        zeta_plus = lam * zeta_minus
        zeta = zeta_plus - Vz
        exists = bool(lam < 1.0 and Vz[-1] < 0.0 and zeta.min() > 0.0)
        out.update(zeta_minus=zeta_minus, zeta_plus=zeta_plus, zeta=zeta, exists=exists)
        out["zeta_margin"] = float(zeta.min() / zeta_plus) if zeta_plus > 0 else -1.0
        if not exists and not robust:
            return out
        zeta_used = np.maximum(zeta, 1e-3 * max(zeta_plus, 1e-3))
        sigma_sign = np.sign(I[-1] * vc.dtheta)  # theta runs from theta+ to theta-
        sigma = sigma_sign * np.sqrt(2.0 * zeta_used)
        thd = sigma / I
        out["sigma"] = sigma
        out["theta_dot"] = thd
        dt = np.diff(th) * 0.5 * (1.0 / thd[1:] + 1.0 / thd[:-1])
        period = float(np.sum(dt))
        out["period"] = period
        out["t"] = np.concatenate([[0.0], np.cumsum(dt)])
        qdot_minus = dq_minus * thd[-1]
        imp = model.impact(q_minus, qdot_minus)
        out.update(qdot_minus=qdot_minus, qdot_plus=np.asarray(imp.qdot_plus, dtype=float),
                   impulse=np.asarray(imp.impulse, dtype=float), in_friction_cone=bool(imp.in_friction_cone))
        step = np.asarray(model.swing_foot(q_minus), dtype=float)
        out["step_length"] = float(step[0])
        out["speed"] = float(step[0] / period)
        if not detail:
            return out
        # torques: B u = M qddot + C qdot + G, with theta_ddot from the unactuated row
        U, TD, FOOT, FOOTV = [], [], [], []
        for q, dq, d2q, w in zip(Q, DQ, D2Q, thd):
            Mq = np.asarray(model.M(q))
            cq = coriolis(model, q, dq)  # quadratic in velocity: C(q, dq w) dq w = w^2 cq
            Gq = np.asarray(model.G(q))
            thdd = -(Mq[iu] @ d2q * w * w + cq[iu] * w * w + Gq[iu]) / (Mq[iu] @ dq)
            qdd = d2q * w * w + dq * thdd
            u = np.linalg.lstsq(self.B, Mq @ qdd + cq * w * w + Gq, rcond=None)[0]
            U.append(u)
            TD.append(thdd)
            FOOT.append(np.asarray(model.swing_foot(q), dtype=float))
            FOOTV.append(np.asarray(model.swing_foot_jacobian(q), dtype=float) @ dq * w)
        U = np.array(U)
        out.update(u=U, theta_ddot=np.array(TD), swing_foot=np.array(FOOT), swing_foot_velocity=np.array(FOOTV))
        u2 = np.sum(U ** 2, axis=1)
        out["cost"] = float(np.sum(np.diff(out["t"]) * 0.5 * (u2[1:] + u2[:-1])))
        # velocity of the new swing toe (the old stance toe) just after impact: must lift off
        out["liftoff_velocity"] = np.asarray(model.swing_foot_jacobian(qp), dtype=float) @ out["qdot_plus"]
        if True:
            C = np.array([np.asarray(self.com(q), dtype=float) for q in Q])
            out["com"] = C
            out["grf"] = self._reaction(C, th, thd, out["theta_ddot"])
        return out

    def _reaction(self, C, th, thd, thdd) -> np.ndarray:
        """Stance-toe reaction (N): m_total (com_ddot + g e_y), com_ddot = C'' theta_dot^2 + C' theta_ddot.

        C' and C'' (per rad) by second-order finite differences on the uniform theta grid.
        """
        g = float(getattr(self.model.params, "g", 9.81))
        d1 = np.gradient(C, th, axis=0, edge_order=2)
        d2 = np.gradient(d1, th, axis=0, edge_order=2)
        acc = d2 * (thd ** 2)[:, None] + d1 * thdd[:, None]
        return float(self.total_mass) * (acc + np.array([0.0, g]))


# ------------------------------------------------------------------------------------- the gait block
@dataclass(frozen=True)
class RabbitGaitParams:
    """Parameters of the RABBIT gait block.

    gait_file: path of a gait JSON file; "" = the packaged optimised gait (data/rabbit_gait.json).
    s_margin: how far (dimensionless, in s) beyond [0, 1] the Bezier polynomials are extrapolated
        before h_d is held at the value at s = -s_margin or 1 + s_margin (qdot_d = 0 there).
    robot_params: overrides of the RABBIT parameters (name -> value) for the model whose phase(q)
        the block evaluates (the phase only depends on the coordinates, not on these values).
    """

    gait_file: str = ""
    s_margin: float = 0.1
    robot_params: Any = ()

    def __post_init__(self):
        from ..control.fsmc import _robot_params_tuple
        object.__setattr__(self, "robot_params", _robot_params_tuple(self.robot_params))


def _bernstein(s: float, binom: list) -> list:
    """The Bernstein basis C(deg, k) s^k (1 - s)^(deg - k), k = 0..deg, of ``bezier`` at one float s
    (binom: the binomial coefficients C(deg, k) as floats)."""
    deg = len(binom) - 1
    t = 1.0 - s
    sp, tp = [1.0], [1.0]
    for _ in range(deg):
        sp.append(sp[-1] * s)
        tp.append(tp[-1] * t)
    return [binom[k] * sp[k] * tp[deg - k] for k in range(deg + 1)]


class RabbitGait:
    """Sampled block: q_d = h_d(theta(q)), qdot_d = h_d'(theta) theta_dot (see module docstring)."""

    feedthrough = {"q_d": ("q",), "qdot_d": ("q", "qdot"), "theta": ("q",), "s_phase": ("q",),
                   "segment": ("impact_count",), "t_sample": ()}

    def __init__(self, params: RabbitGaitParams | None = None, model=None, gait: RabbitGaitData | None = None,
                 **overrides):
        base = params if params is not None else RabbitGaitParams()
        try:
            self.params = RabbitGaitParams(**{**base.__dict__, **overrides})
        except TypeError as exc:
            raise ParameterError(f"RabbitGait: {exc}") from None
        if not (math.isfinite(self.params.s_margin) and 0.0 <= self.params.s_margin <= 0.5):
            raise ParameterError(f"s_margin = {self.params.s_margin!r} is outside [0, 0.5]")
        if model is None:
            from ..robots import rabbit
            model = rabbit(**dict(self.params.robot_params))
        self.model = model
        self.gait = gait if gait is not None else load_rabbit_gait(self.params.gait_file or None)
        self.vc = VirtualConstraints(self.gait.alpha, self.gait.theta_plus, self.gait.theta_minus, model)
        self.n = model.n
        self.m = len(self.vc.controlled)
        # run-time form of vc.h / vc.dh (plain floats): Bezier coefficients per channel
        alpha = np.asarray(self.vc.alpha, dtype=float)
        deg = alpha.shape[0] - 1
        self._h_cols = alpha.T.tolist()
        self._dh_cols = (deg * np.diff(alpha, axis=0)).T.tolist()
        self._c = [float(v) for v in self.vc.c]
        self._binom = (_binomials(deg).tolist(), _binomials(deg - 1).tolist())
        self.reset()

    def input_ports(self) -> list[Port]:
        return [Port("impact_count", 0, "Integer", "", "number of impacts so far (plant)"),
                Port("last_impact_time", 0, "Real", "s", "time of the last impact (plant)"),
                Port("q", self.n, "Real", "rad", "joint coordinates (q31, q32, q41, q42, q1)"),
                Port("qdot", self.n, "Real", "rad/s", "joint velocities")]

    def output_ports(self) -> list[Port]:
        return [Port("q_d", self.m, "Real", "rad", "desired actuated joint angles h_d(theta)"),
                Port("qdot_d", self.m, "Real", "rad/s", "desired actuated joint velocities h_d'(theta) theta_dot"),
                Port("theta", 0, "Real", "rad", "phase variable (stance hip-to-toe angle)"),
                Port("s_phase", 0, "Real", "", "normalised phase, clipped to [0, 1]"),
                Port("segment", 0, "Integer", "", "stamp: the impact count these outputs were computed for"),
                Port("t_sample", 0, "Real", "s", "stamp: the time these outputs were computed for")]

    def reset(self) -> None:
        self._impact_count = 0
        q0 = self.gait.q_plus
        self.outputs = self._evaluate(q0, self.gait.qdot_plus)
        self.outputs.update(segment=0, t_sample=0.0)

    def _evaluate(self, q: np.ndarray, qdot: np.ndarray) -> dict:
        """h_d(theta) and h_d'(theta) theta_dot of ``vc`` (its Bezier polynomials evaluated on plain
        floats: the same basis, summed per channel)."""
        vc = self.vc
        theta = sum(map(_mul, self._c, np.asarray(q, dtype=float).tolist())) + vc.c0
        theta_dot = sum(map(_mul, self._c, np.asarray(qdot, dtype=float).tolist()))
        s = (theta - vc.theta_plus) / vc.dtheta
        lo, hi = -self.params.s_margin, 1.0 + self.params.s_margin
        if lo <= s <= hi:
            b = _bernstein(s, self._binom[0])
            qd = [sum(map(_mul, b, col)) for col in self._h_cols]
            db = _bernstein(s, self._binom[1])
            qdot_d = [sum(map(_mul, db, col)) / vc.dtheta * theta_dot for col in self._dh_cols]
        else:
            th = vc.theta_plus + min(max(s, lo), hi) * vc.dtheta
            b = _bernstein((th - vc.theta_plus) / vc.dtheta, self._binom[0])
            qd = [sum(map(_mul, b, col)) for col in self._h_cols]
            qdot_d = [0.0] * self.m
        return {"q_d": np.array(qd), "qdot_d": np.array(qdot_d),
                "theta": theta, "s_phase": float(min(max(s, 0.0), 1.0))}

    def step(self, t: float, h: float, inputs: dict) -> dict:
        check_step(t, h)
        for key in ("q", "qdot"):
            if key not in inputs:
                raise InputError(f"RabbitGait.step: missing input {key!r}")
        q = check_vector("q", inputs["q"], self.n)
        qdot = check_vector("qdot", inputs["qdot"], self.n)
        count = inputs.get("impact_count", self._impact_count)
        try:
            count = int(count)
        except (TypeError, ValueError):
            raise InputError(f"impact_count = {count!r} is not an integer") from None
        self._impact_count = count
        self.outputs = self._evaluate(q, qdot)
        self.outputs.update(segment=count, t_sample=float(t))   # stamps (see gait/two_link.py)
        return self.outputs

    def get_state(self) -> dict:
        return to_jsonable({"impact_count": self._impact_count, "outputs": self.outputs})

    def set_state(self, state: dict) -> None:
        try:
            self._impact_count = int(state["impact_count"])
            o = state["outputs"]
            self.outputs = {"q_d": np.asarray(o["q_d"], dtype=float), "qdot_d": np.asarray(o["qdot_d"], dtype=float),
                            "theta": float(o["theta"]), "s_phase": float(o["s_phase"]),
                            "segment": int(o.get("segment", 0)), "t_sample": float(o.get("t_sample", 0.0))}
        except (KeyError, TypeError, ValueError) as exc:
            raise StateError(f"RabbitGait.set_state: bad state ({exc})") from None


# ------------------------------------------------------------------- ideal output-zeroing controller
@dataclass(frozen=True)
class OutputZeroingParams:
    """Computed-torque (input-output linearising) controller on y = q_a - h_d(theta).

    omega: natural frequency of the output error dynamics (rad/s); Kp = omega^2, Kd = 2 zeta omega.
    damping: damping ratio zeta of the output error dynamics (1).
    """

    omega: float = 20.0
    damping: float = 1.0


class OutputZeroingController:
    """Ideal controller enforcing the virtual constraints (a sampled block: q, qdot -> tau).

        y = S q - h_d(theta),  ydot = J_y qdot,  J_y = S - h_d'(theta) c
        yddot = J_y qddot - h_d''(theta) theta_dot^2,  qddot = M^-1 (B u - C qdot - G)
        u = (J_y M^-1 B)^-1 [ -Kp y - Kd ydot + h_d'' theta_dot^2 + J_y M^-1 (C qdot + G) ]

    It uses the nominal model; it is the yardstick that shows the gait itself is stable, not one of
    the paper's controllers. Outside s in [-s_margin, 1 + s_margin] the polynomials are held.
    """

    feedthrough = {"tau": ("q", "qdot")}

    def __init__(self, vc: VirtualConstraints, params: OutputZeroingParams | None = None, s_margin: float = 0.1,
                 **overrides):
        base = params if params is not None else OutputZeroingParams()
        try:
            self.params = OutputZeroingParams(**{**base.__dict__, **overrides})
        except TypeError as exc:
            raise ParameterError(f"OutputZeroingController: {exc}") from None
        w = self.params.omega
        if not (math.isfinite(w) and w > 0):
            raise ParameterError(f"omega = {w!r} must be > 0")
        if not (math.isfinite(self.params.damping) and self.params.damping > 0):
            raise ParameterError(f"damping = {self.params.damping!r} must be > 0")
        self.kp = w * w
        self.kd = 2.0 * self.params.damping * w
        self.vc = vc
        self.model = vc.model
        self.s_margin = float(s_margin)
        self.B = np.asarray(self.model.B, dtype=float)
        self.outputs = {"tau": np.zeros(self.B.shape[1])}

    def input_ports(self) -> list[Port]:
        n = self.model.n
        return [Port("q", n, "Real", "rad", "joint coordinates"), Port("qdot", n, "Real", "rad/s", "joint velocities")]

    def output_ports(self) -> list[Port]:
        return [Port("tau", self.B.shape[1], "Real", "N.m", "actuator torques")]

    def reset(self) -> None:
        self.outputs = {"tau": np.zeros(self.B.shape[1])}

    def torque(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        vc, model = self.vc, self.model
        theta = float(vc.c @ q + vc.c0)
        thd = float(vc.c @ qdot)
        s = (theta - vc.theta_plus) / vc.dtheta
        s_c = min(max(s, -self.s_margin), 1.0 + self.s_margin)
        th = vc.theta_plus + s_c * vc.dtheta
        inside = s_c == s
        hd = vc.h(th)
        dh = vc.dh(th) if inside else np.zeros_like(hd)
        d2h = vc.d2h(th) if inside else np.zeros_like(hd)
        Jy = vc.H0 - np.outer(dh, vc.c)
        y = vc.H0 @ q - hd
        yd = Jy @ qdot
        Mq = np.asarray(model.M(q))
        bias = coriolis(model, q, qdot) + np.asarray(model.G(q))
        Minv_B = np.linalg.solve(Mq, self.B)
        Minv_bias = np.linalg.solve(Mq, bias)
        A = Jy @ Minv_B
        rhs = -self.kp * y - self.kd * yd + d2h * thd * thd + Jy @ Minv_bias
        return np.linalg.solve(A, rhs)

    def step(self, t: float, h: float, inputs: dict) -> dict:
        check_step(t, h)
        n = self.model.n
        q = check_vector("q", inputs["q"], n)
        qdot = check_vector("qdot", inputs["qdot"], n)
        self.outputs = {"tau": self.torque(q, qdot)}
        return self.outputs

    def get_state(self) -> dict:
        return to_jsonable(self.outputs)

    def set_state(self, state: dict) -> None:
        try:
            self.outputs = {"tau": np.asarray(state["tau"], dtype=float)}
        except (KeyError, TypeError, ValueError) as exc:
            raise StateError(f"OutputZeroingController.set_state: bad state ({exc})") from None


# ---------------------------------------------------------------------- closed-loop check with the plant
def simulate_ideal_walk(gait: RabbitGaitData | None = None, model=None, *, t_stop: float = 10.0, h: float = 1e-3,
                        speed_scale: float = 1.0, omega: float = 20.0, kappa: float = 0.0) -> dict[str, Any]:
    """Walk the full hybrid plant (HybridPlant) under :class:`OutputZeroingController`.

    Starts at the gait's post-impact fixed point with the velocity scaled by ``speed_scale``.
    Communication points t_k = k h. Returns the impact times, the friction ratios |impulse_t|/impulse_n,
    the peak |tau|, ``zeta_mid`` = sigma^2/2 (sigma = p_u, stance-toe angular momentum) where each step
    crosses s = 0.5 (linear interpolation between samples: the Poincare section), and ``fallen``.
    """
    from ..plant import HybridPlant

    if model is None:
        from ..robots import rabbit
        model = rabbit()
    gait = gait if gait is not None else load_rabbit_gait()
    vc = VirtualConstraints(gait.alpha, gait.theta_plus, gait.theta_minus, model)
    iu = [i for i in range(model.n) if i not in set(vc.controlled.tolist())][0]
    ctl = OutputZeroingController(vc, omega=omega)
    plant = HybridPlant(model, kappa=kappa, q0=gait.q_plus, qdot0=gait.qdot_plus * speed_scale)
    out = plant.outputs
    count = 0
    impacts, ratios, zeta_mid = [], [], []
    s_prev, z_prev = None, None
    tau_max = 0.0
    n_steps = int(round(t_stop / h))
    for k in range(n_steps):
        t = k * h
        tau = ctl.step(t, h, out)["tau"]
        tau_max = max(tau_max, float(np.abs(tau).max()))
        out = plant.step(t, h, {"tau": tau, "d_ext": np.zeros(model.n)})
        if out["fallen"]:
            break
        if out["impact_count"] != count:
            count = int(out["impact_count"])
            impacts.append(float(out["last_impact_time"]))
            ratios.append(abs(float(out["impulse_t"])) / float(out["impulse_n"]))
            s_prev = None
            continue
        s = float(vc.s(vc.c @ out["q"] + vc.c0))
        z = 0.5 * float(out["p"][iu]) ** 2
        if s_prev is not None and s_prev < 0.5 <= s:
            w = (0.5 - s_prev) / (s - s_prev)
            zeta_mid.append(z_prev + w * (z - z_prev))
        s_prev, z_prev = s, z
    return {"impact_times": np.array(impacts), "friction_ratio": np.array(ratios), "tau_max": tau_max,
            "zeta_mid": np.array(zeta_mid), "fallen": bool(out["fallen"]), "fall_reason": plant.fall_reason,
            "t_end": (k + 1) * h}


def poincare_eigenvalue(zeta_mid: np.ndarray, skip: int = 1) -> float:
    """Dominant eigenvalue of the step-to-step map from a converging sequence of section values.

    With x_k -> x*, the differences D_k = x_{k+1} - x_k obey D_{k+1} = lambda D_k; lambda is the
    least-squares ratio over the sequence after ``skip`` steps (no need to know x*).
    """
    d = np.diff(np.asarray(zeta_mid, dtype=float)[skip:])
    if d.size < 3:
        raise ParameterError(f"poincare_eigenvalue: need >= 4 section values after skip, got {d.size + 1}")
    return float(d[:-1] @ d[1:] / (d[:-1] @ d[:-1]))
