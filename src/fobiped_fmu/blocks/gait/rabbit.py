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

The hybrid zero dynamics above, the torque on the gait and the stance-toe reaction are computed by
the design tools of ``fobiped_fmu.design.hzd`` (:class:`~fobiped_fmu.design.hzd.HybridZeroDynamics`, the
ideal walk), for the optimisation script and the tests; the ideal output-zeroing controller is
``fobiped_fmu.design.output_zeroing``. This module is the runtime gait: the Bezier polynomials, the
gait data, the virtual constraints and the block.

``RabbitGait`` is a sampled block (docs/architecture.md): ``step(t, h, inputs)`` computes q_d, qdot_d,
theta and s_phase at t from q, qdot at t. It has no memory of its own apart from counting impacts.
Departure from the paper (§6, "RABBIT"): the paper's 2 s kinematic step is replaced by the optimised
phase-based gait of ``data/rabbit_gait.json`` (period about 0.7 s); see docs/rabbit_gait.md.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib.resources import files
from operator import mul as _mul
from typing import Any

import numpy as np

from fobiped_fmu.blocks.core import Port, check_step, check_vector, to_jsonable
from fobiped_fmu.blocks.core import ANGLE, COUNT, TIME, VELOCITY, Range, check_ranges
from fobiped_fmu.errors import InputError, ParameterError, StateError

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
        import os
        import stat
        if not isinstance(path, (str, os.PathLike)):   # (open(True) would wrap and close stdout)
            raise ParameterError(f"gait_file = {path!r} is not a path (a string)")
        try:
            st = os.stat(path)   # a regular file of a sane size: never a FIFO or a device that blocks
            if not stat.S_ISREG(st.st_mode) or st.st_size > 10 << 20:
                raise ParameterError(f"gait_file = {path!r}: not a regular file of at most 10 MB")
            with open(path, encoding="utf-8") as fh:
                d = json.load(fh)
        except (OSError, ValueError) as exc:   # (UnicodeDecodeError, JSONDecodeError: ValueErrors)
            if isinstance(exc, ParameterError):
                raise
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


# ------------------------------------------------------------------------------------- the gait block
#: the packaged gait (data/rabbit_gait.json), read once: the defaults of the gait's numbers
PACKAGED = load_rabbit_gait()

#: the numbers of a gait the block runs on (RabbitGaitParams fields = RabbitGaitData attributes)
GAIT_FIELDS = ("alpha", "theta_plus", "theta_minus", "q_plus", "qdot_plus")


def _matrix(a) -> tuple:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(a, dtype=float).tolist())


def _vector(v) -> tuple:
    return tuple(float(x) for x in np.asarray(v, dtype=float).ravel().tolist())


def gait_numbers(gait: RabbitGaitData) -> dict[str, Any]:
    """``{field: value}`` of the gait's numbers (:data:`GAIT_FIELDS`) as RabbitGaitParams holds them."""
    return {"alpha": _matrix(gait.alpha), "theta_plus": float(gait.theta_plus),
            "theta_minus": float(gait.theta_minus), "q_plus": _vector(gait.q_plus),
            "qdot_plus": _vector(gait.qdot_plus)}


_DEFAULT = gait_numbers(PACKAGED)


