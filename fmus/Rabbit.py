"""FMU Rabbit: RABBIT plant, HybridPlant of robots.rabbit (EQUATIONS.md 1, 1b)."""
from fobiped_fmu.fmi.base import CoreSlave
from fobiped_fmu.fmi.factories import PlantFactory


class Rabbit(CoreSlave):
    """RABBIT plant, HybridPlant of robots.rabbit (EQUATIONS.md 1, 1b)."""

    factory = PlantFactory("rabbit")
