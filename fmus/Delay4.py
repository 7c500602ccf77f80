# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU Delay4: Delay of L samples (actuator latency, fobiped_fmu.blocks.delay) on the rabbit robot's 4 torque channels."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class Delay4(base.CoreSlave):
    """Delay of L samples (actuator latency, fobiped_fmu.blocks.delay) on the rabbit robot's 4 torque channels."""

    factory = factory_for("Delay4")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'u[1]': 651.2854323531831,
        'u[2]': 269.4501372641385,
        'u[3]': 418.9169597266766,
        'u[4]': -303.4593522659879,
    }
