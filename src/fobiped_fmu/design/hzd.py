"""Design tools of the RABBIT gait: hybrid zero dynamics, the ideal walk, the Poincare eigenvalue.

The equations are in the module docstring of ``fobiped_fmu.blocks.gait.rabbit`` (virtual constraints on the
phase variable, zero dynamics in the stance-toe angular momentum sigma, the step-to-step map) and in
docs/rabbit_gait.md. These tools are used offline, by ``scripts/optimize_rabbit_gait.py`` and the
tests; the runtime gait (``gait.rabbit.RabbitGait``) does not need them:

* :class:`HybridZeroDynamics`: fixed point, eigenvalue, period, speed, torques on the gait
  (B u = M qddot + C(q, qdot) qdot + G, the unactuated row fixing theta_ddot) and the stance-toe
  reaction (total mass times centre-of-mass acceleration plus weight) of a set of virtual constraints;
* :func:`simulate_ideal_walk`: the full hybrid plant under the ideal output-zeroing controller
  (``fobiped_fmu.design.output_zeroing``); :func:`poincare_eigenvalue` from its section values.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fobiped_fmu.design.output_zeroing import OutputZeroingController, coriolis
from fobiped_fmu.errors import ParameterError
from fobiped_fmu.blocks.plant import HybridPlant
from fobiped_fmu.blocks.robots import rabbit
from fobiped_fmu.blocks.gait.rabbit import RabbitGaitData, VirtualConstraints, load_rabbit_gait


# ------------------------------------------------------------------------------ hybrid zero dynamics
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


# ---------------------------------------------------------------------- closed-loop check with the plant
def simulate_ideal_walk(gait: RabbitGaitData | None = None, model=None, *, t_stop: float = 10.0, h: float = 1e-3,
                        speed_scale: float = 1.0, omega: float = 20.0, kappa: float = 0.0) -> dict[str, Any]:
    """Walk the full hybrid plant (HybridPlant) under :class:`OutputZeroingController`.

    Starts at the gait's post-impact fixed point with the velocity scaled by ``speed_scale``.
    Communication points t_k = k h. Returns the impact times, the friction ratios |impulse_t|/impulse_n,
    the peak |tau|, ``zeta_mid`` = sigma^2/2 (sigma = p_u, stance-toe angular momentum) where each step
    crosses s = 0.5 (linear interpolation between samples: the Poincare section), and ``fallen``.
    """
    if model is None:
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


__all__ = ["HybridZeroDynamics", "centre_of_mass", "simulate_ideal_walk", "poincare_eigenvalue"]
