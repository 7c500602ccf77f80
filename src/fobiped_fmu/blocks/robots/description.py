"""Planar bipeds described as data (docs/equations.md §1).

A robot is a tree of straight rigid links rooted at the stance foot, which is pinned at the origin
of the robot frame (world x forward, y up). Every angle is absolute, measured from the upward
vertical, counter-clockwise positive; a link's unit direction is ``e(theta) = (-sin theta, cos theta)``.
Each link is attached at a named point (its *proximal* point) and ends at a named *distal* point:

    r_distal = r_proximal + distal * e(theta_link),     r_com = r_proximal + com * e(theta_link)
    theta_link = angle . q + angle_offset                 (a linear function of the coordinates q)

``distal`` and ``com`` are signed offsets along the link's direction, given (like masses and
inertias) as expressions in the robot's parameter names, so the derivation keeps the parameters as
symbols. Absolute-angle coordinates (two-link walker) and relative-angle coordinates (RABBIT) are both
expressed through the ``angle`` coefficient vectors.

Joints are relative angles (also linear in q); an actuated joint contributes the column of B that
maps its torque to generalised forces (B[:, j] = d(joint angle)/dq), and a joint may carry a
reflected rotor inertia entering the kinetic energy as ``1/2 I_rotor (d joint angle/dt)^2``.
Point masses sit at named points. The relabelling ``Delta_n`` (q+ = Delta_n q-), the swing-foot and
hip point names, the controlled coordinates, the channel permutation and the phase variable
``theta = phase . q + phase_offset`` complete the description.

The description hash (:func:`description_hash`) covers everything the symbolic derivation uses, not
the default parameter values, which stay overridable at run time.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class Link:
    """One straight rigid link.

    name: label (unique). proximal: name of the point it hangs from ("stance_foot" is the root).
    distal_point: name given to its far end. angle: coefficients of q in its absolute angle (rad/rad).
    angle_offset: constant part of the absolute angle (rad).
    distal, com: signed offsets (m) along e(theta) from the proximal point, as parameter expressions.
    mass (kg) and inertia (kg m^2, about the COM) as parameter expressions ("0" for none).
    """

    name: str
    proximal: str
    distal_point: str
    angle: tuple[float, ...]
    distal: str
    com: str
    mass: str
    inertia: str = "0"
    angle_offset: float = 0.0


@dataclass(frozen=True)
class Joint:
    """A relative (or ground) joint: angle = coefficients . q (rad).

    actuated: its torque (N m) is an input (a column of B). rotor: reflected rotor inertia (kg m^2)
    as a parameter expression, "0" for none.
    """

    name: str
    angle: tuple[float, ...]
    actuated: bool = True
    rotor: str = "0"


@dataclass(frozen=True)
class PointMass:
    """A point mass (kg, parameter expression) located at a named point."""

    point: str
    mass: str


@dataclass(frozen=True)
class RobotDescription:
    """Everything that distinguishes one planar biped from another (see the module docstring).

    params: parameter names in the order the generated code receives them.
    gravity, slope: names of the gravity (m/s^2) and ground-slope (rad, positive = downhill in +x)
    parameters. coords: names of the coordinates q.
    """

    name: str
    coords: tuple[str, ...]
    params: tuple[str, ...]
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    point_masses: tuple[PointMass, ...]
    delta_n: tuple[tuple[float, ...], ...]
    swing_foot: str
    hip: str
    controlled: tuple[int, ...]
    channel_perm: tuple[int, ...]
    phase: tuple[float, ...]
    phase_offset: float = 0.0  # rad
    gravity: str = "g"
    slope: str = "slope"
    drawing: tuple[str, ...] = field(default=())  # point names of the stick figure, in drawing order

    @property
    def n(self) -> int:
        return len(self.coords)

    @property
    def m(self) -> int:
        return sum(1 for j in self.joints if j.actuated)

    def point_names(self) -> tuple[str, ...]:
        return ("stance_foot",) + tuple(link.distal_point for link in self.links)


def _canonical(obj: Any) -> Any:
    if isinstance(obj, float):
        return repr(obj)
    if isinstance(obj, dict):
        return {k: _canonical(v) for k, v in sorted(obj.items())}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    return obj


def description_hash(desc: RobotDescription) -> str:
    """SHA-256 (first 16 hex digits) of the canonical JSON of the description's structure."""
    text = json.dumps(_canonical(asdict(desc)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
