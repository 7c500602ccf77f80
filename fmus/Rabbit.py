# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU Rabbit: RABBIT plant, HybridPlant of robots.rabbit (docs/equations.md §1, 1b)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class Rabbit(base.CoreSlave):
    """RABBIT plant, HybridPlant of robots.rabbit (docs/equations.md §1, 1b)."""

    factory = factory_for("Rabbit")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'tau[1]': 651.2854323531831,
        'tau[2]': 269.4501372641385,
        'tau[3]': 418.9169597266766,
        'tau[4]': -303.4593522659879,
    }
