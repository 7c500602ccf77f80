"""FMU RabbitGait: RABBIT gait planner: virtual constraints on the phase variable (DESIGN.md, RABBIT gait)."""
from fobiped_fmu.gait.rabbit import RabbitGait as Core
from fobiped_fmu.fmi.base import CoreSlave
from fobiped_fmu.fmi.factories import CoreFactory


class RabbitGait(CoreSlave):
    """RABBIT gait planner: virtual constraints on the phase variable (DESIGN.md, RABBIT gait)."""

    factory = CoreFactory(Core)
