#!/usr/bin/env python3
"""Optimise the RABBIT virtual-constraint gait and write src/fobiped_fmu/blocks/gait/data/rabbit_gait.json.

Formulation (docs/rabbit_gait.md; the equations are in fobiped_fmu/blocks/gait/rabbit.py, the tools in design/hzd.py):

* decision variables: the Bezier coefficients alpha_2..alpha_5 (4 x 4 = 16 shape parameters) of the
  actuated joints (q31, q32, q41, q42) as functions of s = (theta - theta+)/(theta- - theta+).
  alpha_5 fixes the impact posture; the torso angle q1 puts the swing toe on the ground ahead of the
  stance toe; alpha_0 = S Delta_n q^- and alpha_1 (from the impact map of the gait's velocity
  direction) make the constraints impact invariant by construction.
* the exact hybrid zero dynamics give the fixed point and the step-to-step eigenvalue delta^2;
* objective: int |u|^2 dt / step length (N^2 m^2 s / m);
* constraints: speed >= 0.6 m/s, step >= 0.35 m, toe clearance >= 5 cm for s in [0.3, 0.7] (a smooth
  profile elsewhere), toe moving down at impact, trailing toe lifting off after impact, normal impulse
  > 0 inside mu = 0.7, stance normal force >= 50 N inside mu = 0.7, knees <= 0 (human way in the robot
  module's convention), |u| <= 150 N m, eigenvalue <= 0.9 and a zero-dynamics energy margin that
  survives a 10 % loss of speed (0.81 zeta+ > max V_zero).

scipy SLSQP from a fixed kinematic seed: deterministic, no random numbers. Run:

    python3 scripts/optimize_rabbit_gait.py            # writes the packaged gait file
    python3 scripts/optimize_rabbit_gait.py --out other.json --period-max 1.0
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from fobiped_fmu.blocks.core import to_jsonable
from fobiped_fmu.blocks.robots import description_hash
from fobiped_fmu.design.hzd import HybridZeroDynamics
from fobiped_fmu.blocks.gait.rabbit import DEGREE, VirtualConstraints, phase_coefficients

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "src" / "fobiped_fmu" / "gait" / "data" / "rabbit_gait.json"

MU = 0.7
LIMITS = dict(speed_min=0.6, step_min=0.35, clearance=0.05, impact_vy=0.05, liftoff_vy=0.05, impulse_n_min=1.0,
              normal_force_min=50.0, u_max=150.0, eigenvalue_max=0.9, speed_loss=0.10)
N_GRID = 41
KNEES = (2, 3)


class GaitProblem:
    """Maps the 16 decision variables to a gait and evaluates cost and constraints (cached)."""

    def __init__(self, model, n_grid: int = N_GRID, limits: dict | None = None):
        self.model = model
        self.n_grid = n_grid
        self.lim = dict(LIMITS, **(limits or {}))
        self.c, self.c0 = phase_coefficients(model)
        self.ctrl = np.asarray(model.controlled, dtype=int)
        self.slope = float(getattr(model.params, "slope", 0.0))
        self._cache: dict[bytes, dict] = {}

    # ---------------------------------------------------------------- geometry of the impact posture
    def impact_posture(self, alpha5: np.ndarray) -> np.ndarray:
        """q^- with S q^- = alpha5 and the torso angle that puts the swing toe on the ground ahead."""
        q = np.zeros(self.model.n)
        q[self.ctrl] = alpha5
        iu = [i for i in range(self.model.n) if i not in set(self.ctrl.tolist())][0]
        # the unactuated absolute angle rotates the whole robot about the stance toe (counter-clockwise)
        foot = np.asarray(self.model.swing_foot(q), dtype=float)
        q[iu] = -self.slope - math.atan2(foot[1], foot[0])
        return q

    def coefficients(self, x: np.ndarray):
        """Full (6, 4) alpha, theta+, theta- from the decision variables alpha_2..alpha_5."""
        model = self.model
        a = np.asarray(x, dtype=float).reshape(DEGREE - 1, len(self.ctrl))
        alpha = np.zeros((DEGREE + 1, len(self.ctrl)))
        alpha[2:] = a
        q_minus = self.impact_posture(alpha[-1])
        q_plus = np.asarray(model.Delta_n, dtype=float) @ q_minus
        th_minus = float(self.c @ q_minus + self.c0)
        th_plus = float(self.c @ q_plus + self.c0)
        dth = th_minus - th_plus
        alpha[0] = q_plus[self.ctrl]
        # velocity direction just before impact, unit theta_dot: Phi'(theta-)
        dh_minus = DEGREE * (alpha[5] - alpha[4]) / dth
        Hq = np.vstack([np.eye(model.n)[self.ctrl], self.c])
        dq_minus = np.linalg.solve(Hq, np.concatenate([dh_minus, [1.0]]))
        qdp = np.asarray(model.impact(q_minus, dq_minus).qdot_plus, dtype=float)
        alpha[1] = alpha[0] + dth / DEGREE * qdp[self.ctrl] / float(self.c @ qdp)
        return alpha, th_plus, th_minus

    # ---------------------------------------------------------------------------------- evaluation
    def evaluate(self, x: np.ndarray) -> dict:
        key = np.asarray(x, dtype=float).tobytes()
        if key in self._cache:
            return self._cache[key]
        alpha, thp, thm = self.coefficients(x)
        vc = VirtualConstraints(alpha, thp, thm, self.model)
        hzd = HybridZeroDynamics(vc)
        r = hzd.evaluate(self.n_grid, detail=True, robust=True)
        r["alpha"], r["theta_plus"], r["theta_minus"] = alpha, thp, thm
        r["cons"] = self._constraints(r, vc)
        if len(self._cache) > 256:
            self._cache.clear()
        self._cache[key] = r
        return r

    def _constraints(self, r: dict, vc: VirtualConstraints) -> dict[str, np.ndarray]:
        lim = self.lim
        s = r["s"]
        interior = (s >= 0.05) & (s <= 0.95)
        prof = np.minimum(1.0, (4 * s * (1 - s) / 0.84) ** 2)
        foot_y = r["swing_foot"][:, 1]
        h = vc.h(r["theta"])
        grf = r["grf"]
        imp = r["impulse"]
        u = r["u"]
        zp = r["zeta_plus"]
        return {
            "speed": np.array([r["speed"] - lim["speed_min"]]),
            "step": np.array([r["step_length"] - lim["step_min"]]),
            "clearance": (foot_y - lim["clearance"] * prof)[interior] * 10.0,
            "impact_down": np.array([-r["swing_foot_velocity"][-1, 1] - lim["impact_vy"]]),
            "liftoff_up": np.array([r["liftoff_velocity"][1] - lim["liftoff_vy"]]),
            "impulse_n": np.array([imp[1] - lim["impulse_n_min"]]) / 10.0,
            "impulse_cone": np.array([MU * imp[1] - imp[0], MU * imp[1] + imp[0]]) / 10.0,
            "normal_force": (grf[:, 1] - lim["normal_force_min"]) / 100.0,
            "force_cone": np.concatenate([MU * grf[:, 1] - grf[:, 0], MU * grf[:, 1] + grf[:, 0]]) / 100.0,
            "knees": -h[:, list(KNEES)].ravel(),
            "torque": np.concatenate([lim["u_max"] - u.ravel(), lim["u_max"] + u.ravel()]) / 100.0,
            "eigenvalue": np.array([lim["eigenvalue_max"] - r["eigenvalue"]]),
            "zero_dynamics": np.array([-r["V_zero"][-1]]) * 10.0,
            "speed_loss": np.array([((1 - lim["speed_loss"]) ** 2 * zp - r["V_zero"].max()) / max(abs(zp), 1e-9)]),
            "monotone": np.sign(r["I"][-1]) * r["I"] / abs(r["I"][-1]) - 0.2,
        }

    def cost(self, x) -> float:
        r = self.evaluate(x)
        return r["cost"] / max(r["step_length"], 1e-3) / 1000.0

    def constraint_vector(self, x) -> np.ndarray:
        return np.concatenate(list(self.evaluate(x)["cons"].values()))


def seed(model, problem: GaitProblem, step: float = 0.42, knee: float = -0.35, swing_bend: float = -0.6,
         torso: float = -0.1) -> np.ndarray:
    """Kinematic seed: impact posture from step length and knee bend, linear hips, swing knee bent."""
    p = model.params
    leg = math.sqrt(p.L_femur ** 2 + p.L_tibia ** 2 + 2 * p.L_femur * p.L_tibia * math.cos(knee))
    a = math.asin(0.5 * step / leg)
    th = a  # hip ahead of the trailing stance toe at impact
    q31 = math.pi - th - torso - 0.5 * knee
    q32 = math.pi + a - torso - 0.5 * knee
    alpha5 = np.array([q31, q32, knee, knee])
    q_minus = problem.impact_posture(alpha5)
    alpha0 = (np.asarray(model.Delta_n) @ q_minus)[problem.ctrl]
    rows = []
    for k in range(2, DEGREE + 1):
        w = k / DEGREE
        row = alpha0 + w * (alpha5 - alpha0)
        if k in (2, 3):
            row[3] += swing_bend
        rows.append(row)
    return np.array(rows).ravel()


def optimise(model, x0: np.ndarray, problem: GaitProblem, maxiter: int = 200, verbose: bool = True):
    t0 = time.perf_counter()
    cons = [{"type": "ineq", "fun": problem.constraint_vector}]
    res = minimize(problem.cost, x0, method="SLSQP", constraints=cons,
                   options={"maxiter": maxiter, "ftol": 1e-7, "disp": verbose})
    return res, time.perf_counter() - t0


def record(model, problem: GaitProblem, x: np.ndarray, res, wall: float, n_check: int = 201) -> dict:
    alpha, thp, thm = problem.coefficients(x)
    vc = VirtualConstraints(alpha, thp, thm, model)
    r = HybridZeroDynamics(vc).evaluate(n_check, detail=True)
    q_minus, q_plus = r["q_minus"], r["q_plus"]
    cons = problem._constraints(r, vc)
    u = r["u"]
    return to_jsonable({
        "robot": model.name,
        "description_hash": description_hash(model.description),
        "generator": "scripts/optimize_rabbit_gait.py",
        "degree": DEGREE,
        "phase": {"c": problem.c, "c0": problem.c0, "definition": "theta = pi - q1 - q31 - q41/2"},
        "coordinates": ["q31", "q32", "q41", "q42", "q1"],
        "alpha": alpha,
        "theta_plus": thp,
        "theta_minus": thm,
        "period": r["period"],
        "speed": r["speed"],
        "step_length": r["step_length"],
        "eigenvalue": r["eigenvalue"],
        "delta": r["delta"],
        "fixed_point": {
            "q_plus": q_plus, "qdot_plus": r["qdot_plus"], "q_minus": q_minus, "qdot_minus": r["qdot_minus"],
            "sigma_minus": float(np.sign(r["sigma"][-1]) * math.sqrt(2 * r["zeta_minus"])),
            "sigma_plus": float(r["sigma"][0]), "theta_dot_plus": float(r["theta_dot"][0]),
            "theta_dot_minus": float(r["theta_dot"][-1]),
        },
        "cost_per_metre": r["cost"] / r["step_length"],
        "peak_torque": float(np.abs(u).max()),
        "impulse": r["impulse"],
        "friction_ratio_impact": float(abs(r["impulse"][0]) / r["impulse"][1]),
        "min_normal_force": float(r["grf"][:, 1].min()),
        "max_force_ratio": float(np.max(np.abs(r["grf"][:, 0]) / r["grf"][:, 1])),
        "min_clearance_mid": float(r["swing_foot"][(r["s"] >= 0.3) & (r["s"] <= 0.7), 1].min()),
        "impact_swing_foot_velocity": r["swing_foot_velocity"][-1],
        "liftoff_velocity": r["liftoff_velocity"],
        "max_knee": float(vc.h(r["theta"])[:, list(KNEES)].max()),
        "zeta_margin": r["zeta_margin"],
        "limits": problem.lim,
        "mu": MU,
        "constraint_min": {k: float(v.min()) for k, v in cons.items()},
        "optimizer": {"method": "SLSQP", "success": bool(res.success), "message": str(res.message),
                      "iterations": int(res.nit), "n_grid": problem.n_grid,
                      "n_check": n_check},
    })


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="output JSON (default: the packaged gait file)")
    ap.add_argument("--speed-min", type=float, default=LIMITS["speed_min"], help="m/s")
    ap.add_argument("--maxiter", type=int, default=200)
    args = ap.parse_args(argv)
    from fobiped_fmu.blocks.robots import rabbit
    model = rabbit()
    problem = GaitProblem(model, limits={"speed_min": args.speed_min})
    x0 = seed(model, problem)
    res, wall = optimise(model, x0, problem, maxiter=args.maxiter)
    data = record(model, problem, res.x, res, wall)
    bad = {k: v for k, v in data["constraint_min"].items() if v < -1e-6}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    print(f"period {data['period']:.4f} s, step {data['step_length']:.4f} m, speed {data['speed']:.4f} m/s, "
          f"eigenvalue {data['eigenvalue']:.4f}, peak |u| {data['peak_torque']:.1f} N m, "
          f"{res.nit} iterations, {wall:.1f} s -> {args.out}")
    if bad or not res.success:
        print(f"WARNING: success={res.success} ({res.message}); violated constraints: {bad}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
