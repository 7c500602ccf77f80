"""FOPID outer loop: the fractional PID filter (docs/equations.md §2, paper [eq:f_pid_filter]).

For the controlled coordinates q_c (two-link walker: q; RABBIT: the four actuated joints):

    e_x   = q_c - q_c,d
    v     = Kp e_x + Kd D^α e_x + Ki D^-α e_x
    q̇_r  = q̇_c,d - v                (reference velocity, the block's output)

D^α is the Caputo derivative (it subtracts e_x(t0), the first sample of a segment), D^-α the
Riemann-Liouville integral, both from ``fobiped_fmu.blocks.fractional`` (L1 / product trapezoid, "soe" or
"full" memory). Departure from the print (docs/equations.md §2): the paper sets e_v = x2 - v, positive
feedback; here q̇_r = q̇_d - v, so that with q̇ = q̇_r the error obeys
ė_x + Kd D^α e_x + Kp e_x + Ki D^-α e_x = 0, stable for positive gains.

α = 1 is accepted as the integer-order limit (classical PID): D^1 is the backward difference and
D^-1 the trapezoid integral, the α → 1 limits of the L1 and product-trapezoid schemes.

Discrete time (docs/architecture.md): a sampled block. ``step(t_k, h, u_k)`` samples e_x(t_k),
commits it to the operators' memory and returns q̇_r(t_k), held over [t_k, t_k + h). The operators
are stepped with the previous step's h (the time since the previous sample).

Impacts (§5): when ``impact_count`` changes, before the new sample, the memory policy is applied:
"keep" (histories stay with the joint role), "relabel" (``permute_channels(channel_perm)`` on both
operators: the history follows the physical joint), "reset" (both operators restart; the new sample
becomes the Caputo initial value).

For engines that step blocks in parallel (docs/equations.md §8; departures from the print, each off
with its parameter at its "printed" value):

* derivative filter (``Tf`` > 0): the derivative term Kd D^α e_x goes through a first-order
  low-pass T_f ẏ + y = Kd D^α e_x (backward Euler on the samples, y = 0 at a segment start), the
  realisable form of every practical PID's D term. Without it the inner loop's S ṗ_r differences
  Kd D^α e_x, a D^(1+α) of the measured angle whose per-sample gain Kd h^(1-α)/Γ(2-α) ≈ 0.98 puts
  the loop on the edge of instability at one sample of delay (measured: the Jacobi run falls);
* stamps: ``segment_d`` and ``t_d`` (the gait's ``segment`` and ``t_sample``). When connected
  (segment_d >= 0), a sample whose q_d belongs to another segment than q (segment_d !=
  impact_count: the gait's outputs are older than the impact) is not used: the block holds its
  outputs and commits nothing (the next sample is taken h later). q_d is corrected for its age:
  q_d + (t - t_d) q̇_d (zero under Gauss-Seidel, h under Jacobi). segment_d = -1 (the start value:
  not connected) trusts q_d as current and follows impact_count alone (the printed block).
* output ``segment``: the impact count of the sample the outputs were computed from (the FSMC's
  stamp).
"""

from __future__ import annotations

import math

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fobiped_fmu.blocks.toolkit import (DEFAULT_MEMORY_POLICY, ImpactBoundary, check_channels, check_memory_policy, check_method,
                      check_perm, diag_or_matrix, freeze, mul_gain)
from fobiped_fmu.blocks.core import Port, check_step, check_vector, gain_matrix, params_from, to_jsonable
from fobiped_fmu.blocks.core import (ANGLE, CHANNEL_INDEX, CHANNELS, COUNT, GAIN, ORDER, STAMP, TIME, VELOCITY, Range,
                                     check_ranges)
from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.blocks.fractional import CaputoDerivative, RiemannLiouvilleIntegral


