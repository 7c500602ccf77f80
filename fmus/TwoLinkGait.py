# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU TwoLinkGait: Time-indexed gait planner of the two-link walker (docs/equations.md §6)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class TwoLinkGait(base.CoreSlave):
    """Time-indexed gait planner of the two-link walker (docs/equations.md §6)."""

    factory = factory_for("TwoLinkGait")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'impact_count': 0,
        'last_impact_time': 0.0,
    }
