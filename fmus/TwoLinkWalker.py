"""FMU TwoLinkWalker: Two-link walker (compass gait) plant, HybridPlant of robots.two_link (EQUATIONS.md 1, 1a)."""
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import PlantFactory


class TwoLinkWalker(base.CoreSlave):
    """Two-link walker (compass gait) plant, HybridPlant of robots.two_link (EQUATIONS.md 1, 1a)."""

    factory = PlantFactory("two_link")
