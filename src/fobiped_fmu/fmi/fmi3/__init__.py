"""FMI 3.0 Model Exchange plants (pythonfmu3): the robot plants with real event indicators.

    ME_FMUS                      model identifier -> robot of the Model Exchange plants
    PlantModelExchange           the wrapper (fobiped_fmu.fmi.fmi3.model; imports pythonfmu3)
    build_me_fmus(dest, names)   build + validate (fobiped_fmu.fmi.fmi3.build; also build_fmus.py)

In FMI 2.0 co-simulation the plant (fobiped_fmu.blocks.plant.HybridPlant) integrates itself and finds
the impacts inside its step. A Model Exchange FMU leaves the integration to the importer: it
exposes the continuous state x = (q, p), its derivative, event indicators and a discrete-state
update that applies the impact map. The dynamics, guard, impact test and reset map are the
HybridPlant's own methods (no second copy); see docs/model-exchange.md.

This module imports neither pythonfmu3 nor fmpy.
"""

from __future__ import annotations

from fobiped_fmu.blocks.catalogue import BLOCKS

#: Model Exchange plant FMUs: model identifier -> robot (script fmus/<name>.py; the catalogue's
#: me_fmus of the plant block)
ME_FMUS: dict[str, str] = {f.name: robot for robot, f in BLOCKS["plant"].me_fmus.items()}
ME_FMU_NAMES: tuple[str, ...] = tuple(ME_FMUS)


def me_fmu_for(robot: str) -> str:
    """Model identifier of the Model Exchange plant of ``robot``."""
    return BLOCKS["plant"].fmu(robot, "me")


def __getattr__(name):  # lazy: the wrapper and the builder import pythonfmu3
    if name == "PlantModelExchange":
        from fobiped_fmu.fmi.fmi3.model import PlantModelExchange
        return PlantModelExchange
    if name in ("build_me_fmus", "build_me_fmu", "validate_me"):
        from fobiped_fmu.fmi.fmi3 import build
        return getattr(build, name)
    raise AttributeError(name)


__all__ = ["ME_FMUS", "ME_FMU_NAMES", "me_fmu_for", "PlantModelExchange", "build_me_fmus",
           "build_me_fmu", "validate_me"]
