"""FMU FractionalEstimator2: Fractional-calculus disturbance estimator (EQUATIONS.md 4), 2 channels (two-link)."""
from fobiped_fmu.estimators.fractional import FractionalEstimator
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory, channels_of


class FractionalEstimator2(base.CoreSlave):
    """Fractional-calculus disturbance estimator (EQUATIONS.md 4), 2 channels (two-link)."""

    factory = CoreFactory(FractionalEstimator, **channels_of("two_link"))
