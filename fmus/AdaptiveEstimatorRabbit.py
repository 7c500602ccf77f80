"""FMU AdaptiveEstimatorRabbit: Adaptive disturbance estimator (EQUATIONS.md 4) with the nominal RABBIT model."""
from fobiped_fmu.estimators.adaptive import AdaptiveEstimator
from fobiped_fmu.fmi import base
from fobiped_fmu.fmi.factories import CoreFactory


class AdaptiveEstimatorRabbit(base.CoreSlave):
    """Adaptive disturbance estimator (EQUATIONS.md 4) with the nominal RABBIT model."""

    factory = CoreFactory(AdaptiveEstimator, robot="rabbit")
