"""FMU RabbitGait: RABBIT gait planner: virtual constraints on the phase variable (DESIGN.md, RABBIT gait)."""
from fobiped_fmu.gait.rabbit import RabbitGait as Core
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory


class RabbitGait(base.CoreSlave):
    """RABBIT gait planner: virtual constraints on the phase variable (DESIGN.md, RABBIT gait)."""

    factory = CoreFactory(Core)
