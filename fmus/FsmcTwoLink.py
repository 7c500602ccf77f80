"""FMU FsmcTwoLink: Fractional sliding-mode inner loop (docs/equations.md §3) with the nominal two-link model."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.blocks.control.fsmc import Fsmc
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class FsmcTwoLink(base.CoreSlave):
    """Fractional sliding-mode inner loop (docs/equations.md §3) with the nominal two-link model."""

    factory = CoreFactory(Fsmc, tunable=("Ks1", "Ks2", "Ks3", "Ks4", "use_estimate"), robot="two_link")
