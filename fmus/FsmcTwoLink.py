# generated from fobiped_fmu.blocks.catalogue by scripts/write_fmu_scripts.py; do not edit
"""FMU FsmcTwoLink: Fractional sliding-mode inner loop (docs/equations.md §3) with the nominal two-link model."""
from fobiped_fmu.fmi.boot import ensure_fresh_package

ensure_fresh_package()  # before any other package import, see fobiped_fmu.fmi.boot
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import factory_for

base.pin_script_globals(globals())  # pythonfmu 0.7.0 refcount bug, see fobiped_fmu.fmi.base


class FsmcTwoLink(base.CoreSlave):
    """Fractional sliding-mode inner loop (docs/equations.md §3) with the nominal two-link model."""

    factory = factory_for("FsmcTwoLink")
    # the default loop's values at t0 (fmi/default_starts.json, scripts/write_fmu_scripts.py)
    starts = {
        'impact_count': 0,
        'p[1]': 0.0,
        'p[2]': 0.0,
        'q[1]': 0.2181661564992912,
        'q[2]': -0.4799655442984406,
        'qdot_r[1]': -0.6034482662221186,
        'qdot_r[2]': -0.12453638209846896,
        'segment_r': 0,
    }
