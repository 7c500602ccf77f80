"""The FMUs of fobiped_fmu as the catalogue lists them (fobiped_fmu.blocks.catalogue): model
identifiers (public interface), their block kind, robot and interface.

Each FMU has one pythonfmu script ``fmus/<name>.py``, generated from the catalogue
(fobiped_fmu.fmi.scripts; ``python3 scripts/write_fmu_scripts.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

from fobiped_fmu.blocks.catalogue import all_fmus, block, block_for


@dataclass(frozen=True)
class FmuEntry:
    name: str       # model identifier = script name = class name
    block: str      # block kind of the catalogue (plant, two_link_gait, fopid, ...)
    robot: str      # two_link | rabbit
    interface: str = "cs"   # cs (FMI 2.0 co-simulation) | me (FMI 3.0 Model Exchange)


#: the FMI 2.0 co-simulation FMUs
FMUS: tuple[FmuEntry, ...] = tuple(FmuEntry(n, s.kind, r, i) for n, s, r, i in all_fmus("cs"))
FMU_NAMES: tuple[str, ...] = tuple(e.name for e in FMUS)
#: the FMI 3.0 Model Exchange FMUs (the plants)
ME_ENTRIES: tuple[FmuEntry, ...] = tuple(FmuEntry(n, s.kind, r, i) for n, s, r, i in all_fmus("me"))


def fmu_for(block_or_instance: str, robot: str, interface: str = "cs", estimator: str = "none") -> str:
    """Model identifier of the FMU of a block kind (``fopid``, ``rabbit_gait``, ...) or of a loop
    instance (``gait``: the robot's gait; ``estimator``: ``estimator``'s kind) for ``robot``."""
    if block_or_instance in ("gait", "estimator"):
        spec = block_for(block_or_instance, robot, estimator)
    else:
        spec = block(block_or_instance)
    return spec.fmu(robot, interface)


__all__ = ["FMUS", "FMU_NAMES", "ME_ENTRIES", "FmuEntry", "fmu_for"]
