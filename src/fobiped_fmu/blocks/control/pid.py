"""Integer-order PID outer loop with the FOPID's ports: a drop-in replacement for the FOPID FMU.

For the controlled coordinates q_c (same ports as :class:`~fobiped_fmu.blocks.control.fopid.Fopid`):

    e_x   = q_c - q_c,d
    v     = Kp e_x + Kd ė_x + Ki ∫ e_x dt
    q̇_r  = q̇_c,d - v                (the block's output)

ė_x is the backward difference (e_x(t_k) - e_x(t_{k-1})) / h (0 on the first sample of a segment,
the Caputo convention of the FOPID) and ∫ e_x the trapezoid rule from the first sample: the α = 1
members of the FOPID's operator family (the fractional operators at α = 1).
ė_x is *not* taken from qdot_d (q̇ is not an input of the block): the derivative of the measured
error, as the FOPID's D^α. The core is the FOPID at α = 1 (one piece of code), with no ``alpha`` /
``method`` parameters; everything else (sampled block, feedthrough, impacts and memory policy
"keep" | "relabel" | "reset", FMU state) is the FOPID's, see its module docstring.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar

from fobiped_fmu.blocks.core import CHANNEL_INDEX, CHANNELS, GAIN, Range, check_ranges, params_from
from fobiped_fmu.errors import StateError
from fobiped_fmu.blocks.toolkit import DEFAULT_MEMORY_POLICY
from fobiped_fmu.blocks.control.fopid import Fopid, FopidParams


@dataclass(frozen=True)
class PidParams:
    """Parameters of the integer-order PID outer loop.

    Kp: proportional gain (1/s): scalar (times I), per-channel vector or m x m SPD matrix.
    Kd: gain of the backward-difference derivative of e_x (dimensionless), positive definite.
        Default 0.2, not the FOPID's 5: measured on the two-link paper case under Jacobi (one
        step of delay per feedthrough block), Kd = 5 falls at 0.019 s and Kd = 1 at 1.014 s,
        while Kd = 0.05, 0.2 and 0.5 walk the 10 s (9 impacts).
    Ki: gain of the trapezoid integral of e_x (1/s2), positive definite.
    memory_policy: what the derivative/integral memory does at an impact: "keep" | "relabel" | "reset".
    channels: number m of controlled coordinates.
    channel_perm: relabelling of the channels at an impact (0-based), the robot's ``channel_perm``.
    """

    Kp: Any = 40.0
    Kd: Any = 0.2
    Ki: Any = 15.0
    memory_policy: str = DEFAULT_MEMORY_POLICY
    channels: int = 2
    channel_perm: tuple = (1, 0)

    RANGES: ClassVar[dict[str, Range]] = {"Kp": GAIN, "Kd": GAIN, "Ki": GAIN, "channels": CHANNELS,
                                          "channel_perm": CHANNEL_INDEX}

    def as_fopid(self) -> FopidParams:
        """The equivalent FOPID parameters (α = 1); validates every field."""
        return FopidParams(alpha=1.0, **{f.name: getattr(self, f.name) for f in fields(self)})

    def __post_init__(self):
        fp = self.as_fopid()
        for name in ("Kp", "Kd", "Ki", "channel_perm"):  # frozen (tuples) as the FOPID holds them
            object.__setattr__(self, name, getattr(fp, name))
        check_ranges(self)


class Pid(Fopid):
    """PID outer loop (sampled block): inputs q, q_d, qdot_d, impact_count; outputs qdot_r, e_x."""

    def __init__(self, params: PidParams | None = None, **overrides):
        params = params_from(PidParams, params, overrides)
        super().__init__(params.as_fopid())
        self.params = params  # what the FMU exposes: no alpha, no method

    def get_state(self) -> dict:
        state = super().get_state()
        state["block"] = "pid"
        return state

    def set_state(self, state: dict) -> None:
        if state.get("block") != "pid":
            raise StateError(f"state of block {state.get('block')!r} given to a pid")
        super().set_state({**state, "block": "fopid"})


__all__ = ["Pid", "PidParams"]
