# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU Pid2: Integer-order PID outer loop (drop-in for Fopid2) on the two-link walker's 2 joints."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class Pid2(base.CoreSlave):
    """Integer-order PID outer loop (drop-in for Fopid2) on the two-link walker's 2 joints."""

    factory = factory_for("Pid2")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'impact_count': 0,
        'q[1]': 0.2181661564992912,
        'q[2]': -0.4799655442984406,
        'q_d[1]': 0.2181661564992912,
        'q_d[2]': -0.4799655442984406,
        'qdot_d[1]': -0.6034482662221186,
        'qdot_d[2]': -0.12453638209846896,
        'segment_d': 0,
        't_d': 0.0,
    }
