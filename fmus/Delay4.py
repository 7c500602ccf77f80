"""FMU Delay4: a delay of L samples on a 4-channel signal (actuator latency; fobiped_fmu.blocks.delay)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.blocks.delay import Delay
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory, channels_of

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class Delay4(base.CoreSlave):
    """Delay of L samples (actuator latency, fobiped_fmu.blocks.delay) on the rabbit robot's 4 torque channels."""

    factory = CoreFactory(Delay, channels=channels_of("rabbit")["channels"])
