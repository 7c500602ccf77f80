"""Fractional operators of fobiped_fmu: Caputo D^alpha and Riemann-Liouville D^-alpha (docs/equations.md §7).

Streaming blocks ``CaputoDerivative`` / ``RiemannLiouvilleIntegral`` (one sample in, one value out,
step size per call, any grid) and batch functions ``caputo`` / ``rl_integral``. Two methods:
``"full"`` (full-memory L1 / product trapezoid, the reference) and ``"soe"`` (the same schemes with
the history kernel compressed into a sum of exponentials; constant cost per step). See
``operators`` for the contract and ``_engines`` / ``_soe`` for the numerics.
"""

from fobiped_fmu.blocks.fractional._soe import DELTA as SOE_MIN_GAP, TMAX as SOE_MAX_TIME, TOL as SOE_TOL, soe_info, soe_kernel
from fobiped_fmu.blocks.fractional.operators import METHODS, CaputoDerivative, RiemannLiouvilleIntegral, caputo, rl_integral

__all__ = [
    "CaputoDerivative",
    "RiemannLiouvilleIntegral",
    "caputo",
    "rl_integral",
    "METHODS",
    "soe_kernel",
    "soe_info",
    "SOE_MIN_GAP",
    "SOE_MAX_TIME",
    "SOE_TOL",
]
