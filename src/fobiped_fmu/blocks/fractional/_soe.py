"""Sum-of-exponentials (SOE) approximation of the power kernel u^-beta, 0 < beta < 1.

docs/equations.md §7: "the same schemes with the history kernel compressed into a sum of exponentials
(about 64 terms; kernel relative error ~ 2e-10)".

Construction (computed once per beta, cached): the Gamma-function integral

    u^-beta = 1/Gamma(beta) * int_0^inf s^(beta-1) exp(-s u) ds

is written with s = exp(p(x)), p(x) = x - exp(-(x - c)) (McLean's substitution: for x -> -inf the
integrand decays doubly exponentially instead of like exp(beta x), which is what makes small
beta affordable), and discretised with the trapezoid rule of step dx in x. The sum is truncated at
both ends where a term contributes less than 5 % of the tolerance anywhere on [DELTA, TMAX], and
the result is *verified* on 4000 log-spaced points of [DELTA, TMAX]; dx is decreased until the
maximum relative error is at most TOL. Weights and nodes are positive (no cancellation in the
mode sum).

Validity range: u in [DELTA, TMAX] = [1e-5 s, 1e5 s]. The operators never evaluate the SOE below
DELTA: intervals closer than DELTA to the evaluation time are integrated exactly against the
singular kernel. Beyond TMAX the error grows (the smallest nodes are ~1/TMAX): measured on linear
data (exact for both schemes), the relative error of D^a t and D^-a 1 is ~1e-11 up to 1e5 s and
1e-10 .. 4e-7 (depending on alpha) at 1e6 s.

Term counts for TOL = 2e-10 (K = len(nodes)): 73-80 for 0.1 <= beta < 1, up to ~90 for
beta -> 0 (see ``soe_info``). The validity interval spans ten decades, which is what costs more
than the ~64 terms one gets for a shorter range.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.special import gammaln

DELTA = 1e-5  # s: smallest kernel argument the SOE is used for
TMAX = 1e5  # s: largest kernel argument with guaranteed accuracy
TOL = 2e-10  # maximum relative error of the SOE kernel on [DELTA, TMAX]

_N_CHECK = 4000
_N_TRUNC = 400


@functools.lru_cache(maxsize=64)
def _build(beta: float, delta: float, tmax: float, tol: float):
    if not (0.0 < beta < 1.0):
        raise ValueError(f"beta = {beta!r} is outside (0, 1)")
    co = 1.0 - 1.5 * beta  # offset of the substitution's knee from log(1/tmax)
    c = -math.log(tmax) + co
    dx = 0.425 - 0.04 * beta  # first try; decreased until verified
    u_chk = np.geomspace(delta, tmax, _N_CHECK)
    u_tr = np.geomspace(delta, tmax, _N_TRUNC)
    lg = gammaln(beta)
    for _ in range(80):
        kmin = int(math.floor((-math.log(40.0 / beta) - 2.0) / dx))
        kmax = int(math.ceil((math.log(tmax / delta) + 6.0 - co) / dx))
        x = c + dx * np.arange(kmin, kmax + 1)
        e = np.exp(-(x - c))
        p = x - e
        s = np.exp(p)
        w = np.exp(math.log(dx) + beta * p + np.log1p(e) - lg)
        contrib = (w * np.exp(-np.outer(u_tr, s)) * (u_tr**beta)[:, None]).max(axis=0)
        keep = np.nonzero(contrib > 0.05 * tol)[0]
        s, w = s[keep[0] : keep[-1] + 1], w[keep[0] : keep[-1] + 1]
        err = float(np.abs((np.exp(-np.outer(u_chk, s)) @ w) * u_chk**beta - 1.0).max())
        if err <= tol:
            s.setflags(write=False)
            w.setflags(write=False)
            return s, w, {"beta": beta, "dx": dx, "knee": c, "terms": int(s.size), "max_rel_err": err,
                          "delta": delta, "tmax": tmax, "tol": tol}
        dx -= 0.0025
    raise RuntimeError(f"SOE construction did not reach tol = {tol} for beta = {beta}")  # pragma: no cover


def soe_kernel(beta: float, delta: float = DELTA, tmax: float = TMAX, tol: float = TOL):
    """Nodes s (ascending) and weights w with sum_j w_j exp(-s_j u) ~ u^-beta on [delta, tmax].

    Returns read-only arrays (cached per beta; immutable derived data).
    """
    s, w, _ = _build(float(beta), float(delta), float(tmax), float(tol))
    return s, w


def soe_info(beta: float, delta: float = DELTA, tmax: float = TMAX, tol: float = TOL) -> dict:
    """Parameters and verified accuracy of the SOE for u^-beta (terms, dx, max_rel_err, range)."""
    return dict(_build(float(beta), float(delta), float(tmax), float(tol))[2])
