"""The ideal output-zeroing controller of the RABBIT gait (computed torque on the virtual constraints).

Not one of the paper's controllers: the yardstick that shows the gait itself is stable
(docs/rabbit_gait.md; ``fobiped_fmu.design.hzd.simulate_ideal_walk`` walks the hybrid plant with it).
The virtual constraints are ``fobiped_fmu.blocks.gait.rabbit.VirtualConstraints``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fobiped_fmu.blocks.core import Port, check_step, check_vector, to_jsonable
from fobiped_fmu.errors import ParameterError, StateError

if TYPE_CHECKING:
    from fobiped_fmu.blocks.gait.rabbit import VirtualConstraints


def coriolis(model, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """C(q, qdot) qdot = sum_k qdot_k dM_k qdot - 1/2 [qdot' dM_i qdot]_i."""
    dM = np.asarray(model.dM(q))
    mdot = np.tensordot(qdot, dM, axes=(0, 0))
    return mdot @ qdot - 0.5 * np.einsum("j,ijk,k->i", qdot, dM, qdot)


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


__all__ = ["OutputZeroingController", "OutputZeroingParams", "coriolis"]
