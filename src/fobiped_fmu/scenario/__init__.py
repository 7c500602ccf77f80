"""Layer 2, scenario files: TOML -> a validated :class:`Scenario` (the format, every key and its range,
is the docstring of :mod:`fobiped_fmu.scenario.file`)."""

from fobiped_fmu.scenario.file import (Scenario, list_scenarios, load_scenario,  # noqa: F401
                                       require_closed_loop, require_scenario, resolve_scenario, scenarios_dir)

__all__ = ["Scenario", "list_scenarios", "load_scenario", "resolve_scenario", "require_scenario",
           "require_closed_loop", "scenarios_dir"]
