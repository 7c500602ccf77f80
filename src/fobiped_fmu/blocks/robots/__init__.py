"""Robot models of fobiped_fmu: planar bipeds described as data (docs/equations.md §1).

    two_link(**overrides) -> RobotModel       compass-gait walker (§1a), e.g. two_link(a=0.6, b=0.4)
    rabbit(**overrides)   -> RobotModel       five-link RABBIT (§1b)
    get_robot(name, **overrides)              name in {"two_link", "rabbit"}

A description (blocks/robots/descriptions.py) is derived once, symbolically, by scripts/derive_robots.py
into plain-Python modules in blocks/robots/_generated (math only); the parameters stay symbols there and
are bound at build time, so every physical parameter can be overridden here. No sympy at run time.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import NamedTuple

import numpy as np

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.blocks.robots.description import Joint, Link, PointMass, RobotDescription, description_hash
from fobiped_fmu.blocks.robots.descriptions import DESCRIPTIONS, RABBIT, TWO_LINK, RabbitParams, TwoLinkParams
from fobiped_fmu.blocks.robots.model import ImpactResult, RobotModel

ROBOTS = tuple(DESCRIPTIONS)


def get_robot(name: str, params=None, **overrides) -> RobotModel:
    """Build the named robot; ``params`` (its parameter dataclass) and/or keyword overrides."""
    if name not in DESCRIPTIONS:
        raise ParameterError(f"robot = {name!r} is not one of {ROBOTS}")
    desc, cls = DESCRIPTIONS[name]
    if params is None:
        params = cls()
    elif not isinstance(params, cls):
        raise ParameterError(f"params = {params!r} is not a {cls.__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ParameterError(f"{name}: unknown parameter(s) {unknown}; known: {sorted(known)}")
    if overrides:
        params = dataclasses.replace(params, **overrides)
    generated = importlib.import_module(f"{__name__}._generated.{name}")
    return RobotModel(desc, params, generated)


class NominalModel(NamedTuple):
    """A controller's nominal robot model and the matrices it uses (float arrays)."""

    model: RobotModel
    S: np.ndarray  # (m, n) selection of the controlled coordinates
    B: np.ndarray  # (n, m) input matrix
    Ba: np.ndarray  # (m, m) S B
    perm: list  # channel_perm as ints (relabelling at an impact)


def nominal_model(robot: str, robot_params=(), model: RobotModel | None = None) -> NominalModel:
    """``model`` (already built) or ``get_robot(robot, **dict(robot_params))``, with S, B, Ba = S B
    and the channel permutation (the FSMC and the adaptive estimator)."""
    if model is None:
        model = get_robot(robot, **dict(robot_params))
    S = np.asarray(model.S, dtype=float)
    B = np.asarray(model.B, dtype=float)
    return NominalModel(model, S, B, S @ B, [int(i) for i in model.channel_perm])


def two_link(params: TwoLinkParams | None = None, **overrides) -> RobotModel:
    """Compass-gait walker (docs/equations.md §1a); overrides: a, b, m, m_H, g, slope, mu."""
    return get_robot("two_link", params, **overrides)


def rabbit(params: RabbitParams | None = None, **overrides) -> RobotModel:
    """RABBIT (docs/equations.md §1b); overrides: any RabbitParams field."""
    return get_robot("rabbit", params, **overrides)


__all__ = ["two_link", "rabbit", "get_robot", "nominal_model", "NominalModel", "RobotModel", "ImpactResult", "TwoLinkParams",
           "RabbitParams", "RobotDescription", "Link", "Joint", "PointMass", "description_hash",
           "TWO_LINK", "RABBIT", "ROBOTS"]
