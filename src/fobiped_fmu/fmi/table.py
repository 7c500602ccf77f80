"""The FMUs of fobiped_fmu: model identifiers (public interface), their block and robot.

Each entry has one pythonfmu script ``fmus/<name>.py`` (a few lines: a :class:`CoreSlave` subclass
naming its core factory and dimensions). The master and the CLI look FMUs up here by block/robot.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FmuEntry:
    name: str   # model identifier = script name = class name
    block: str  # plant | gait | fopid | fsmc | fractional_estimator | adaptive_estimator
    robot: str  # two_link | rabbit


FMUS: tuple[FmuEntry, ...] = (
    FmuEntry("TwoLinkWalker", "plant", "two_link"),
    FmuEntry("Rabbit", "plant", "rabbit"),
    FmuEntry("TwoLinkGait", "gait", "two_link"),
    FmuEntry("RabbitGait", "gait", "rabbit"),
    FmuEntry("Fopid2", "fopid", "two_link"),
    FmuEntry("Fopid4", "fopid", "rabbit"),
    FmuEntry("FsmcTwoLink", "fsmc", "two_link"),
    FmuEntry("FsmcRabbit", "fsmc", "rabbit"),
    FmuEntry("FractionalEstimator2", "fractional_estimator", "two_link"),
    FmuEntry("FractionalEstimator4", "fractional_estimator", "rabbit"),
    FmuEntry("AdaptiveEstimatorTwoLink", "adaptive_estimator", "two_link"),
    FmuEntry("AdaptiveEstimatorRabbit", "adaptive_estimator", "rabbit"),
    # other-tool support (fobiped_fmu.interop.ssp): disturbance sources and a drop-in integer-order PID
    FmuEntry("Disturbance2", "disturbance", "two_link"),
    FmuEntry("Disturbance5", "disturbance", "rabbit"),
    FmuEntry("Pid2", "pid", "two_link"),
    # actuator latency as a block (cosim.latency)
    FmuEntry("Delay2", "delay", "two_link"),
    FmuEntry("Delay4", "delay", "rabbit"),
)

FMU_NAMES: tuple[str, ...] = tuple(e.name for e in FMUS)


def fmu_for(block: str, robot: str) -> str:
    """Model identifier of the FMU implementing ``block`` for ``robot``."""
    for e in FMUS:
        if e.block == block and e.robot == robot:
            return e.name
    blocks = sorted({e.block for e in FMUS})
    raise KeyError(f"no FMU for block = {block!r}, robot = {robot!r} (blocks: {blocks})")
