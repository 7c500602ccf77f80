"""Fractional non-singular terminal sliding-mode inner loop (docs/equations.md §3).

With the nominal model (κ = 0) held by the block:

    q̇      = M(q)^-1 p;   q̇_r* = q̇ with the controlled entries replaced by q̇_r (RABBIT: q̇5 measured)
    p_r    = M(q) q̇_r*
    e_v    = S (p - p_r)
    s      = D^-(1-σ)[e_v - e_v(t0)] + K_s1 ∫ sig(e_v)^ζ dt + K_s2 ∫ sign(e_v) dt      [eq:sliding_surface]
    B_a τ_eq = S ∇_qH - D^(1-σ)[K_s1 sig(e_v)^ζ + K_s2 sign(e_v)] + S ṗ_r - K_s3 s - K_s4 sig(s)^μ
                                                                                  [eq:control_law_1]
    τ      = τ_eq - B_a^-1 d̂   (use_estimate)   or   τ = τ_eq                       [eq:control_law_2]
    V_s    = (sᵀ s)^β                                         (Lyapunov monitor, paper Theorem 2)

sig(x)^a = sign(x)|x|^a element-wise. B_a = S B. Departure (§3): ṗ_r replaces the print's "-v(t)".

Discretisation (a sampled block, docs/architecture.md): at t_k the block samples q, p, q̇_r, d̂,
computes e_v(t_k), commits it to its memory and returns τ_k, held over the step.
* D^-(1-σ): Riemann-Liouville integral of e_v - e_v(t0) (``fobiped_fmu.blocks.fractional``);
* ∫ ... dt: trapezoid rule on the samples;
* D^(1-σ) f, f = K_s1 sig(e_v)^ζ + K_s2 sign(e_v): the Riemann-Liouville derivative, which is what
  the closed-loop identity needs (ṡ = D^σ e_v + f, so D^(1-σ) ṡ = ė_v + D_RL^(1-σ) f). It is computed
  as the Caputo derivative of the samples (``fobiped_fmu.blocks.fractional``, L1) plus the initial-value
  term f(t0) (t - t0)^(σ-1)/Γ(σ), taken as its mean over the hold interval [t_k, t_k + h):
  f(t0) [(t_k + h - t0)^σ - (t_k - t0)^σ] / (h Γ(1+σ)) (finite at t0, exact integral over the step).
  With the Caputo form alone the closed loop would carry the spurious input -f(t0) t^(σ-1)/Γ(σ),
  and f(t0) contains K_s2 sign(e_v(t0)), decided by round-off when e_v(t0) ≈ 0: the fractional
  estimator then reports it as a disturbance (measured: an error of about 5 N m after 1 s);
* ṗ_r = (p_r,k - p_r,k-1) / h_(k-1): backward difference of the block's own samples, 0 at the first
  sample of a segment; it is restarted at an impact (never differenced across p_r's jump).
  Uncontrolled coordinates u (RABBIT: the torso, q̇5 measured inside q̇_r*): their acceleration
  responds to τ within the same sample, so differencing the measured q̇_u closes a one-sample loop
  τ_k -> τ_(k+1) of gain S M[:,u] (M⁻¹B)[u,:] (about -6 on RABBIT: it diverges). Instead p_r is
  differenced with q̇_u held at its previous sample and the term S M[:,u] q̈_u is added implicitly
  with the nominal q̈_u = (M⁻¹(Bτ - ∇_qH - Ṁq̇))_u (q̈ = M⁻¹(ṗ - Ṁq̇), Ṁq̇ = Σ_k ∂M/∂q_k q̇_k q̇):
      (B_a - S M[:,u] (M⁻¹B)[u,:]) τ = rhs - S M[:,u] (M⁻¹(∇_qH + Ṁq̇))_u
  (docs/rabbit_gait.md). With every coordinate controlled (two-link walker) nothing changes.
  The velocity term -(M⁻¹Ṁq̇)_u of q̈_u is needed: taking q̈_u = (M⁻¹ṗ)_u leaves an unmodelled
  term S M[:,u](M⁻¹Ṁq̇)_u in the sliding dynamics, of RMS 1.3 / 0.01 / 0.7 / 0.01 N m (peak
  5.5 N m, channel 1) on the RABBIT gait, which the fractional estimator reports as disturbance
  (measured, docs/rabbit_results.md).

Impacts (§5), applied when ``impact_count`` changes, before the new sample: "keep" (memory stays
with the joint role), "relabel" (every history, the integrator state and e_v(t0) are permuted with
the robot's ``channel_perm``), "reset" (everything restarts: s starts again from 0 and the new
sample becomes e_v(t0)).

For engines that step blocks in parallel and for actuator latency (docs/equations.md §3a, §8; each
departure off at its "printed" parameter value):

* boundary layer ``Phi`` (units of e_v, >= 0): in f, sign(e_v) -> sat(e_v/Φ) and sig(e_v)^ζ ->
  e_v Φ^(ζ-1) inside |e_v| < Φ (``control.sign_layer``, ``control.sig_layer``), the same f in s and
  in D^(1-σ) f. Φ = 0 is the printed law. Without it e_v locks into a period-2 cycle and D^(1-σ) of
  the switching terms turns each sign flip into a torque step of ~55 N m (measured);
* stamp ``segment_r`` (the FOPID's ``segment``): when connected (>= 0) and different from
  impact_count, q̇_r belongs to the other side of an impact: the block holds τ and commits nothing;
* stamp ``segment_e`` (the estimator's ``segment``): when connected (>= 0) and different from
  impact_count, d̂ was computed before the impact (the estimator is an integrating block, one
  sample late): the block applies its memory policy to d̂ for this sample (reset: 0; relabel:
  d̂[channel_perm]; keep: d̂), so the estimate used at the impact sample follows the policy at that
  same sample (docs/equations.md §5);
* prediction over the known latency ``horizon`` (samples, >= 0): the torque computed from the
  sample at t_k acts from t_(k+horizon) on (Gauss-Seidel: 0; a parallel engine: 1; plus any
  actuator delay). The law is evaluated at the state predicted for t_(k+horizon): the nominal model
  integrated (RK4, step h, no disturbance, no impact) from (q, p) with the torques already issued
  and not yet applied (the block's last ``horizon`` outputs, oldest first). horizon = 0 is the
  printed law.

Diagnostics: with ``record_terms = True`` (an attribute, off by default, no effect on τ) each step
leaves in ``terms`` the torque contribution of every term of the law (B_a⁻¹ or the implicit matrix
applied to S∇_qH, -D^(1-σ)f, Sṗ_r, -K_s3 s, -K_s4 sig(s)^μ, -d̂ and the uncontrolled-acceleration
term); they sum to τ. ``scripts/rabbit_report.py --breakdown`` uses it on a replay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fobiped_fmu.blocks.toolkit import (DEFAULT_MEMORY_POLICY, ImpactBoundary, check_memory_policy, check_method, diag_or_matrix,
                      freeze, mul_gain, robot_params_tuple, sig_layer, sign_layer)
from fobiped_fmu.blocks.core import Port, check_step, check_vector, gain_matrix, params_from, require_open_unit, require_positive, to_jsonable
from fobiped_fmu.blocks.core import (ANGLE, COUNT, GAIN, MOMENTUM, OPEN_UNIT, STAMP, TORQUE, VELOCITY, Range,
                                     check_ranges)
from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.blocks.fractional import CaputoDerivative, RiemannLiouvilleIntegral

from operator import mul as _mul   # sum(map(_mul, row, v)): a row times a vector on lists of floats


@dataclass(frozen=True)
class FsmcParams:
    """Parameters of the fractional sliding-mode controller.

    sigma: order σ in (0, 1): s uses D^-(1-σ), the law D^(1-σ) (dimensionless).
    beta: exponent β > 0 of the Lyapunov monitor V_s = (sᵀs)^β.
    zeta: exponent ζ in (0, 1) of sig(e_v)^ζ.
    mu: exponent μ in (0, 1) of sig(s)^μ.
    Ks1, Ks2, Ks3, Ks4: positive definite gains (scalar, per-channel vector or m x m matrix);
        units follow from s [kg.m^2/s^(σ)... per channel]; the paper gives them as numbers.
    use_estimate: add τ_rob = -B_a^-1 d̂ (the estimator's output) to τ_eq.
    memory_policy: "keep" | "relabel" | "reset" at an impact.
    method: fractional operator memory, "soe" or "full".
    robot: nominal model name ("two_link" | "rabbit"), built with ``robots.get_robot``.
    robot_params: overrides of the robot's parameters (mapping name -> value), e.g. {"slope": 0.13}.
    Phi: boundary-layer half-width of the switching terms (units of e_v, kg.m^2/s, >= 0); 0 = printed law.
    estimate_policy: apply the memory policy to a d_hat stamped before the impact (segment_e) at the
        impact sample (true) or use it as it is (false: the pre-impact estimate acts at the impact
        sample; kept for measurements, docs/equations.md §5).
    horizon: samples between the input sample and the first sample at which the torque acts (int,
        0..50): the law is evaluated at the state predicted that far ahead; 0 = printed law.
    """

    sigma: float = 0.85
    beta: float = 1.75
    zeta: float = 0.5
    mu: float = 0.75
    Ks1: Any = 25.0
    Ks2: Any = 5.0
    Ks3: Any = 15.0
    Ks4: Any = 10.0
    use_estimate: bool = True
    memory_policy: str = DEFAULT_MEMORY_POLICY
    method: str = "soe"
    robot: str = "two_link"
    robot_params: Any = ()
    Phi: float = 0.0
    horizon: int = 0
    estimate_policy: bool = True

    RANGES: ClassVar[dict[str, Range]] = {
        "sigma": Range(0.01, 0.99, why="a fractional order in (0, 1): s uses D^-(1-sigma)"),
        "beta": Range(0.0, 10.0, lo_open=True, why="the exponent of the monitor (s's)^beta"),
        "zeta": OPEN_UNIT, "mu": OPEN_UNIT, "Ks1": GAIN, "Ks2": GAIN, "Ks3": GAIN, "Ks4": GAIN,
        "Phi": Range(0.0, 10.0, why="a boundary-layer half-width (kg.m2/s); 0 = printed law"),
        "horizon": Range(0, 50, why="a prediction horizon (samples)"),
    }

    def __post_init__(self):
        try:
            phi = float(self.Phi)
        except (TypeError, ValueError):
            raise ParameterError(f"Phi = {self.Phi!r} is not a number") from None
        if not (math.isfinite(phi) and phi >= 0.0):
            raise ParameterError(f"Phi = {self.Phi!r} must be a finite number >= 0")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)) \
                or not 0 <= int(self.horizon) <= 50:
            raise ParameterError(f"horizon = {self.horizon!r} must be an integer in [0, 50] (samples)")
        for name in ("Ks1", "Ks2", "Ks3", "Ks4"):
            object.__setattr__(self, name, freeze(getattr(self, name)))
        object.__setattr__(self, "robot_params", robot_params_tuple(self.robot_params))
        require_open_unit("sigma", self.sigma)
        require_positive("beta", self.beta)
        require_open_unit("zeta", self.zeta)
        require_open_unit("mu", self.mu)
        for name in ("use_estimate", "estimate_policy"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ParameterError(f"{name} = {getattr(self, name)!r} is not a boolean")
        check_memory_policy("memory_policy", self.memory_policy)
        check_method("method", self.method)
        if not isinstance(self.robot, str):
            raise ParameterError(f"robot = {self.robot!r} is not a robot name")
        check_ranges(self)


class Fsmc:
    """Fractional sliding-mode inner loop (sampled block).

    Inputs q, p (n), qdot_r (m), d_hat (m), impact_count; outputs tau, s, e_v (m), V_s.
    ``model``: an already built nominal RobotModel (optional; default ``get_robot(robot, **robot_params)``).
    """

    #: attributes set at construction only (blocks.core.checkpoint does not copy them)
    _CONFIG = frozenset(('params', 'model', 'n', 'm', '_S', '_B', '_perm', '_Ba_inv', '_S_is_identity', '_controlled', '_all_controlled', '_inv_controlled', '_unctrl', '_identity_order', '_E_u', '_SB', '_generated', '_S_pick', '_B_cols', '_u_list', '_ctrl_list', '_Ba_inv_rows', '_B_pick', '_K', '_Kl', '_sigma', '_gamma1s', '_Phi', '_horizon', 'feedthrough'))

    def __init__(self, params: FsmcParams | None = None, model=None, **overrides):
        params = params_from(FsmcParams, params, overrides)
        self.params = params
        from fobiped_fmu.blocks.robots import nominal_model
        nominal = nominal_model(params.robot, params.robot_params, model)
        self.model = model = nominal.model
        self.n, self.m = int(model.n), int(model.m)
        m = self.m
        self._S, self._B, self._perm = nominal.S, nominal.B, nominal.perm
        self._Ba_inv = np.linalg.inv(nominal.Ba)
        self._S_is_identity = self._S.shape == (self.n, self.n) and np.array_equal(self._S, np.eye(self.n))
        self._controlled = np.asarray(model.controlled, dtype=int)
        self._all_controlled = sorted(self._controlled.tolist()) == list(range(self.n))
        self._inv_controlled = np.argsort(self._controlled)   # q̇_r* = q̇_r placed at the coordinates
        self._unctrl = np.array([i for i in range(self.n) if i not in set(self._controlled.tolist())], dtype=int)
        self._identity_order = self._inv_controlled.tolist() == list(range(m))
        self._E_u = [[1.0 if i == j else 0.0 for i in range(self.n)] for j in self._unctrl.tolist()]
        self._SB = self._S @ self._B
        from fobiped_fmu.blocks.robots import RobotModel
        self._generated = isinstance(model, RobotModel)   # its generated plain-float functions
        rows = self._S.tolist()   # a selection (one 1 per row, zeros elsewhere): S v = v[picked]
        picks = [r.index(1.0) for r in rows if sorted(r) == [0.0] * (len(r) - 1) + [1.0]]
        self._S_pick = picks if len(picks) == len(rows) else None
        self._B_cols = self._B.T.tolist()
        self._u_list = self._unctrl.tolist()
        self._ctrl_list = self._controlled.tolist()
        self._Ba_inv_rows = None if np.array_equal(self._Ba_inv, np.eye(m)) else self._Ba_inv.tolist()
        cols = self._B_cols   # B picks coordinates (each column one 1): wᵀB = w[picked]
        picks = [c.index(1.0) for c in cols if sorted(c) == [0.0] * (len(c) - 1) + [1.0]]
        self._B_pick = picks if len(picks) == len(cols) else None
        self._K = {name: diag_or_matrix(gain_matrix(name, getattr(params, name), m))
                   for name in ("Ks1", "Ks2", "Ks3", "Ks4")}
        self._Kl = {k: (g.tolist(), True) if d else (g, False) for k, (g, d) in self._K.items()}   # diagonals as lists
        a = 1.0 - params.sigma
        self._I = RiemannLiouvilleIntegral(a, channels=m, method=params.method)   # D^-(1-σ)[e_v - e_v0]
        self._D = CaputoDerivative(a, channels=m, method=params.method)           # D^(1-σ)[f]
        self._J = RiemannLiouvilleIntegral(1.0, channels=m)                         # ∫ f dt (trapezoid)
        self._impacts = ImpactBoundary(params.memory_policy, self._perm, (self._I, self._D, self._J))
        self._sigma = float(params.sigma)
        self._gamma1s = math.gamma(1.0 + self._sigma)
        self._Phi = float(params.Phi)
        self._horizon = int(params.horizon)
        out = ("q", "p", "qdot_r", "d_hat", "segment_r", "segment_e")
        self.record_terms = False   # diagnostics: self.terms = each term of the law mapped to torque
        self.terms: dict = {}
        self.feedthrough = {"tau": out, "s": out[:3] + ("segment_r",), "e_v": out[:3] + ("segment_r",),
                            "V_s": out[:3] + ("segment_r",)}
        self.reset()

    # ------------------------------------------------------------------ ports
    def input_ports(self) -> list[Port]:
        n, m = self.n, self.m
        return [Port("q", n, "Real", "rad", "generalised coordinates (plant)", range=ANGLE),
                Port("p", n, "Real", "kg.m2/s", "generalised momenta p = M(q) qdot (plant)", range=MOMENTUM),
                Port("qdot_r", m, "Real", "rad/s", "reference velocity of the controlled joints (FOPID)",
                     range=VELOCITY),
                Port("d_hat", m, "Real", "N.m", "disturbance estimate (estimator); used if use_estimate",
                     range=TORQUE),
                Port("impact_count", 0, "Integer", "", "number of impacts so far (plant)", range=COUNT),
                Port("segment_r", 0, "Integer", "", "stamp of qdot_r: the FOPID's segment (-1: not connected)", -1,
                     range=STAMP),
                Port("segment_e", 0, "Integer", "", "stamp of d_hat: the estimator's segment (-1: not connected)", -1,
                     range=STAMP)]

    def output_ports(self) -> list[Port]:
        m = self.m
        return [Port("tau", m, "Real", "N.m", "joint torques tau_eq + tau_rob"),
                Port("s", m, "Real", "", "fractional sliding variable"),
                Port("e_v", m, "Real", "kg.m2/s", "momentum error S (p - p_r)"),
                Port("V_s", 0, "Real", "", "Lyapunov monitor (s's)^beta")]

    # ------------------------------------------------------------------ protocol
    def reset(self) -> None:
        self._I.reset()
        self._D.reset()
        self._J.reset()
        self._ev0 = None
        self._f0 = None              # f(t0) of the segment (RL initial-value term)
        self._t_seg = None           # t0 of the segment (s)
        self._pr_prev = None
        self._qdu_prev = None        # previous measured velocity of the uncontrolled coordinates
        self._impacts.reset()
        self._h_prev = None
        self._issued = []            # the last `horizon` torques issued, oldest first (prediction)
        m = self.m
        self.outputs = {"tau": np.zeros(m), "s": np.zeros(m), "e_v": np.zeros(m), "V_s": 0.0}

    def _apply_policy(self) -> None:
        policy = self.params.memory_policy
        self._pr_prev = None           # p_r is never differenced across the impact
        self._qdu_prev = None
        if policy == "relabel":
            self._ev0 = self._ev0[self._perm]
            self._f0 = self._f0[self._perm]
        elif policy == "reset":
            self._ev0 = None
            self._f0 = None
            self._t_seg = None
            self._h_prev = None

    def _record_terms(self, Ainv, S_grad, mDf, Spdot_r, s, sig_s, d_hat, implicit) -> None:
        P, K = self.params, self._K
        terms = {"S_gradH": S_grad, "-D(1-s)f": mDf, "S_pdot_r": Spdot_r, "-Ks3 s": -self._mul(K["Ks3"], s),
                 "-Ks4 sig(s)": -self._mul(K["Ks4"], sig_s), "-d_hat": -d_hat if P.use_estimate else 0.0 * d_hat,
                 "implicit_u": implicit}
        self.terms = {k: Ainv @ v for k, v in terms.items()}

    _mul = staticmethod(mul_gain)

    @staticmethod
    def _mul_list(gain, x: list) -> list:
        """``_mul`` on a list of floats, returning a list."""
        g, diagonal = gain
        if diagonal:
            return [a * b for a, b in zip(g, x)]
        return (g @ np.array(x)).tolist()

    def _rank_one_solve(self, a: list, b: list, rhs: list, c: float) -> np.ndarray:
        """tau = (B_a - a bᵀ)⁻¹ (rhs - a c) for one uncontrolled coordinate (a = S M[:,u], b = (M⁻¹B)[u],
        c = (M⁻¹(∇_qH + Ṁq̇))[u]), by Sherman-Morrison on the constant B_a⁻¹; np.linalg.solve when
        B_a - a bᵀ is (close to) singular."""
        Bi = self._Ba_inv_rows
        y = [r - ai * c for r, ai in zip(rhs, a)]
        if Bi is None:   # B_a = I
            z, v = y, a
        else:
            z = [sum(map(_mul, row, y)) for row in Bi]
            v = [sum(map(_mul, row, a)) for row in Bi]
        den = 1.0 - sum(map(_mul, b, v))
        if abs(den) > 1e-9:
            k = sum(map(_mul, b, z)) / den
            return np.array([zi + vi * k for zi, vi in zip(z, v)])
        A = self._SB - np.outer(a, b)
        return np.linalg.solve(A, np.array(y))

    def _model_terms(self, q, p, ql: list, pl: list):
        """(q̇ = M⁻¹p, ∇_qH at (q, p), rows of M, Ṁq̇, rows u of M⁻¹) of the nominal model as
        lists: a RobotModel's ``nominal_terms_fast`` (one generated pass), or, for any model object
        with M(q) and grad_qH(q, p), the first three (the last two None: ``_implicit_terms``
        computes them when needed)."""
        model = self.model
        if self._generated:
            return model.nominal_terms_fast(ql, pl)
        Mq = np.asarray(model.M(q), dtype=float)
        return (np.linalg.solve(Mq, p).tolist(), np.asarray(model.grad_qH(q, p), dtype=float).tolist(), Mq.tolist(),
                None, None)

    def _implicit_terms(self, q, qd: list, Mrows, Mdot_qd, W):
        """(Ṁq̇ = Σ_k ∂M/∂q_k q̇_k q̇, rows u of M⁻¹) as lists: those ``_model_terms`` gave for a
        RobotModel, else computed here."""
        if self._generated:
            return Mdot_qd, W
        qdv = np.array(qd)
        return (np.einsum("kij,k,j->i", np.asarray(self.model.dM(q), dtype=float), qdv, qdv).tolist(),
                [np.linalg.solve(np.array(Mrows), e).tolist() for e in self._E_u])

    def _apply_S(self, v: list) -> list:
        """S v for a list (a selection S picks entries: the same numbers as the product)."""
        if self._S_pick is not None:
            return [v[i] for i in self._S_pick]
        return (self._S @ np.array(v)).tolist()

    def _switching(self, e_v: list) -> list:
        """f = K_s1 sig(e_v)^ζ + K_s2 sign(e_v), with the boundary layer Φ (control.sig_layer and
        control.sign_layer, element by element), as a list."""
        K, zeta, phi = self._K, self.params.zeta, self._Phi
        if not (K["Ks1"][1] and K["Ks2"][1]):
            ev = np.array(e_v)
            return (self._mul(K["Ks1"], sig_layer(ev, zeta, phi)) + self._mul(K["Ks2"], sign_layer(ev, phi))).tolist()
        out = []
        wz = phi ** (zeta - 1.0) if phi > 0.0 else 0.0
        for k1, k2, x in zip(self._Kl["Ks1"][0], self._Kl["Ks2"][0], e_v):
            ax = abs(x)
            if phi <= 0.0:
                a = math.copysign(ax ** zeta, x) if x else 0.0
                b = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
            else:
                a = math.copysign(ax ** zeta, x) if ax >= phi else x * wz
                b = min(max(x / phi, -1.0), 1.0)
            out.append(k1 * a + k2 * b)
        return out

    def step(self, t: float, h: float, inputs: dict) -> dict:
        """One sample t_k (a sampled block): returns τ_k, s_k, e_v,k, V_s,k, held over [t_k, t_k + h).

        The concerns in the order they act: the inputs; the stamps (hold when q̇_r belongs to the
        other side of an impact); the latency prediction; the memory policy at an impact (the
        block's memories, then a pre-impact d̂); the model terms; the sliding variable; the law's
        right-hand side; the torque (explicit, or the implicit solve of the uncontrolled
        coordinates); the outputs.
        """
        check_step(t, h)
        q, p, qdot_r, d_hat, ic = self._read_inputs(inputs)
        if self._reference_from_other_segment(inputs, ic):
            return self._hold(h)
        if self._horizon and self._issued:
            q, p = self._predict(q, p, h)
        if self._impacts.cross(ic):
            self._apply_policy()
        d_hat = self._estimate_for_sample(inputs, ic, d_hat)
        hs = h if self._h_prev is None else self._h_prev   # time since the previous committed sample
        # the m- and n-vectors are plain lists of floats from here on (numpy's per-call cost
        # dominates at this size); the element-wise operations are those of the array form
        ql, pl = q.tolist(), p.tolist()
        qd, grad, Mrows, Mdot_qd, W = self._model_terms(q, p, ql, pl)   # nominal q̇ = M⁻¹p, ∇_qH, M rows, ...
        p_r, p_r_held = self._reference_momentum(qd, qdot_r, Mrows)
        e_v, S_grad = self._momentum_error(pl, p_r, grad)
        s, Df = self._sliding(t, h, hs, e_v)
        Spdot_r, differenced = self._reference_momentum_rate(p_r, p_r_held, hs)
        sig_s, rhs = self._law_rhs(S_grad, Df, Spdot_r, s, d_hat)
        s = np.array(s)
        law = (S_grad, Df, Spdot_r, s, sig_s, d_hat)   # the terms, for record_terms only
        if self._all_controlled or not differenced:
            tau = self._explicit_torque(rhs, law)
        else:
            tau = self._implicit_torque(q, qd, grad, Mrows, Mdot_qd, W, rhs, law)
        return self._commit_outputs(h, tau, s, e_v)

    # ------------------------------------------------------------------ the concerns of step
    def _read_inputs(self, inputs: dict):
        """(q, p, q̇_r, d̂, impact_count), checked; d̂ = 0 when not given."""
        n, m = self.n, self.m
        try:
            q = check_vector("q", inputs["q"], n)
            p = check_vector("p", inputs["p"], n)
            qdot_r = check_vector("qdot_r", inputs["qdot_r"], m)
        except KeyError as exc:
            raise InputError(f"missing input {exc.args[0]!r} (inputs: q, p, qdot_r, d_hat, impact_count)") from None
        d_hat = check_vector("d_hat", inputs["d_hat"], m) if "d_hat" in inputs else np.zeros(m)
        return q, p, qdot_r, d_hat, self._impacts.read(inputs)

    @staticmethod
    def _reference_from_other_segment(inputs: dict, ic: int) -> bool:
        """Stamp ``segment_r``: q̇_r is connected (>= 0) and belongs to the other side of an impact."""
        seg_r = int(inputs.get("segment_r", -1))
        return seg_r >= 0 and seg_r != ic

    def _hold(self, h: float) -> dict:
        """Hold τ and commit nothing; the next committed sample's time step spans the held one."""
        if self._h_prev is not None:
            self._h_prev += float(h)
        self._issue(self.outputs["tau"])
        return self.outputs

    def _estimate_for_sample(self, inputs: dict, ic: int, d_hat: np.ndarray) -> np.ndarray:
        """Stamp ``segment_e``: a d̂ computed before the impact (connected, >= 0, another segment)
        gets the memory policy at this sample (reset: 0, relabel: permuted, keep: as it is)."""
        P = self.params
        seg_e = int(inputs.get("segment_e", -1))
        if seg_e >= 0 and seg_e != ic and P.estimate_policy:
            policy = P.memory_policy
            return np.zeros(self.m) if policy == "reset" else (d_hat[self._perm] if policy == "relabel" else d_hat)
        return d_hat

    def _reference_momentum(self, qd: list, qdot_r: np.ndarray, Mrows: list):
        """(p_r = M q̇_r*, the p_r that ṗ_r differences), q̇_r* = q̇ with the controlled entries
        replaced by q̇_r. With uncontrolled coordinates u the differenced p_r holds q̇_u at its
        previous sample (their acceleration enters the law implicitly); commits q̇_u."""
        if self._all_controlled:
            qdot_star = qdot_r.tolist() if self._identity_order else qdot_r[self._inv_controlled].tolist()
            p_r = [sum(map(_mul, row, qdot_star)) for row in Mrows]
            return p_r, p_r
        u = self._u_list
        qdot_star = list(qd)
        qdot_u = [qdot_star[i] for i in u]
        for i, v in zip(self._ctrl_list, qdot_r.tolist()):
            qdot_star[i] = v
        p_r = [sum(map(_mul, row, qdot_star)) for row in Mrows]
        if self._qdu_prev is not None:
            for i, v in zip(u, self._qdu_prev):
                qdot_star[i] = v
            p_r_held = [sum(map(_mul, row, qdot_star)) for row in Mrows]
        else:
            p_r_held = p_r
        self._qdu_prev = qdot_u
        return p_r, p_r_held

    def _momentum_error(self, pl: list, p_r: list, grad: list):
        """(e_v = S (p - p_r), S ∇_qH); the first e_v of a segment becomes e_v(t0)."""
        dp = [a - b for a, b in zip(pl, p_r)]
        e_v, S_grad = (dp, grad) if self._S_is_identity else (self._apply_S(dp), self._apply_S(grad))
        if self._ev0 is None:
            self._ev0 = np.array(e_v)
        return e_v, S_grad

    def _sliding(self, t: float, h: float, hs: float, e_v: list):
        """(s, D_RL^(1-σ) f) at t_k, committing e_v and f to the fractional memories: s =
        D^-(1-σ)[e_v - e_v(t0)] + ∫ f dt; D_RL^(1-σ) f = the Caputo derivative plus f(t0)'s
        initial-value term averaged over [t_k, t_k + h) (module docstring)."""
        f_a = np.array(self._switching(e_v))
        if self._f0 is None:
            self._f0 = f_a
            self._t_seg = float(t)
        I_e = self._I.step(np.array([a - b for a, b in zip(e_v, self._ev0.tolist())]), hs)
        s = [a + b for a, b in zip(I_e.tolist(), self._J.step(f_a, hs).tolist())]
        ta = t - self._t_seg
        c0 = ((ta + h) ** self._sigma - ta ** self._sigma) / (h * self._gamma1s)
        Df = [a + b * c0 for a, b in zip(self._D.step(f_a, hs).tolist(), self._f0.tolist())]
        return s, Df

    def _reference_momentum_rate(self, p_r: list, p_r_held: list, hs: float):
        """(S ṗ_r, differenced): the backward difference of p_r over hs, 0 at the first sample of a
        segment (differenced False); commits p_r."""
        differenced = self._pr_prev is not None
        if not differenced:
            Spdot_r = [0.0] * self.m
        else:
            dpr = [(a - b) / hs for a, b in zip(p_r_held, self._pr_prev)]
            Spdot_r = dpr if self._S_is_identity else self._apply_S(dpr)
        self._pr_prev = p_r
        return Spdot_r, differenced

    def _law_rhs(self, S_grad: list, Df: list, Spdot_r: list, s: list, d_hat: np.ndarray):
        """(sig(s)^μ, S∇_qH - D^(1-σ)f + Sṗ_r - K_s3 s - K_s4 sig(s)^μ [- d̂ when use_estimate])."""
        P = self.params
        mu = P.mu
        sig_s = [math.copysign(abs(v) ** mu, v) if v else 0.0 for v in s]   # sig(s)^μ (control.sig)
        (k3, d3), (k4, d4) = self._Kl["Ks3"], self._Kl["Ks4"]
        if d3 and d4:   # diagonal gains: the whole right-hand side in one pass
            rhs = [a - b + c - g3 * x - g4 * y for a, b, c, g3, x, g4, y in zip(S_grad, Df, Spdot_r, k3, s, k4, sig_s)]
        else:
            Ks3, Ks4 = self._mul_list(self._Kl["Ks3"], s), self._mul_list(self._Kl["Ks4"], sig_s)
            rhs = [a - b + c - d - e for a, b, c, d, e in zip(S_grad, Df, Spdot_r, Ks3, Ks4)]
        if P.use_estimate:
            rhs = [a - b for a, b in zip(rhs, d_hat.tolist())]
        return sig_s, rhs

    def _explicit_torque(self, rhs: list, law: tuple) -> np.ndarray:
        """τ = B_a⁻¹ rhs (every coordinate controlled, or no ṗ_r yet in this segment)."""
        tau = self._Ba_inv @ np.array(rhs)
        if self.record_terms:
            self._record_law_terms(self._Ba_inv, law, np.zeros(self.m))
        return tau

    def _implicit_torque(self, q, qd: list, grad: list, Mrows: list, Mdot_qd, W, rhs: list, law: tuple) -> np.ndarray:
        """τ with the uncontrolled acceleration S M[:,u] q̈_u solved together with it:
        (B_a - S M[:,u] (M⁻¹B)[u,:]) τ = rhs - S M[:,u] (M⁻¹(∇_qH + Ṁq̇))_u (module docstring).

        q̈ = M⁻¹(ṗ - Ṁ q̇) with the nominal ṗ = Bτ - ∇_qH and Ṁ q̇ = Σ_k ∂M/∂q_k q̇_k q̇;
        (M⁻¹ X)[u] = (M⁻¹ E_u)ᵀ X (M symmetric), W = rows u of M⁻¹. One uncontrolled coordinate
        (RABBIT): Sherman-Morrison on the constant B_a⁻¹; several: np.linalg.solve.
        """
        m, u = self.m, self._u_list
        Mdot_qd, W = self._implicit_terms(q, qd, Mrows, Mdot_qd, W)
        gm = [a + b for a, b in zip(grad, Mdot_qd)]
        if len(u) == 1:
            w = W[0]
            SMu = [Mrows[i][u[0]] for i in self._S_pick] if self._S_pick is not None \
                else (self._S @ np.array(Mrows)[:, u[0]]).tolist()
            wB = [w[i] for i in self._B_pick] if self._B_pick is not None else \
                [sum(map(_mul, w, col)) for col in self._B_cols]
            tau = self._rank_one_solve(SMu, wB, rhs, sum(map(_mul, w, gm)))
        if len(u) != 1 or self.record_terms:   # (the terms only decompose tau: it is not recomputed)
            SMu = self._S @ np.array(Mrows)[:, u]
            Minv_u = np.array(W) @ np.column_stack([self._B, gm])
            A = self._SB - SMu @ Minv_u[:, :m]
            if len(u) != 1:
                tau = np.linalg.solve(A, np.array(rhs) - SMu @ Minv_u[:, m])
            if self.record_terms:
                self._record_law_terms(np.linalg.inv(A), law, -SMu @ Minv_u[:, m])
        return tau

    def _record_law_terms(self, Ainv, law: tuple, implicit) -> None:
        S_grad, Df, Spdot_r, s, sig_s, d_hat = law
        self._record_terms(Ainv, np.array(S_grad), -np.array(Df), np.array(Spdot_r), s, np.array(sig_s), d_hat,
                           implicit)

    def _commit_outputs(self, h: float, tau: np.ndarray, s: np.ndarray, e_v: list) -> dict:
        """The outputs of this sample (V_s = (sᵀs)^β); τ joins the issued torques (prediction)."""
        self._h_prev = float(h)
        self.outputs = {"tau": tau, "s": s, "e_v": np.array(e_v), "V_s": float(np.dot(s, s)) ** self.params.beta}
        self._issue(tau)
        return self.outputs

    def _issue(self, tau: np.ndarray) -> None:
        if self._horizon:
            self._issued.append(np.array(tau, dtype=float))
            del self._issued[:-self._horizon]

    def _predict(self, q: np.ndarray, p: np.ndarray, h: float):
        """(q, p) at t + horizon h: the nominal model under the issued, not yet applied torques (RK4)."""
        issued = self._issued   # fewer than horizon at the start: the actuator pipeline starts empty
        queue = [np.zeros(self.m)] * (self._horizon - len(issued)) + issued
        x = np.concatenate([q, p])
        rhs = self.model.rhs_fast
        B = self._B
        for tau in queue:
            f = (B @ tau).tolist()
            k1 = rhs(x.tolist(), f)
            k2 = rhs((x + 0.5 * h * k1).tolist(), f)
            k3 = rhs((x + 0.5 * h * k2).tolist(), f)
            k4 = rhs((x + h * k3).tolist(), f)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        n = self.n
        return x[:n], x[n:]

    def get_state(self) -> dict:
        return to_jsonable({"block": "fsmc", "I": self._I.get_state(), "D": self._D.get_state(),
                            "J": self._J.get_state(),
                            "ev0": None if self._ev0 is None else self._ev0,
                            "f0": None if self._f0 is None else self._f0, "t_seg": self._t_seg,
                            "pr_prev": None if self._pr_prev is None else self._pr_prev,
                            "qdu_prev": None if self._qdu_prev is None else self._qdu_prev,
                            "impact_count": self._impacts.count, "h_prev": self._h_prev,
                            "issued": self._issued, "outputs": self.outputs})

    def set_state(self, state: dict) -> None:
        if state.get("block") != "fsmc":
            raise StateError(f"state of block {state.get('block')!r} given to an fsmc")
        tau = np.array(state["outputs"]["tau"], dtype=float)
        if tau.shape != (self.m,):
            raise StateError(f"fsmc state has {tau.shape} torques, expected ({self.m},)")
        self._I.set_state(state["I"])
        self._D.set_state(state["D"])
        self._J.set_state(state["J"])
        self._ev0 = None if state["ev0"] is None else np.array(state["ev0"], dtype=float)
        self._f0 = None if state["f0"] is None else np.array(state["f0"], dtype=float)
        self._t_seg = state["t_seg"]
        self._pr_prev = None if state["pr_prev"] is None else [float(v) for v in state["pr_prev"]]
        self._qdu_prev = None if state.get("qdu_prev") is None else [float(v) for v in state["qdu_prev"]]
        self._impacts.count = state["impact_count"]
        self._h_prev = state["h_prev"]
        self._issued = [np.array(x, dtype=float) for x in state.get("issued", [])]
        o = state["outputs"]
        self.outputs = {"tau": tau, "s": np.array(o["s"], dtype=float), "e_v": np.array(o["e_v"], dtype=float),
                        "V_s": float(o["V_s"])}
