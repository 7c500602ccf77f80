"""FMU FsmcTwoLink: Fractional sliding-mode inner loop (EQUATIONS.md 3) with the nominal two-link model."""
from fobiped_fmu.control.fsmc import Fsmc
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory


class FsmcTwoLink(base.CoreSlave):
    """Fractional sliding-mode inner loop (EQUATIONS.md 3) with the nominal two-link model."""

    factory = CoreFactory(Fsmc, tunable=("Ks1", "Ks2", "Ks3", "Ks4", "use_estimate"), robot="two_link")
