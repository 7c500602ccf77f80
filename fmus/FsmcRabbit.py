# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU FsmcRabbit: Fractional sliding-mode inner loop (docs/equations.md §3) with the nominal RABBIT model."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class FsmcRabbit(base.CoreSlave):
    """Fractional sliding-mode inner loop (docs/equations.md §3) with the nominal RABBIT model."""

    factory = factory_for("FsmcRabbit")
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
        'qdot_r[1]': 7.018634467644258,
        'qdot_r[2]': 11.65750543791999,
        'qdot_r[3]': -4.73906639355048,
        'qdot_r[4]': -16.440671683760016,
        'segment_r': 0,
    }
