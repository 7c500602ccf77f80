"""The two robots of the paper as data: parameters (docs/equations.md §1a, §1b) and descriptions.

Conventions (both robots): robot frame x forward (walking direction), y up, stance foot at the
origin; absolute angles from the upward vertical, counter-clockwise positive, link direction
e(theta) = (-sin theta, cos theta); the ground is the line through the stance foot descending in +x
at the slope angle (walking downhill for slope > 0).

Two-link walker (compass gait, §1a): q = (q1, q2) = absolute angles of the stance and swing legs,
each measured along foot -> hip. a = foot -> leg COM, b = leg COM -> hip (Goswami), l = a + b,
point mass m_H at the hip, point-mass legs (no inertia about the COM). B = [[1, -1], [0, 1]] follows
from the actuated joints: ankle (angle q1) and hip (angle q2 - q1).

RABBIT (§1b, coordinates of Westervelt et al. 2007): q = (q31, q32, q41, q42, q1).
q1 = torso absolute angle (torso pointing up from the hip; leaning forward is q1 < 0);
q31, q32 = femur angle relative to the torso (absolute femur angle hip -> knee = q1 + q3i, so a
femur hanging straight down below an upright torso has q3i = pi); q41, q42 = tibia angle relative to
its femur (absolute tibia angle knee -> foot = q1 + q3i + q4i; a knee bent the human way, foot
behind the knee when walking in +x, has q4i < 0). With equal femur and tibia lengths the line
stance toe -> hip has absolute angle q1 + q31 + q41/2 + pi, so the phase variable
theta = pi - q1 - q31 - q41/2 is exactly the hip-to-toe angle measured clockwise from the vertical
(positive when the hip is ahead of the stance toe) and increases monotonically in forward walking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.blocks.robots.description import Joint, Link, PointMass, RobotDescription


def _p(default: float, unit: str, doc: str, bound: str = "positive"):
    """A parameter field: unit and meaning in the metadata; bound in positive | nonneg | slope."""
    return field(default=default, metadata={"unit": unit, "doc": doc, "bound": bound})


#: the range of a robot parameter by (unit, bound) of its field (blocks.core.Range; docs/ranges.md)
_UNIT_RANGES = {"m": (100.0, "a length (m)"), "kg": (1e4, "a mass (kg)"), "kg.m2": (1e4, "an inertia (kg.m2)"),
                "m/s2": (100.0, "an acceleration (m/s2)"), "1": (10.0, "a friction coefficient")}


def param_ranges(cls) -> dict:
    """``{field: Range}`` of a robot parameter dataclass, from each field's unit and bound
    (positive: (0, hi], nonneg: [0, hi], slope: (-pi/2, pi/2))."""
    from fobiped_fmu.blocks.core import Range
    out = {}
    for f in fields(cls):
        bound = f.metadata.get("bound", "positive")
        if bound == "slope":
            out[f.name] = Range(-0.5 * math.pi, 0.5 * math.pi, True, True, why="a ground slope (rad)")
        else:
            hi, why = _UNIT_RANGES[f.metadata["unit"]]
            out[f.name] = Range(0.0, hi, lo_open=bound == "positive", why=why)
    return out


def validate_params(params) -> None:
    """Raise ParameterError naming the first field outside its bound (then its range)."""
    for f in fields(params):
        v = getattr(params, f.name)
        bound = f.metadata.get("bound", "positive")
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ParameterError(f"{f.name} = {v!r} is not a number") from None
        if not math.isfinite(x):
            raise ParameterError(f"{f.name} = {v!r} is not finite")
        if bound == "positive" and not x > 0.0:
            raise ParameterError(f"{f.name} = {v!r} must be > 0 ({f.metadata['doc']})")
        if bound == "nonneg" and not x >= 0.0:
            raise ParameterError(f"{f.name} = {v!r} must be >= 0 ({f.metadata['doc']})")
        if bound == "slope" and not abs(x) < 0.5 * math.pi:
            raise ParameterError(f"{f.name} = {v!r} rad must be inside (-pi/2, pi/2)")
    from fobiped_fmu.blocks.core import check_ranges
    check_ranges(params)


@dataclass(frozen=True)
class TwoLinkParams:
    """Compass-gait walker, paper Table 1 (docs/equations.md §1a)."""

    a: float = _p(0.5, "m", "foot to leg centre of mass")
    b: float = _p(0.5, "m", "leg centre of mass to hip")
    m: float = _p(5.0, "kg", "mass of each leg")
    m_H: float = _p(10.0, "kg", "hip point mass")
    g: float = _p(9.81, "m/s2", "gravity")
    slope: float = _p(7.5 * math.pi / 180.0, "rad", "ground slope, downhill in +x", "slope")
    mu: float = _p(0.7, "1", "foot-ground friction coefficient (impact check)", "nonneg")

    def __post_init__(self):
        validate_params(self)


TwoLinkParams.RANGES = param_ranges(TwoLinkParams)  # blocks.core.ranges_of


@dataclass(frozen=True)
class RabbitParams:
    """RABBIT (docs/equations.md §1b table)."""

    L_torso: float = _p(0.625, "m", "torso length")
    L_femur: float = _p(0.4, "m", "femur length")
    L_tibia: float = _p(0.4, "m", "tibia length")
    m_torso: float = _p(12.0, "kg", "torso mass")
    m_femur: float = _p(6.8, "kg", "femur mass (each)")
    m_tibia: float = _p(3.2, "kg", "tibia mass (each)")
    I_torso: float = _p(1.33, "kg.m2", "torso inertia about its COM", "nonneg")
    I_femur: float = _p(0.47, "kg.m2", "femur inertia about its COM", "nonneg")
    I_tibia: float = _p(0.20, "kg.m2", "tibia inertia about its COM", "nonneg")
    c_torso: float = _p(0.24, "m", "torso COM above the hip", "nonneg")
    c_femur: float = _p(0.11, "m", "femur COM below the hip", "nonneg")
    c_tibia: float = _p(0.24, "m", "tibia COM below the knee", "nonneg")
    I_rotor: float = _p(0.83, "kg.m2", "reflected rotor inertia of each actuated joint", "nonneg")
    g: float = _p(9.81, "m/s2", "gravity")
    slope: float = _p(0.0, "rad", "ground slope, downhill in +x", "slope")
    mu: float = _p(0.7, "1", "foot-ground friction coefficient (impact check)", "nonneg")

    def __post_init__(self):
        validate_params(self)


RabbitParams.RANGES = param_ranges(RabbitParams)  # blocks.core.ranges_of


TWO_LINK = RobotDescription(
    name="two_link",
    coords=("q1", "q2"),
    params=("a", "b", "m", "m_H", "g", "slope"),
    links=(
        Link("stance_leg", "stance_foot", "hip", (1.0, 0.0), distal="a + b", com="a", mass="m"),
        Link("swing_leg", "hip", "swing_foot", (0.0, 1.0), distal="-(a + b)", com="-b", mass="m"),
    ),
    joints=(Joint("ankle", (1.0, 0.0)), Joint("hip", (-1.0, 1.0))),
    point_masses=(PointMass("hip", "m_H"),),
    delta_n=((0.0, 1.0), (1.0, 0.0)),
    swing_foot="swing_foot",
    hip="hip",
    controlled=(0, 1),
    channel_perm=(1, 0),
    phase=(1.0, 0.0),
    drawing=("stance_foot", "hip", "swing_foot"),
)

RABBIT = RobotDescription(
    name="rabbit",
    coords=("q31", "q32", "q41", "q42", "q1"),
    params=("L_torso", "L_femur", "L_tibia", "m_torso", "m_femur", "m_tibia", "I_torso", "I_femur",
            "I_tibia", "c_torso", "c_femur", "c_tibia", "I_rotor", "g", "slope"),
    links=(
        Link("stance_tibia", "stance_foot", "stance_knee", (1.0, 0.0, 1.0, 0.0, 1.0),
             distal="-L_tibia", com="c_tibia - L_tibia", mass="m_tibia", inertia="I_tibia"),
        Link("stance_femur", "stance_knee", "hip", (1.0, 0.0, 0.0, 0.0, 1.0),
             distal="-L_femur", com="c_femur - L_femur", mass="m_femur", inertia="I_femur"),
        Link("torso", "hip", "torso_top", (0.0, 0.0, 0.0, 0.0, 1.0),
             distal="L_torso", com="c_torso", mass="m_torso", inertia="I_torso"),
        Link("swing_femur", "hip", "swing_knee", (0.0, 1.0, 0.0, 0.0, 1.0),
             distal="L_femur", com="c_femur", mass="m_femur", inertia="I_femur"),
        Link("swing_tibia", "swing_knee", "swing_foot", (0.0, 1.0, 0.0, 1.0, 1.0),
             distal="L_tibia", com="c_tibia", mass="m_tibia", inertia="I_tibia"),
    ),
    joints=(
        Joint("stance_hip", (1.0, 0.0, 0.0, 0.0, 0.0), rotor="I_rotor"),
        Joint("swing_hip", (0.0, 1.0, 0.0, 0.0, 0.0), rotor="I_rotor"),
        Joint("stance_knee", (0.0, 0.0, 1.0, 0.0, 0.0), rotor="I_rotor"),
        Joint("swing_knee", (0.0, 0.0, 0.0, 1.0, 0.0), rotor="I_rotor"),
    ),
    point_masses=(),
    delta_n=((0.0, 1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0, 0.0),
             (0.0, 0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 1.0)),
    swing_foot="swing_foot",
    hip="hip",
    controlled=(0, 1, 2, 3),
    channel_perm=(1, 0, 3, 2),
    phase=(-1.0, 0.0, -0.5, 0.0, -1.0),
    phase_offset=math.pi,
    drawing=("stance_foot", "stance_knee", "hip", "torso_top", "hip", "swing_knee", "swing_foot"),
)

DESCRIPTIONS = {"two_link": (TWO_LINK, TwoLinkParams), "rabbit": (RABBIT, RabbitParams)}

#: the plant's default initial coordinates per robot: two-link just after an impact of the paper's
#: gait (q1 = 12.5 deg, q2 = -27.5 deg); RABBIT standing on a straight stance leg, swing foot
#: lifted behind
DEFAULT_Q0 = {
    "two_link": (math.radians(12.5), math.radians(-27.5)),
    "rabbit": (math.pi, math.pi - 0.1, 0.0, -0.3, 0.0),
}
