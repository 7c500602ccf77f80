"""Gait planners: desired trajectories for the controlled coordinates (a sampled block each).

    TwoLinkGait   time-indexed compass-gait step (blocks/gait/two_link.py, docs/equations.md §1a, §6)
    RabbitGait    virtual constraints on a phase variable (blocks/gait/rabbit.py, docs/rabbit_gait.md)

``make_gait(robot, **params)`` builds the gait of a robot by name; RabbitGait is imported lazily.
"""

from __future__ import annotations

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.blocks.gait.two_link import TwoLinkGait, TwoLinkGaitParams

GAITS = {"two_link": ("two_link", "TwoLinkGait", "TwoLinkGaitParams"),
         "rabbit": ("rabbit", "RabbitGait", "RabbitGaitParams")}


def gait_classes(robot: str):
    """(core class, parameter dataclass) of the gait of ``robot``."""
    if robot not in GAITS:
        raise ParameterError(f"robot = {robot!r} has no gait (known: {tuple(GAITS)})")
    import importlib
    mod_name, cls_name, par_name = GAITS[robot]
    mod = importlib.import_module(f"{__name__}.{mod_name}")
    return getattr(mod, cls_name), getattr(mod, par_name)


def make_gait(robot: str, **params):
    """The gait core of ``robot`` with its parameters (keyword overrides of its dataclass)."""
    cls, par = gait_classes(robot)
    return cls(par(**params))


def __getattr__(name):
    if name in ("RabbitGait", "RabbitGaitParams"):
        from fobiped_fmu.blocks.gait import rabbit
        return getattr(rabbit, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["TwoLinkGait", "TwoLinkGaitParams", "make_gait", "gait_classes", "RabbitGait", "RabbitGaitParams"]
