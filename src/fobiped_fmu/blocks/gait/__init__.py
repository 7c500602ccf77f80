"""Gait planners: desired trajectories for the controlled coordinates (a sampled block each).

    TwoLinkGait   time-indexed compass-gait step (blocks/gait/two_link.py, docs/equations.md §1a, §6)
    RabbitGait    virtual constraints on a phase variable (blocks/gait/rabbit.py, docs/rabbit_gait.md)

The gait of a robot by name: ``fobiped_fmu.blocks.catalogue.block_for("gait", robot).build(robot, params)``.
RabbitGait is imported lazily.
"""

from __future__ import annotations

from fobiped_fmu.blocks.gait.two_link import TwoLinkGait, TwoLinkGaitParams


def __getattr__(name):
    if name in ("RabbitGait", "RabbitGaitParams"):
        from fobiped_fmu.blocks.gait import rabbit
        return getattr(rabbit, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["TwoLinkGait", "TwoLinkGaitParams", "RabbitGait", "RabbitGaitParams"]
