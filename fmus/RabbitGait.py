"""FMU RabbitGait: RABBIT gait planner: virtual constraints on the phase variable (docs/rabbit_gait.md)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.blocks.gait.rabbit import RabbitGait as Core
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class RabbitGait(base.CoreSlave):
    """RABBIT gait planner: virtual constraints on the phase variable (docs/rabbit_gait.md)."""

    factory = CoreFactory(Core)