def check_order(name: str, value: Any) -> float:
    """An order in (0, 1] (1 = integer order)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} is not a number") from None
    if not (math.isfinite(v) and 0.0 < v <= 1.0):
        raise ParameterError(f"{name} = {value!r} is outside (0, 1]")
    return v


@dataclass(frozen=True)
class FopidParams:
    """Parameters of the FOPID outer loop.

    alpha: order α of D^α and D^-α, in (0, 1]; 1 gives the classical PID (dimensionless).
    Kp: proportional gain (1/s): scalar (times I), per-channel vector or m x m SPD matrix.
    Kd: gain of D^α e_x (s^(α-1)): scalar, vector or matrix, positive definite.
    Ki: gain of D^-α e_x (s^(-α-1)): scalar, vector or matrix, positive definite.
    method: "soe" (sum-of-exponentials memory, constant cost) or "full" (full-memory reference).
    memory_policy: what the operators' memory does at an impact: "keep" | "relabel" | "reset".
    channels: number m of controlled coordinates.
    channel_perm: relabelling of the channels at an impact (0-based), the robot's ``channel_perm``.
    Tf: time constant of the derivative filter (s, >= 0); 0 = the printed law (no filter).
    """

    alpha: float = 0.75
    Kp: Any = 40.0
    Kd: Any = 5.0
    Ki: Any = 15.0
    method: str = "soe"
    memory_policy: str = DEFAULT_MEMORY_POLICY
    channels: int = 2
    channel_perm: tuple = (1, 0)
    Tf: float = 0.0

    RANGES: ClassVar[dict[str, Range]] = {
        "alpha": ORDER, "Kp": GAIN, "Kd": GAIN, "Ki": GAIN, "channels": CHANNELS, "channel_perm": CHANNEL_INDEX,
        "Tf": Range(0.0, 10.0, why="a filter time constant (s); 0 = no filter"),
    }

    def __post_init__(self):
        try:
            tf = float(self.Tf)
        except (TypeError, ValueError):
            raise ParameterError(f"Tf = {self.Tf!r} is not a number") from None
        if not (math.isfinite(tf) and 0.0 <= tf <= 10.0):
            raise ParameterError(f"Tf = {self.Tf!r} is outside [0, 10] s")
        for name in ("Kp", "Kd", "Ki", "channel_perm"):
            object.__setattr__(self, name, freeze(getattr(self, name)))
        check_order("alpha", self.alpha)
        check_method("method", self.method)
        check_memory_policy("memory_policy", self.memory_policy)
        m = check_channels("channels", self.channels)
        check_perm("channel_perm", self.channel_perm, m)
        for name in ("Kp", "Kd", "Ki"):
            gain_matrix(name, getattr(self, name), m)
        check_ranges(self)


class Fopid:
    """FOPID outer loop (sampled block): inputs q, q_d, qdot_d, impact_count; outputs qdot_r, e_x."""

    #: attributes set at construction only (blocks.core.checkpoint does not copy them)
    _CONFIG = frozenset(('params', 'm', '_perm', '_gains', '_diag_lists', '_Tf', 'feedthrough'))

    def __init__(self, params: FopidParams | None = None, **overrides):
        params = params_from(FopidParams, params, overrides)
        self.params = params
        m = self.m = int(params.channels)
        self._perm = list(params.channel_perm)
        self._gains = {name: diag_or_matrix(gain_matrix(name, getattr(params, name), m))
                       for name in ("Kp", "Kd", "Ki")}
        self._diag_lists = (tuple(self._gains[k][0].tolist() for k in ("Kp", "Kd", "Ki"))
                            if all(self._gains[k][1] for k in ("Kp", "Kd", "Ki")) else None)
        self._D = CaputoDerivative(params.alpha, channels=m, method=params.method)   # alpha = 1: backward difference
        self._I = RiemannLiouvilleIntegral(params.alpha, channels=m, method=params.method)   # alpha = 1: trapezoid
        self._impacts = ImpactBoundary(params.memory_policy, self._perm, (self._D, self._I))
        self._Tf = float(params.Tf)
        self.feedthrough = {"qdot_r": ("q", "q_d", "qdot_d", "segment_d", "t_d"),
                            "e_x": ("q", "q_d", "qdot_d", "segment_d", "t_d"), "segment": ("impact_count", "segment_d")}
        self.reset()

    # ------------------------------------------------------------------ ports
    def input_ports(self) -> list[Port]:
        m = self.m
        return [Port("q", m, "Real", "rad", "controlled joint coordinates q_c", range=ANGLE),
                Port("q_d", m, "Real", "rad", "desired joint coordinates q_c,d", range=ANGLE),
                Port("qdot_d", m, "Real", "rad/s", "desired joint velocities", range=VELOCITY),
                Port("impact_count", 0, "Integer", "", "number of impacts so far (plant)", range=COUNT),
                Port("segment_d", 0, "Integer", "", "stamp of q_d: the gait's segment (-1: not connected)", -1,
                     range=STAMP),
                Port("t_d", 0, "Real", "s", "stamp of q_d: the gait's t_sample (used when segment_d >= 0)",
                     range=TIME)]

    def output_ports(self) -> list[Port]:
        m = self.m
        return [Port("qdot_r", m, "Real", "rad/s", "reference velocity qdot_d - (Kp e + Kd D^a e + Ki D^-a e)"),
                Port("e_x", m, "Real", "rad", "position error q_c - q_c,d"),
                Port("segment", 0, "Integer", "", "stamp: impact count of the sample qdot_r was computed from")]

    # ------------------------------------------------------------------ protocol
    def reset(self) -> None:
        self._D.reset()
        self._I.reset()
        self._impacts.reset()
        self._h_prev = None
        self._y = None               # derivative filter state (None at a segment start)
        self.outputs = {"qdot_r": np.zeros(self.m), "e_x": np.zeros(self.m), "segment": 0}

    def _apply_policy(self) -> None:
        policy = self.params.memory_policy
        if policy == "reset":
            self._h_prev = None
            self._y = None
        if policy == "relabel" and self._y is not None:
            self._y = self._y[self._perm]

    _mul = staticmethod(mul_gain)

    def step(self, t: float, h: float, inputs: dict) -> dict:
        check_step(t, h)
        m = self.m
        try:
            q = check_vector("q", inputs["q"], m)
            q_d = check_vector("q_d", inputs["q_d"], m)
            qdot_d = check_vector("qdot_d", inputs["qdot_d"], m)
        except KeyError as exc:
            raise InputError(f"missing input {exc.args[0]!r} (inputs: q, q_d, qdot_d, impact_count)") from None
        ic = self._impacts.read(inputs)
        seg_d = int(inputs.get("segment_d", -1))
        if seg_d >= 0:
            if seg_d != ic:          # q_d is older than the impact: hold, commit nothing
                if self._h_prev is not None:
                    self._h_prev += float(h)
                return self.outputs
            age = t - float(inputs.get("t_d", t))
            if age != 0.0:
                q_d = q_d + age * qdot_d
        if self._impacts.cross(ic):
            self._apply_policy()
        hs = h if self._h_prev is None else self._h_prev
        e = q - q_d
        De = self._D.step(e, hs)
        Ie = self._I.step(e, hs)
        g = self._gains
        if self._diag_lists is not None:   # diagonal gains on plain floats (the same operations as below)
            kp, kd, ki = self._diag_lists
            d_term = [a * b for a, b in zip(kd, De.tolist())]
            if self._Tf > 0.0:
                Tf = self._Tf
                if self._y is not None:
                    d_term = [(Tf * a + hs * b) / (Tf + hs) for a, b in zip(self._y.tolist(), d_term)]
                self._y = np.array(d_term)
            qdot_r = np.array([c - (a1 * x + y + a3 * z) for c, a1, x, y, a3, z
                               in zip(qdot_d.tolist(), kp, e.tolist(), d_term, ki, Ie.tolist())])
            self._h_prev = float(h)
            self.outputs = {"qdot_r": qdot_r, "e_x": e, "segment": ic}
            return self.outputs
        d_term = self._mul(g["Kd"], De)
        if self._Tf > 0.0:           # T_f y' + y = Kd D^a e (backward Euler), y = 0 at a segment start
            y = d_term if self._y is None else (self._Tf * self._y + hs * d_term) / (self._Tf + hs)
            self._y = d_term = y
        v = self._mul(g["Kp"], e) + d_term + self._mul(g["Ki"], Ie)
        self._h_prev = float(h)
        self.outputs = {"qdot_r": qdot_d - v, "e_x": e, "segment": ic}
        return self.outputs

    def get_state(self) -> dict:
        return to_jsonable({"block": "fopid", "D": self._D.get_state(), "I": self._I.get_state(),
                            "impact_count": self._impacts.count, "h_prev": self._h_prev, "y": self._y,
                            "outputs": self.outputs})

    def set_state(self, state: dict) -> None:
        if state.get("block") != "fopid":
            raise StateError(f"state of block {state.get('block')!r} given to a fopid")
        qr = np.array(state["outputs"]["qdot_r"], dtype=float)
        if qr.shape != (self.m,):
            raise StateError(f"fopid state has {qr.shape} outputs, expected ({self.m},)")
        self._D.set_state(state["D"])
        self._I.set_state(state["I"])
        self._impacts.count = state["impact_count"]
        self._h_prev = state["h_prev"]
        y = state.get("y")
        self._y = None if y is None else np.array(y, dtype=float)
        self.outputs = {"qdot_r": qr, "e_x": np.array(state["outputs"]["e_x"], dtype=float),
                        "segment": int(state["outputs"].get("segment", 0))}
