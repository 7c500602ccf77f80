"""FMU Disturbance5: the scenario's external disturbance d_ext(t) as a source, on RABBIT's 5 coordinates."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.disturbance import fmu_factory

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class Disturbance5(base.CoreSlave):
    """External disturbance d_ext(t) (piecewise sinusoids, fobiped_fmu.blocks.disturbance) on RABBIT's 5 coordinates."""

    factory = fmu_factory(joints=5)
