# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU RabbitGait: RABBIT gait planner: virtual constraints on the phase variable (docs/rabbit_gait.md)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class RabbitGait(base.CoreSlave):
    """RABBIT gait planner: virtual constraints on the phase variable (docs/rabbit_gait.md)."""

    factory = factory_for("RabbitGait")
