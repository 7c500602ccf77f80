# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU AdaptiveEstimatorRabbit: Adaptive disturbance estimator (docs/equations.md §4) with the nominal RABBIT model."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class AdaptiveEstimatorRabbit(base.CoreSlave):
    """Adaptive disturbance estimator (docs/equations.md §4) with the nominal RABBIT model."""

    factory = factory_for("AdaptiveEstimatorRabbit")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'impact_count': 0,
        'p[1]': 0.0,
        'p[2]': 0.0,
        'p[3]': 0.0,
        'p[4]': 0.0,
        'p[5]': 0.0,
        'q[1]': 3.141592653589793,
        'q[2]': 3.041592653589793,
        'q[3]': 0.0,
        'q[4]': -0.3,
        'q[5]': 0.0,
        's[1]': 0.0,
        's[2]': 0.0,
        's[3]': 0.0,
        's[4]': 0.0,
        'tau[1]': 651.2854323531831,
        'tau[2]': 269.4501372641385,
        'tau[3]': 418.9169597266766,
        'tau[4]': -303.4593522659879,
    }
