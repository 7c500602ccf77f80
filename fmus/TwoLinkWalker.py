# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU TwoLinkWalker: Two-link walker (compass gait) plant, HybridPlant of robots.two_link (docs/equations.md §1, 1a)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class TwoLinkWalker(base.CoreSlave):
    """Two-link walker (compass gait) plant, HybridPlant of robots.two_link (docs/equations.md §1, 1a)."""

    factory = factory_for("TwoLinkWalker")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'tau[1]': -204.4463509405,
        'tau[2]': 78.09026056872081,
    }
