# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU Delay2: Delay of L samples (actuator latency, fobiped_fmu.blocks.delay) on the two_link robot's 2 torque channels."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class Delay2(base.CoreSlave):
    """Delay of L samples (actuator latency, fobiped_fmu.blocks.delay) on the two_link robot's 2 torque channels."""

    factory = factory_for("Delay2")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'u[1]': -204.4463509405,
        'u[2]': 78.09026056872081,
    }
