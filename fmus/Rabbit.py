"""FMU Rabbit: RABBIT plant, HybridPlant of robots.rabbit (EQUATIONS.md 1, 1b)."""
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import PlantFactory


class Rabbit(base.CoreSlave):
    """RABBIT plant, HybridPlant of robots.rabbit (EQUATIONS.md 1, 1b)."""

    factory = PlantFactory("rabbit")
