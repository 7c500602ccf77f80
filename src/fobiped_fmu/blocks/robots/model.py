"""RobotModel: the numeric port-Hamiltonian model of a described biped (docs/equations.md §1).

    H(q, p) = 1/2 p^T M(q)^-1 p + V(q),   qdot = M^-1 p,
    pdot = -grad_q H + B tau + d,          grad_q H = -1/2 qdot^T (dM/dq_k) qdot + G_k
    guard h(q) = y_sw + x_sw tan(slope)    (height of the swing foot above the ground line)
    impact: q_e = (q, x, y) floating base, J = [d r_sw/dq, I_2],
            qdot_e+ = [I - M_e^-1 J^T (J M_e^-1 J^T)^-1 J] qdot_e-,  impulse F = -(J M_e^-1 J^T)^-1 J qdot_e-
            q+ = Delta_n q-,  qdot+ = Delta_n qdot_e+[:n],  p+ = M(q+) qdot+

The symbolic work is done once offline (design/derive.py -> blocks/robots/_generated/<name>.py); this
module only calls the generated plain-Python functions, numpy and math (no sympy at run time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from operator import mul as _mul

import numpy as np

from fobiped_fmu.blocks.core import check_vector
from fobiped_fmu.errors import InputError
from fobiped_fmu.blocks.robots.description import RobotDescription


@dataclass(frozen=True)
class ImpactResult:
    """Outcome of the impact map at one contact instant.

    q_plus, qdot_plus, p_plus: post-impact state in the new (relabelled) coordinates.
    impulse: (tangential, normal) ground impulse on the new stance foot (N s), tangential along the
    ground line in the walking direction, normal pointing up from the ground.
    impulse_xy: the same impulse in robot-frame x, y (N s).
    in_friction_cone: normal > 0 and |tangential| <= mu * normal.
    qe_dot_plus: floating-base velocity after the impact, before relabelling (n + 2): the last two
    entries are the velocity of the old stance foot (it lifts off when its normal component >= 0).
    """

    q_plus: np.ndarray
    qdot_plus: np.ndarray
    p_plus: np.ndarray
    impulse: np.ndarray
    impulse_xy: np.ndarray
    in_friction_cone: bool
    qe_dot_plus: np.ndarray


class RobotModel:
    """Numeric model of one planar biped; see the module docstring for the equations.

    Built by :func:`fobiped_fmu.blocks.robots.two_link`, :func:`rabbit` or :func:`get_robot`.
    Attributes: name, n, m, params (frozen dataclass), description, B (n, m), S (m, n),
    Delta_n (n, n), controlled (list of coordinate indices), channel_perm (list, length m),
    point_names (names of the rows of :meth:`named_points`).
    """

    def __init__(self, description: RobotDescription, params, generated):
        if generated.DESCRIPTION_HASH != _hash(description):
            raise RuntimeError(f"generated module for {description.name!r} is stale: "
                               "run scripts/derive_robots.py")
        self.description = description
        self.name = description.name
        self.params = params
        self.generated = generated      # the robot's generated module (blocks/robots/_generated), public for the hot paths
        self.n = n = description.n
        self._P = tuple(float(getattr(params, k)) for k in description.params)
        self.constants = generated.constants(self._P)   # P + its parameter-only subexpressions (hot functions' argument)
        self._zero_f = [0.0] * description.n
        self._uncontrolled = [i for i in range(n) if i not in set(description.controlled)]
        self._unit_u = [[1.0 if i == j else 0.0 for i in range(n)] for j in self._uncontrolled]
        act = [j for j in description.joints if j.actuated]
        self.m = len(act)
        self.B = np.array([j.angle for j in act], dtype=float).T.reshape(n, self.m)
        self.controlled = list(description.controlled)
        self.channel_perm = list(description.channel_perm)
        if self.controlled == list(range(n)):
            self.S = np.eye(n)
        else:
            self.S = self.B.T.copy()
        self.Delta_n = np.array(description.delta_n, dtype=float)
        self._perm = [int(np.argmax(row)) for row in self.Delta_n]  # Delta_n is a permutation
        self.point_names = list(generated.POINTS)
        self.hip_index = self.point_names.index(description.hip)          # in point_names
        self._draw = [self.point_names.index(k) for k in description.drawing]
        self.body_points = [i for i, k in enumerate(self.point_names)
                             if k not in ("stance_foot", description.swing_foot)]
        self._phase = np.array(description.phase, dtype=float)
        self._phase_offset = float(description.phase_offset)
        self.slope = float(getattr(params, description.slope))
        self.slope_tan = math.tan(self.slope)   # height of a point (x, y) above the slope: y + x tan
        self._t_dir = np.array([math.cos(self.slope), -math.sin(self.slope)])
        self._tdx, self._tdy = self._t_dir.tolist()
        self._n_dir = np.array([math.sin(self.slope), math.cos(self.slope)])
        self.mu = float(getattr(params, "mu"))

    def __repr__(self):
        return f"RobotModel({self.name!r}, n={self.n}, m={self.m}, params={self.params!r})"

    # ---- helpers -------------------------------------------------------------------------------
    def _q(self, q, name="q") -> list:
        return check_vector(name, q, self.n).tolist()

    # ---- dynamics ------------------------------------------------------------------------------
    def M(self, q) -> np.ndarray:
        out = np.zeros((self.n, self.n))
        self.generated.mass(self._q(q), self._P, out)
        return out

    def sliding_projection(self, q) -> np.ndarray:
        """P(q) (m, n): how a generalised force d enters the sliding dynamics of the inner loop
        (docs/equations.md §4a). P = S - S M[:, u] (M^-1)[u, :], u the coordinates that are not
        controlled (RABBIT: the torso), whose acceleration the FSMC solves with the nominal model;
        P = S when every coordinate is controlled (two-link walker)."""
        u = [i for i in range(self.n) if i not in set(self.controlled)]
        if not u:
            return self.S.copy()
        ql = self._q(q)
        Mq = np.zeros((self.n, self.n))
        self.generated.mass(ql, self._P, Mq)
        # rows u of M^-1 = (M^-1 e_j)^T (M symmetric): the generated solve
        Minv_u = np.array([self.generated.mass_solve(ql, [1.0 if i == j else 0.0 for i in range(self.n)], self.constants)
                           for j in u])
        return self.S - self.S @ Mq[:, u] @ Minv_u

    def project_fast(self, q: list, r: list) -> list:
        """Unchecked P(q) r (``sliding_projection``) for lists: S (r - M[:, u] (M^-1 r)[u]), with the
        generated mass rows and solve."""
        if not self._uncontrolled:
            return self.project_terms((), [], r)
        gen, K = self.generated, self.constants
        return self.project_terms(gen.mass_rows(q, K), [gen.mass_solve(q, e, K) for e in self._unit_u], r)

    def nominal_terms_fast(self, q: list, p: list) -> tuple:
        """Unchecked (qdot, grad_qH, M rows, Mdot qdot, rows u of M^-1) at (q, p), u the uncontrolled
        coordinates in order (none: an empty list): one call of the generated nominal_terms, whose
        second solve gives the first row (RABBIT's torso, its only one); any further row by the
        generated mass_solve."""
        gen, K, unit = self.generated, self.constants, self._unit_u
        qd, grad, rows, mdq, w = gen.nominal_terms(q, p, unit[0] if unit else self._zero_f, K)
        return qd, grad, rows, mdq, ([w] + [gen.mass_solve(q, e, K) for e in unit[1:]] if unit else [])

    def project_terms(self, rows, minv_u, r: list) -> list:
        """P(q) r from M(q)'s rows and the rows u of M(q)^-1 (the uncontrolled coordinates, in order):
        S (r - M[:, u] (M^-1 r)[u]), (M^-1 r)_j = (M^-1 e_j) . r."""
        v = list(r)
        for j, w in zip(self._uncontrolled, minv_u):
            c = sum(map(_mul, w, r))
            v = [vi - row[j] * c for vi, row in zip(v, rows)]
        return (self.S @ np.array(v)).tolist()

    def solve(self, q, p) -> np.ndarray:
        """M(q)^-1 p (the generated LDL^T solve of blocks/robots/_generated)."""
        return np.array(self.generated.mass_solve(self._q(q), check_vector("p", p, self.n).tolist(), self.constants))

    def dM(self, q) -> np.ndarray:
        out = np.zeros((self.n, self.n, self.n))
        self.generated.dmass(self._q(q), self._P, out)
        return out

    def V(self, q) -> float:
        return float(self.generated.potential(self._q(q), self._P))

    def G(self, q) -> np.ndarray:
        out = np.zeros(self.n)
        self.generated.gravity(self._q(q), self._P, out)
        return out

    def qdot(self, q, p) -> np.ndarray:
        return self.solve(q, p)

    def kinetic_energy(self, q, qdot) -> float:
        qd = check_vector("qdot", qdot, self.n)
        return 0.5 * float(qd @ self.M(q) @ qd)

    def H(self, q, p) -> float:
        pv = check_vector("p", p, self.n)
        return 0.5 * float(pv @ self.solve(q, pv)) + self.V(q)

    def grad_qH(self, q, p) -> np.ndarray:
        ql = self._q(q)
        qd = self.generated.mass_solve(ql, check_vector("p", p, self.n).tolist(), self.constants)
        return self.grad_qH_qdot(ql, qd)

    def grad_qH_qdot(self, q, qdot) -> np.ndarray:
        """grad_q H expressed with the velocity: -1/2 qdot^T dM[k] qdot + G_k (unchecked lists ok)."""
        out = np.zeros(self.n)
        self.generated.grad_qH(list(q), list(qdot), self._P, out)
        return out

    def rhs(self, x, tau, d) -> np.ndarray:
        """dx/dt for x = (q, p): (M^-1 p, -grad_q H + B tau + d)."""
        n = self.n
        xv = check_vector("x", x, 2 * n)
        f = self.B @ check_vector("tau", tau, self.m) + check_vector("d", d, n)
        return self.rhs_fast(xv.tolist(), f.tolist())

    def rhs_fast(self, x: list, f, grad_scale: float = 1.0) -> np.ndarray:
        """Unchecked rhs on plain lists: x = (q, p), f = B tau + d (generalised forces, array or list).

        pdot = f - grad_scale * grad_q H (the plant's model error kappa * grad_q H enters as
        grad_scale = 1 - kappa).
        """
        return np.array(self.generated.rhs(x, f.tolist() if isinstance(f, np.ndarray) else f, self.constants, grad_scale))

    def contact_fast(self, q: list) -> tuple[float, float]:
        """Unchecked (guard h, swing foot ahead along the ground) at q given as a list."""
        sw = [0.0, 0.0]
        self.generated.swing_foot(q, self._P, sw)
        x, y = sw
        return y + x * self.slope_tan, x * self._tdx + y * self._tdy

    # ---- geometry ------------------------------------------------------------------------------
    def named_points(self, q) -> np.ndarray:
        """Positions (k, 2) of ``point_names`` (stance foot at the origin), robot frame."""
        out = np.zeros((len(self.point_names), 2))
        self.generated.points(self._q(q), self._P, out)
        return out

    def points(self, q) -> np.ndarray:
        """Stick-figure polyline (k, 2) in drawing order, stance foot first at the origin."""
        return self.named_points(q)[self._draw]

    def coms(self, q) -> np.ndarray:
        out = np.zeros((len(self.description.links), 2))
        self.generated.coms(self._q(q), self._P, out)
        return out

    def hip(self, q) -> np.ndarray:
        return self.named_points(q)[self.hip_index]

    def swing_foot(self, q) -> np.ndarray:
        out = np.zeros(2)
        self.generated.swing_foot(self._q(q), self._P, out)
        return out

    def swing_foot_jacobian(self, q) -> np.ndarray:
        out = np.zeros((2, self.n))
        self.generated.swing_jacobian(self._q(q), self._P, out)
        return out

    def height(self, xy) -> np.ndarray | float:
        """Height above the ground line through the stance foot of robot-frame point(s) xy (..., 2)."""
        xy = np.asarray(xy, dtype=float)
        return xy[..., 1] + xy[..., 0] * self.slope_tan

    def guard(self, q) -> float:
        """h(q): swing-foot height above the ground line (m); > 0 in the air, 0 at contact."""
        sw = self.swing_foot(q)
        return float(sw[1] + sw[0] * self.slope_tan)

    def guard_rate(self, q, qdot) -> float:
        """dh/dt = (dh/dq) qdot."""
        J = self.swing_foot_jacobian(q)
        return float((J[1] + self.slope_tan * J[0]) @ check_vector("qdot", qdot, self.n))

    def swing_foot_ahead(self, q) -> float:
        """Swing-foot distance ahead of the stance foot along the ground line (m)."""
        return float(self.swing_foot(q) @ self._t_dir)

    def body_heights(self, q) -> np.ndarray:
        """Heights above the ground line of every point except the two feet (hip, knees, torso...)."""
        return self.height(self.named_points(q)[self.body_points])

    # ---- phase ---------------------------------------------------------------------------------
    def phase(self, q) -> float:
        """theta = phase . q + offset (two-link: q1; RABBIT: pi - q1 - q31 - q41/2)."""
        return float(self._phase @ check_vector("q", q, self.n) + self._phase_offset)

    def phase_gradient(self, q=None) -> np.ndarray:
        """d theta / dq (constant: the phase variable is linear in q)."""
        return self._phase.copy()

    # ---- impact --------------------------------------------------------------------------------
    def relabel(self, v) -> np.ndarray:
        """Delta_n v (a permutation)."""
        v = np.asarray(v, dtype=float)
        return v[self._perm]

    def impact(self, q_minus, qdot_minus) -> ImpactResult:
        """Rigid, non-slipping impact of the swing foot (see the module docstring)."""
        n = self.n
        ql = self._q(q_minus, "q_minus")
        qd = check_vector("qdot_minus", qdot_minus, n)
        Me = np.zeros((n + 2, n + 2))
        self.generated.mass_ext(ql, self._P, Me)
        J = np.zeros((2, n + 2))
        self.generated.swing_jacobian(ql, self._P, J[:, :n])
        J[0, n] = J[1, n + 1] = 1.0
        qe = np.concatenate([qd, [0.0, 0.0]])
        MinvJT = np.linalg.solve(Me, J.T)
        A = J @ MinvJT
        F = -np.linalg.solve(A, J @ qe)
        qe_plus = qe + MinvJT @ F
        if not np.all(np.isfinite(qe_plus)):
            raise InputError(f"impact map singular at q_minus = {ql}")
        q_plus = self.relabel(ql)
        qdot_plus = self.relabel(qe_plus[:n])
        p_plus = self.M(q_plus) @ qdot_plus
        ft, fn = float(F @ self._t_dir), float(F @ self._n_dir)
        ok = bool(fn > 0.0 and abs(ft) <= self.mu * fn)
        return ImpactResult(q_plus, qdot_plus, p_plus, np.array([ft, fn]), F, ok, qe_plus)


def _hash(desc: RobotDescription) -> str:
    from fobiped_fmu.blocks.robots.description import description_hash

    return description_hash(desc)