@dataclass(frozen=True)
class RabbitGaitParams:
    """Parameters of the RABBIT gait block.

    gait_file: path of a gait JSON file, read here into the gait's numbers below (which it then
        replaces); "" = the numbers as given (default: the packaged optimised gait,
        data/rabbit_gait.json). Not an FMI parameter: the FMUs carry the numbers.
    s_margin: how far (dimensionless, in s) beyond [0, 1] the Bezier polynomials are extrapolated
        before h_d is held at the value at s = -s_margin or 1 + s_margin (qdot_d = 0 there).
    alpha: Bezier coefficients of the actuated joints (rad), 6 x 4, rows alpha_0..alpha_5.
    theta_plus: phase at the start of a step (rad).
    theta_minus: phase at the end of a step (rad).
    q_plus: fixed point just after the impact (rad), the state the outputs are evaluated at before the first step.
    qdot_plus: fixed point velocities just after the impact (rad/s).
    robot_params: overrides of the RABBIT parameters (name -> value) for the model whose phase(q)
        the block evaluates (the phase only depends on the coordinates, not on these values).
    """

    gait_file: str = field(default="", metadata={"fmi": False})
    s_margin: float = 0.1
    alpha: tuple = _DEFAULT["alpha"]
    theta_plus: float = _DEFAULT["theta_plus"]
    theta_minus: float = _DEFAULT["theta_minus"]
    q_plus: tuple = _DEFAULT["q_plus"]
    qdot_plus: tuple = _DEFAULT["qdot_plus"]
    robot_params: Any = ()

    RANGES = {"s_margin": Range(0.0, 0.5, why="an extrapolation margin of the phase s"),  # blocks.core.ranges_of
              "alpha": ANGLE, "theta_plus": ANGLE, "theta_minus": ANGLE, "q_plus": ANGLE, "qdot_plus": VELOCITY}

    def __post_init__(self):
        from fobiped_fmu.blocks.toolkit import robot_params_tuple
        object.__setattr__(self, "robot_params", robot_params_tuple(self.robot_params))
        if self.gait_file:
            for k, v in gait_numbers(load_rabbit_gait(self.gait_file)).items():
                object.__setattr__(self, k, v)
        shapes = {"alpha": (DEGREE + 1, 4), "q_plus": (5,), "qdot_plus": (5,)}
        for k, shape in shapes.items():
            try:
                arr = np.asarray(getattr(self, k), dtype=float)
            except (TypeError, ValueError):
                raise ParameterError(f"{k} = {getattr(self, k)!r} is not an array of numbers") from None
            if arr.shape != shape:
                raise ParameterError(f"{k} has shape {arr.shape}, expected {shape}")
            object.__setattr__(self, k, _matrix(arr) if arr.ndim == 2 else _vector(arr))
        for k in ("theta_plus", "theta_minus"):
            x = getattr(self, k)
            if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
                raise ParameterError(f"{k} = {x!r} is not a number")
            object.__setattr__(self, k, float(x))
        check_ranges(self)
        if not self.theta_minus != self.theta_plus:
            raise ParameterError(f"gait data: theta_plus = theta_minus = {self.theta_plus}")

    def gait(self) -> RabbitGaitData:
        """The gait these numbers are: the packaged one (with its period, speed, ...) when they are
        its numbers, else a RabbitGaitData whose other attributes are NaN."""
        numbers = {k: getattr(self, k) for k in GAIT_FIELDS}
        if numbers == _DEFAULT:
            return PACKAGED
        nan, nan5 = math.nan, np.full(5, math.nan)
        return RabbitGaitData(alpha=np.asarray(self.alpha, dtype=float), theta_plus=self.theta_plus,
                              theta_minus=self.theta_minus, period=nan, speed=nan, step_length=nan,
                              eigenvalue=nan, q_plus=np.asarray(self.q_plus, dtype=float),
                              qdot_plus=np.asarray(self.qdot_plus, dtype=float), q_minus=nan5,
                              qdot_minus=nan5.copy(), info={})


def resolve_gait_file(section: dict) -> dict:
    """A [gait] section (``{field: value}``) with ``gait_file`` replaced by the numbers it holds
    (the FMUs have no String parameter): ``{}`` changes for "" or no gait_file."""
    out = dict(section)
    path = out.pop("gait_file", "")
    if path:
        out.update(gait_numbers(load_rabbit_gait(path)))
    return out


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
            from fobiped_fmu.blocks.robots import rabbit
            model = rabbit(**dict(self.params.robot_params))
        self.model = model
        if gait is None:
            gait = load_rabbit_gait(self.params.gait_file) if self.params.gait_file else self.params.gait()
        self.gait = gait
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
        return [Port("impact_count", 0, "Integer", "", "number of impacts so far (plant)", range=COUNT),
                Port("last_impact_time", 0, "Real", "s", "time of the last impact (plant)", range=TIME),
                Port("q", self.n, "Real", "rad", "joint coordinates (q31, q32, q41, q42, q1)", range=ANGLE),
                Port("qdot", self.n, "Real", "rad/s", "joint velocities", range=VELOCITY)]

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
        self.outputs.update(segment=count, t_sample=float(t))   # stamps (see blocks/gait/two_link.py)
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
