"""Controllers: the FOPID outer loop (docs/equations.md §2) and the fractional sliding-mode inner loop (§3).

The small pieces the controllers and the estimators share (``sig``, the memory policies, channel
and permutation checks, gains, the impact boundary) live in ``fobiped_fmu.blocks.toolkit``; the names the
controllers' users need are re-exported here. The integer-order operators of the FOPID at α = 1
(backward difference, trapezoid integral) are the fractional operators at α = 1.
"""

from __future__ import annotations

from fobiped_fmu.blocks.toolkit import (DEFAULT_MEMORY_POLICY, MEMORY_POLICIES, check_memory_policy, check_perm, sig, sig_layer,
                      sign_layer)
from fobiped_fmu.blocks.control.fopid import Fopid, FopidParams
from fobiped_fmu.blocks.control.fsmc import Fsmc, FsmcParams

__all__ = ["Fopid", "FopidParams", "Fsmc", "FsmcParams", "sig", "sig_layer", "sign_layer", "MEMORY_POLICIES", "DEFAULT_MEMORY_POLICY",
           "check_memory_policy", "check_perm"]
