"""FMU TwoLinkGait: Time-indexed gait planner of the two-link walker (EQUATIONS.md 6)."""
from fobiped_fmu.gait.two_link import TwoLinkGait as Core
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory


class TwoLinkGait(base.CoreSlave):
    """Time-indexed gait planner of the two-link walker (EQUATIONS.md 6)."""

    factory = CoreFactory(Core)
