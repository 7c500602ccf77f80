"""FMU Delay2: a delay of L samples on a 2-channel signal (actuator latency; fobiped_fmu.blocks.delay)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.blocks.delay import Delay
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory, channels_of

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class Delay2(base.CoreSlave):
    """Delay of L samples (actuator latency, fobiped_fmu.blocks.delay) on the two_link robot's 2 torque channels."""

    factory = CoreFactory(Delay, channels=channels_of("two_link")["channels"])
