"""Fractional-calculus disturbance estimator (docs/equations.md §4, paper [eq:frac_est_dis]).

    d̂ = (1/ρ) [ ∫ (K_s3 s + K_s4 sig(s)^μ) dt + D^(1-σ) s ],   ρ > 0

With the inner loop of §3 the closed loop is D^(1-σ) ṡ = -K_s3 s - K_s4 sig(s)^μ + S d - d̂; with
s(t0) = 0, integrating gives ρ d̂ = ∫ (S d - d̂) dt: d̂ is S d through the first-order lag
1/(1 + ρ ς) (ς the Laplace variable).

Discrete time: an integrating block. ``step(t_k, h, {s: s_k})`` commits s_k to the memory of the
Caputo derivative D^(1-σ) (``fobiped_fmu.blocks.fractional``) and of the trapezoid integral, and returns
d̂_(k+1) = (1/ρ)[∫_t0^t_k (...) dt + D^(1-σ)s (t_k)]: the estimate built from the samples up to t_k,
output at t_(k+1) (the one-sample delay of docs/architecture.md). Before the first step d̂ = 0.

Impacts (§5), applied before the new sample when ``impact_count`` changes: "keep" (nothing),
"relabel" (``permute_channels(channel_perm)`` on the derivative's history and the integral),
"reset" (both restart, so d̂ restarts from 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fobiped_fmu.blocks.toolkit import (DEFAULT_MEMORY_POLICY, ImpactBoundary, check_channels, check_memory_policy, check_method,
                      check_perm, diag_or_matrix, freeze, sig)
from fobiped_fmu.blocks.core import Port, check_step, check_vector, gain_matrix, params_from, require_open_unit, require_positive, to_jsonable
from fobiped_fmu.blocks.core import CHANNEL_INDEX, CHANNELS, COUNT, GAIN, OPEN_UNIT, SLIDING, Range, check_ranges
from fobiped_fmu.blocks.control.fsmc import FsmcParams
from fobiped_fmu.errors import InputError, StateError
from fobiped_fmu.blocks.fractional import CaputoDerivative, RiemannLiouvilleIntegral


@dataclass(frozen=True)
class FractionalEstimatorParams:
    """Parameters of the fractional estimator.

    rho: time constant ρ > 0 of the lag from S d to d̂ (s).
    sigma: order σ in (0, 1) (the same as the FSMC's: the estimator uses D^(1-σ)).
    mu: exponent μ in (0, 1) of sig(s)^μ (the FSMC's).
    Ks3, Ks4: the FSMC's gains K_s3, K_s4 (scalar, vector or SPD matrix).
    channels: number m of channels (controlled joints).
    channel_perm: relabelling at an impact (0-based), the robot's ``channel_perm``.
    memory_policy: "keep" | "relabel" | "reset".
    method: fractional operator memory, "soe" or "full".
    """

    rho: float = 0.1
    sigma: float = 0.85
    mu: float = 0.75
    Ks3: Any = 15.0
    Ks4: Any = 10.0
    channels: int = 2
    channel_perm: tuple = (1, 0)
    memory_policy: str = DEFAULT_MEMORY_POLICY
    method: str = "soe"

    RANGES: ClassVar[dict[str, Range]] = {
        "rho": Range(1e-6, 1e3, why="a time constant (s)"), "sigma": FsmcParams.RANGES["sigma"], "mu": OPEN_UNIT,
        "Ks3": GAIN, "Ks4": GAIN, "channels": CHANNELS, "channel_perm": CHANNEL_INDEX,
    }

    def __post_init__(self):
        for name in ("Ks3", "Ks4", "channel_perm"):
            object.__setattr__(self, name, freeze(getattr(self, name)))
        require_positive("rho", self.rho)
        require_open_unit("sigma", self.sigma)
        require_open_unit("mu", self.mu)
        m = check_channels("channels", self.channels)
        check_perm("channel_perm", self.channel_perm, m)
        check_memory_policy("memory_policy", self.memory_policy)
        check_method("method", self.method)
        for name in ("Ks3", "Ks4"):
            gain_matrix(name, getattr(self, name), m)
        check_ranges(self)


class FractionalEstimator:
    """Fractional estimator (integrating block): inputs s (m), impact_count; output d_hat (m)."""

    #: attributes set at construction only (blocks.core.checkpoint does not copy them)
    _CONFIG = frozenset(('params', 'm', '_perm', '_K3', '_K4', '_K34', 'feedthrough'))

    @staticmethod
    def lag_rate(params) -> float:
        """The rate (1/s) of the first-order lag this estimator is: 1/rho (docs/equations.md §4);
        ``params``: a scenario's [estimator_params] (defaults for what it leaves out)."""
        return 1.0 / float(params.get("rho", FractionalEstimatorParams.rho))

    feedthrough: dict = {"d_hat": ()}

    def __init__(self, params: FractionalEstimatorParams | None = None, **overrides):
        params = params_from(FractionalEstimatorParams, params, overrides)
        self.params = params
        m = self.m = int(params.channels)
        self._perm = list(params.channel_perm)
        self._K3 = diag_or_matrix(gain_matrix("Ks3", params.Ks3, m))
        self._K4 = diag_or_matrix(gain_matrix("Ks4", params.Ks4, m))
        self._K34 = (self._K3[0].tolist(), self._K4[0].tolist())   # used when both are diagonal
        self._D = CaputoDerivative(1.0 - params.sigma, channels=m, method=params.method)
        self._J = RiemannLiouvilleIntegral(1.0, channels=m)   # the trapezoid integral
        self._impacts = ImpactBoundary(params.memory_policy, self._perm, (self._D, self._J))
        self.feedthrough = {"d_hat": ()}
        self.reset()

    def input_ports(self) -> list[Port]:
        return [Port("s", self.m, "Real", "", "sliding variable (FSMC)", range=SLIDING),
                Port("impact_count", 0, "Integer", "", "number of impacts so far (plant)", range=COUNT)]

    def output_ports(self) -> list[Port]:
        return [Port("d_hat", self.m, "Real", "N.m", "estimate of the disturbance in the sliding dynamics, P d"),
                Port("segment", 0, "Integer", "", "stamp: impact count of the sample d_hat was computed from")]

    def reset(self) -> None:
        self._D.reset()
        self._J.reset()
        self._impacts.reset()
        self._h_prev = None
        self.outputs = {"d_hat": np.zeros(self.m), "segment": 0}

    def _apply_policy(self) -> None:
        if self.params.memory_policy == "reset":
            self._h_prev = None

    def step(self, t: float, h: float, inputs: dict) -> dict:
        check_step(t, h)
        try:
            s = check_vector("s", inputs["s"], self.m)
        except KeyError:
            raise InputError("missing input 's' (inputs: s, impact_count)") from None
        ic = self._impacts.read(inputs)
        if self._impacts.cross(ic):
            self._apply_policy()
        hs = h if self._h_prev is None else self._h_prev
        g3, d3 = self._K3
        g4, d4 = self._K4
        if d3 and d4:   # diagonal gains on plain floats: K3 s + K4 sig(s)^mu element by element
            mu = self.params.mu
            g = np.array([a * x + b * (math.copysign(abs(x) ** mu, x) if x else 0.0)
                          for a, b, x in zip(self._K34[0], self._K34[1], s.tolist())])
        else:
            ss = sig(s, self.params.mu)
            g = (g3 * s if d3 else g3 @ s) + (g4 * ss if d4 else g4 @ ss)
        d_hat = (self._J.step(g, hs) + self._D.step(s, hs)) / self.params.rho
        self._h_prev = float(h)
        self.outputs = {"d_hat": d_hat, "segment": ic}
        return self.outputs

    def get_state(self) -> dict:
        return to_jsonable({"block": "fractional_estimator", "D": self._D.get_state(), "J": self._J.get_state(),
                            "impact_count": self._impacts.count, "h_prev": self._h_prev,
                            "outputs": self.outputs})

    def set_state(self, state: dict) -> None:
        if state.get("block") != "fractional_estimator":
            raise StateError(f"state of block {state.get('block')!r} given to a fractional estimator")
        d = np.array(state["outputs"]["d_hat"], dtype=float)
        if d.shape != (self.m,):
            raise StateError(f"estimator state has {d.shape} outputs, expected ({self.m},)")
        self._D.set_state(state["D"])
        self._J.set_state(state["J"])
        self._impacts.count = state["impact_count"]
        self._h_prev = state["h_prev"]
        self.outputs = {"d_hat": d, "segment": int(state["outputs"].get("segment", 0))}
