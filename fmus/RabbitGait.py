# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU RabbitGait: RABBIT gait planner: virtual constraints on the phase variable (docs/rabbit_gait.md)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class RabbitGait(base.CoreSlave):
    """RABBIT gait planner: virtual constraints on the phase variable (docs/rabbit_gait.md)."""

    factory = factory_for("RabbitGait")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'impact_count': 0,
        'last_impact_time': 0.0,
        'q[1]': 3.141592653589793,
        'q[2]': 3.041592653589793,
        'q[3]': 0.0,
        'q[4]': -0.3,
        'q[5]': 0.0,
        'qdot[1]': 0.0,
        'qdot[2]': 0.0,
        'qdot[3]': 0.0,
        'qdot[4]': 0.0,
        'qdot[5]': 0.0,
    }
