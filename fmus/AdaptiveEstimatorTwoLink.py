"""FMU AdaptiveEstimatorTwoLink: Adaptive disturbance estimator (EQUATIONS.md 4) with the nominal two-link model."""
from fobiped_fmu.estimators.adaptive import AdaptiveEstimator
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory


class AdaptiveEstimatorTwoLink(base.CoreSlave):
    """Adaptive disturbance estimator (EQUATIONS.md 4) with the nominal two-link model."""

    factory = CoreFactory(AdaptiveEstimator, robot="two_link")
