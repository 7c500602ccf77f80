# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU RabbitME: RABBIT plant, HybridPlant of robots.rabbit, FMI 3.0 Model Exchange (docs/equations.md §1, 1b)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from pythonfmu3 import Fmi3SlaveBase, ModelExchange

from fobiped_fmu.fmi.fmi3.model import PlantModelExchange


class RabbitME(PlantModelExchange, Fmi3SlaveBase, ModelExchange):
    """RABBIT plant, HybridPlant of robots.rabbit, FMI 3.0 Model Exchange (docs/equations.md §1, 1b)."""

    robot = "rabbit"
