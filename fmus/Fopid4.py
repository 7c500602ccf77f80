"""FMU Fopid4: FOPID outer loop (EQUATIONS.md 2) on RABBIT's 4 actuated joints."""
from fobiped_fmu.control.fopid import Fopid
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory, channels_of


class Fopid4(base.CoreSlave):
    """FOPID outer loop (EQUATIONS.md 2) on RABBIT's 4 actuated joints."""

    factory = CoreFactory(Fopid, tunable=("Kp", "Kd", "Ki"), **channels_of("rabbit"))
