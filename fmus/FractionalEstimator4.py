# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU FractionalEstimator4: Fractional-calculus disturbance estimator (docs/equations.md §4), 4 channels (RABBIT)."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class FractionalEstimator4(base.CoreSlave):
    """Fractional-calculus disturbance estimator (docs/equations.md §4), 4 channels (RABBIT)."""

    factory = factory_for("FractionalEstimator4")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'impact_count': 0,
        's[1]': 0.0,
        's[2]': 0.0,
        's[3]': 0.0,
        's[4]': 0.0,
    }
