"""Adaptive disturbance estimator (docs/equations.md §4, paper [eq:adaptive_dis_est]).

    d̂ = φ + K_e1 S p
    φ̇ = -K_e1 ( -S ∇_qH + B_a τ + d̂ ) + K_e2 sign(s)

(the spec's corrected signs). Since S ṗ = -S∇_qH + B_a τ + S d, this is d̂' = K_e1 (S d - d̂) +
K_e2 sign(s), error dynamics d̃' = -K_e1 d̃ - K_e2 sign(s) + ḋ with d̃ = S d - d̂.

Discrete time: an integrating block with the measurement one sample old. The momentum increment
over the last interval measures the mean lumped disturbance there exactly for the plant's held
torque:

    y_k = S (p_k - p_(k-1)) / h_(k-1) + S (∇_qH_(k-1) + ∇_qH_k)/2 - B_a τ_(k-1)      (≈ mean S d)
    d̂_(k+1) = d̂_k + h [ K_e1 (y_k - d̂_k) + K_e2 sign(s_k) ]

which is the φ-form above integrated with d̂ expressed through p (d̂ = φ + K_e1 S p) and p taken at
t_k (the block cannot see p_(k+1) when it outputs d̂_(k+1)). No y at the first sample of a segment
(and never across an impact: p jumps there), where only the K_e2 term acts. Before the first step
d̂ = 0. The estimator needs the applied τ (input ``tau``).

Target (docs/equations.md §4a, departure): with ``target = "sliding"`` (default) the measurement
is projected with P(q) (``RobotModel.sliding_projection``), the way a generalised force enters the
FSMC's sliding dynamics, instead of S:

    r_k = (p_k - p_(k-1)) / h_(k-1) + (∇_qH_(k-1) + ∇_qH_k)/2 - B τ_(k-1)      (≈ mean d, n-vector)
    y_k = P(q_k) r_k                                                           (≈ P d)

On the fully actuated two-link walker P = S and nothing changes; on RABBIT P = S - S M[:,u] M⁻¹[u,:]
(u: the torso) also carries what d does to the torso acceleration, which is what the loop sees.
``target = "Sd"`` is the printed law (y_k = S r_k), kept as a variant.

Output ``segment``: the impact count of the sample d_hat was computed from (a stamp the FSMC uses
to apply its memory policy to a d_hat from before an impact, docs/equations.md §5).

Impacts (§5), when ``impact_count`` changes: the memory is the estimate d̂ itself: "keep" (d̂ stays
with the joint role; in the φ-form: φ re-anchored to d̂ - K_e1 S p⁺, else d̂ would jump by K_e1 S Δp),
"relabel" (d̂ ← d̂[channel_perm]), "reset" (d̂ ← 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fobiped_fmu.blocks.toolkit import (DEFAULT_MEMORY_POLICY, ImpactBoundary, check_memory_policy, diag_or_matrix, freeze,
                      robot_params_tuple)
from fobiped_fmu.blocks.core import Port, check_step, check_vector, gain_matrix, params_from, to_jsonable
from fobiped_fmu.blocks.core import ANGLE, COUNT, GAIN, MOMENTUM, SLIDING, TORQUE, Range, check_ranges
from fobiped_fmu.errors import InputError, ParameterError, StateError


TARGETS = ("sliding", "Sd")


@dataclass(frozen=True)
class AdaptiveEstimatorParams:
    """Parameters of the adaptive estimator.

    Ke1: convergence rate K_e1 (1/s), scalar, vector or SPD matrix.
    Ke2: gain K_e2 of the sign(s) term (N.m/s), scalar, vector or SPD matrix.
    memory_policy: "keep" | "relabel" | "reset".
    robot: nominal model name ("two_link" | "rabbit").
    robot_params: overrides of the robot's parameters (mapping name -> value).
    target: "sliding" (estimate P d, the disturbance in the sliding dynamics) or "Sd" (the printed law).
    """

    Ke1: Any = 12.5
    Ke2: Any = 7.5
    memory_policy: str = DEFAULT_MEMORY_POLICY
    robot: str = "two_link"
    robot_params: Any = ()
    target: str = "sliding"

    RANGES: ClassVar[dict[str, Range]] = {"Ke1": GAIN, "Ke2": GAIN}

    def __post_init__(self):
        if self.target not in TARGETS:
            raise ParameterError(f"target = {self.target!r} is not one of {TARGETS}")
        for name in ("Ke1", "Ke2"):
            object.__setattr__(self, name, freeze(getattr(self, name)))
        object.__setattr__(self, "robot_params", robot_params_tuple(self.robot_params))
        check_memory_policy("memory_policy", self.memory_policy)
        if not isinstance(self.robot, str):
            raise ParameterError(f"robot = {self.robot!r} is not a robot name")
        check_ranges(self)


class AdaptiveEstimator:
    """Adaptive estimator (integrating block): inputs q, p (n), tau, s (m), impact_count; output d_hat."""

    #: attributes set at construction only (blocks.core.checkpoint does not copy them)
    _CONFIG = frozenset(('params', 'model', 'n', 'm', '_S', '_Ba', '_perm', '_B', '_project', '_K1', '_K2', '_generated', 'feedthrough'))

    @staticmethod
    def lag_rate(params) -> float:
        """The rate (1/s) of the first-order lag this estimator is: K_e1 (docs/equations.md §4a);
        ``params``: a scenario's [estimator_params] (defaults for what it leaves out)."""
        return float(params.get("Ke1", AdaptiveEstimatorParams.Ke1))

    def __init__(self, params: AdaptiveEstimatorParams | None = None, model=None, **overrides):
        params = params_from(AdaptiveEstimatorParams, params, overrides)
        self.params = params
        from fobiped_fmu.blocks.robots import nominal_model
        nominal = nominal_model(params.robot, params.robot_params, model)
        self.model = model = nominal.model
        self.n, self.m = int(model.n), int(model.m)
        m = self.m
        self._S, self._Ba, self._perm = nominal.S, nominal.Ba, nominal.perm
        self._B = np.asarray(model.B, dtype=float)
        self._project = (params.target == "sliding" and sorted(model.controlled) != list(range(self.n)))
        self._K1 = diag_or_matrix(gain_matrix("Ke1", params.Ke1, m))
        self._K2 = diag_or_matrix(gain_matrix("Ke2", params.Ke2, m))
        self._impacts = ImpactBoundary(params.memory_policy, self._perm)   # the memory is d_hat: _apply_policy
        from fobiped_fmu.blocks.robots import RobotModel
        self._generated = isinstance(model, RobotModel)
        self.feedthrough = {"d_hat": ()}
        self.reset()

    def input_ports(self) -> list[Port]:
        n, m = self.n, self.m
        return [Port("q", n, "Real", "rad", "generalised coordinates (plant)", range=ANGLE),
                Port("p", n, "Real", "kg.m2/s", "generalised momenta (plant)", range=MOMENTUM),
                Port("tau", m, "Real", "N.m", "applied joint torques (FSMC)", range=TORQUE),
                Port("s", m, "Real", "", "sliding variable (FSMC)", range=SLIDING),
                Port("impact_count", 0, "Integer", "", "number of impacts so far (plant)", range=COUNT)]

    def output_ports(self) -> list[Port]:
        return [Port("d_hat", self.m, "Real", "N.m", "estimate of the disturbance in the sliding dynamics, P d"),
                Port("segment", 0, "Integer", "", "stamp: impact count of the sample d_hat was computed from")]

    def reset(self) -> None:
        self._prev = None            # (p, grad_qH, B tau) of the previous sample, or None
        self._impacts.reset()
        self._h_prev = None
        self.outputs = {"d_hat": np.zeros(self.m), "segment": 0}

    def _apply_policy(self) -> None:
        self._prev = None            # never difference p across the impact
        policy = self.params.memory_policy
        if policy == "relabel":
            self.outputs = {**self.outputs, "d_hat": self.outputs["d_hat"][self._perm]}
        elif policy == "reset":
            self.outputs = {**self.outputs, "d_hat": np.zeros(self.m)}

    def step(self, t: float, h: float, inputs: dict) -> dict:
        check_step(t, h)
        n, m = self.n, self.m
        try:
            q = check_vector("q", inputs["q"], n)
            p = check_vector("p", inputs["p"], n)
            tau = check_vector("tau", inputs["tau"], m)
            s = check_vector("s", inputs["s"], m)
        except KeyError as exc:
            raise InputError(f"missing input {exc.args[0]!r} (inputs: q, p, tau, s, impact_count)") from None
        ic = self._impacts.read(inputs)
        if self._impacts.cross(ic):
            self._apply_policy()
        model = self.model
        pl = p.tolist()
        if self._generated:   # ∇_qH (and M's rows, M⁻¹'s rows u for P(q)) in one generated pass
            _, g, rows, _, minv_u = model.nominal_terms_fast(q.tolist(), pl)
        else:
            g = np.asarray(model.grad_qH(q, p), dtype=float).tolist()
        Bt = (self._B @ tau).tolist()
        d_hat = self.outputs["d_hat"]
        g1, diag1 = self._K1
        g2, diag2 = self._K2
        rate = g2 * np.sign(s) if diag2 else g2 @ np.sign(s)
        if self._prev is not None:
            p0, g0, Bt0 = self._prev
            hp = self._h_prev
            r = [(a - b) / hp + 0.5 * (c + d) - e      # ≈ mean d over the last interval
                 for a, b, c, d, e in zip(pl, p0, g0, g, Bt0)]
            if not self._project:
                Pr = self._S @ np.array(r)
            elif self._generated:
                Pr = np.array(model.project_terms(rows, minv_u, r))
            else:
                Pr = model.sliding_projection(q) @ np.array(r)
            innov = Pr - d_hat
            rate = rate + (g1 * innov if diag1 else g1 @ innov)
        self._prev = (pl, g, Bt)
        self._h_prev = float(h)
        self.outputs = {"d_hat": d_hat + h * rate, "segment": ic}
        return self.outputs

    def get_state(self) -> dict:
        prev = None if self._prev is None else [list(v) for v in self._prev]
        return to_jsonable({"block": "adaptive_estimator", "prev": prev, "impact_count": self._impacts.count,
                            "h_prev": self._h_prev, "outputs": self.outputs})

    def set_state(self, state: dict) -> None:
        if state.get("block") != "adaptive_estimator":
            raise StateError(f"state of block {state.get('block')!r} given to an adaptive estimator")
        d = np.array(state["outputs"]["d_hat"], dtype=float)
        if d.shape != (self.m,):
            raise StateError(f"estimator state has {d.shape} outputs, expected ({self.m},)")
        self._prev = None if state["prev"] is None else tuple([float(x) for x in v] for v in state["prev"])
        self._impacts.count = state["impact_count"]
        self._h_prev = state["h_prev"]
        self.outputs = {"d_hat": d, "segment": int(state["outputs"].get("segment", 0))}
