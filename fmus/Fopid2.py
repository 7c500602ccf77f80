"""FMU Fopid2: FOPID outer loop (EQUATIONS.md 2) on the two-link walker's 2 joints."""
from fobiped_fmu.control.fopid import Fopid
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory, channels_of


class Fopid2(base.CoreSlave):
    """FOPID outer loop (EQUATIONS.md 2) on the two-link walker's 2 joints."""

    factory = CoreFactory(Fopid, tunable=("Kp", "Kd", "Ki"), **channels_of("two_link"))
