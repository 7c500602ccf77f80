"""FMU AdaptiveEstimatorRabbit: Adaptive disturbance estimator (EQUATIONS.md 4) with the nominal RABBIT model."""
from fobiped_fmu.estimators.adaptive import AdaptiveEstimator
from fobiped_fmu.fmi.base import CoreSlave
from fobiped_fmu.fmi.factories import CoreFactory


class AdaptiveEstimatorRabbit(CoreSlave):
    """Adaptive disturbance estimator (EQUATIONS.md 4) with the nominal RABBIT model."""

    factory = CoreFactory(AdaptiveEstimator, robot="rabbit")
