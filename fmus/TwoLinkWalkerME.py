# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU TwoLinkWalkerME: Two-link walker (compass gait) plant, HybridPlant of robots.two_link, FMI 3.0 Model Exchange (docs/equations.md §1, 1a)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from pythonfmu3 import Fmi3SlaveBase, ModelExchange

from fobiped_fmu.fmi.fmi3.model import PlantModelExchange


class TwoLinkWalkerME(PlantModelExchange, Fmi3SlaveBase, ModelExchange):
    """Two-link walker (compass gait) plant, HybridPlant of robots.two_link, FMI 3.0 Model Exchange (docs/equations.md §1, 1a)."""

    robot = "two_link"
