"""FMU FractionalEstimator4: Fractional-calculus disturbance estimator (EQUATIONS.md 4), 4 channels (RABBIT)."""
from fobiped_fmu.estimators.fractional import FractionalEstimator
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory, channels_of


class FractionalEstimator4(base.CoreSlave):
    """Fractional-calculus disturbance estimator (EQUATIONS.md 4), 4 channels (RABBIT)."""

    factory = CoreFactory(FractionalEstimator, **channels_of("rabbit"))
