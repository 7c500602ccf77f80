"""Disturbance estimators (docs/equations.md §4): fractional-calculus and adaptive. Both are integrating
blocks (docs/architecture.md): ``step(t_k, h, u_k)`` returns d̂_(k+1), which breaks the algebraic loop
fsmc -> estimator -> fsmc."""

from fobiped_fmu.blocks.estimators.adaptive import AdaptiveEstimator, AdaptiveEstimatorParams
from fobiped_fmu.blocks.estimators.fractional import FractionalEstimator, FractionalEstimatorParams

__all__ = ["FractionalEstimator", "FractionalEstimatorParams", "AdaptiveEstimator", "AdaptiveEstimatorParams"]
