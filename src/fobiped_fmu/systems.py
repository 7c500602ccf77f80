"""Deprecated path, kept for one release (the README documented it): the FMU system of a scenario is
:mod:`fobiped_fmu.loop.fmu_system`."""

from fobiped_fmu.loop.fmu_system import check_scenario, system_from_scenario  # noqa: F401

__all__ = ["system_from_scenario", "check_scenario"]
