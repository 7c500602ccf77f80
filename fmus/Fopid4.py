# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU Fopid4: FOPID outer loop (docs/equations.md §2) on RABBIT's 4 actuated joints."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class Fopid4(base.CoreSlave):
    """FOPID outer loop (docs/equations.md §2) on RABBIT's 4 actuated joints."""

    factory = factory_for("Fopid4")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'impact_count': 0,
        'q[1]': 3.141592653589793,
        'q[2]': 3.041592653589793,
        'q[3]': 0.0,
        'q[4]': -0.3,
        'q_d[1]': 3.3170585152808996,
        'q_d[2]': 3.333030289537793,
        'q_d[3]': -0.118476659838762,
        'q_d[4]': -0.7110167920940004,
        'qdot_d[1]': -0.0,
        'qdot_d[2]': 0.0,
        'qdot_d[3]': 0.0,
        'qdot_d[4]': -0.0,
        'segment_d': 0,
        't_d': 0.0,
    }
