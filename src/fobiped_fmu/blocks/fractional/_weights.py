"""Exact integrals of piecewise-linear data against the fractional kernels (docs/equations.md §7).

Everything here is a closed form evaluated without catastrophic cancellation, for any interval
length ``h > 0`` and any distance ``b >= 0`` from the evaluation time to the interval's right end
(``b = 0`` for the newest interval; ``b`` may be much larger or much smaller than ``h``).

Notation: an interval ``[t_{k-1}, t_k]`` of length ``h``, evaluation time ``t``, ``b = t - t_k``,
``u = t - s`` the kernel argument (so ``u`` runs over ``[b, b + h]``).

* Caputo (L1): the slope ``d_k`` is integrated against ``u^-a / Gamma(1-a)``, which gives
  ``d_k * pdiff(b, h, 1-a) / Gamma(2-a)`` with ``pdiff(b, h, p) = (b+h)^p - b^p``.
* Riemann-Liouville (product trapezoid): the linear interpolant ``x_{k-1} v/h + x_k (1 - v/h)``
  (``v = t_k - s = u - b``) against ``u^(a-1) / Gamma(a)`` gives ``A x_{k-1} + B x_k`` with
  ``A = G / h``, ``B = I0 - G / h``, ``I0 = pdiff(b, h, a) / a``, ``G = int_b^{b+h} u^(a-1)(u-b) du``
  (both divided by Gamma(a)).
* Exponential modes (sum-of-exponentials history): the same interpolants against ``exp(-s u)``:
  ``int = exp(-s b) * h * g(s h)`` with ``g0(z) = (1 - e^-z)/z`` for a constant slope and
  ``g1(z) = int_0^1 e^(-z w) w dw`` (weight of ``x_{k-1}``), ``g2(z) = int_0^1 e^(-z w)(1-w) dw``
  (weight of ``x_k``).
"""

from __future__ import annotations

import math

import numpy as np

_NSER = 24  # Taylor terms for |z| < 1 (remainder < 1/24! ~ 1.6e-24)


def _series(z: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """Horner evaluation of sum_m coef[m] z^m."""
    out = np.full_like(z, coef[-1])
    for c in coef[-2::-1]:
        out = out * z + c
    return out


_FACT = np.array([float(math.factorial(m)) for m in range(_NSER + 3)])
# g0 = sum (-z)^m/(m+1)!, g2 = sum (-z)^m/(m+2)!, g1 = sum (-z)^m (m+1)/(m+2)!
_C_G0 = np.array([(-1.0) ** m / _FACT[m + 1] for m in range(_NSER)])
_C_G2 = np.array([(-1.0) ** m / _FACT[m + 2] for m in range(_NSER)])
_C_G1 = np.array([(-1.0) ** m * (m + 1) / _FACT[m + 2] for m in range(_NSER)])
# f2(x) = (e^x - 1 - x)/x^2 = sum x^m/(m+2)!
_C_F2 = np.array([1.0 / _FACT[m + 2] for m in range(_NSER)])


def _piecewise(z: np.ndarray, coef: np.ndarray, direct) -> np.ndarray:
    z = np.asarray(z, dtype=float)
    small = np.abs(z) < 1.0
    out = np.empty_like(z)
    if np.any(small):
        out[small] = _series(z[small], coef)
    big = ~small
    if np.any(big):
        out[big] = direct(z[big])
    return out


def g0(z):
    """(1 - exp(-z)) / z for z >= 0 (1 at z = 0), accurate everywhere."""
    return _piecewise(z, _C_G0, lambda x: -np.expm1(-x) / x)


def g1(z):
    """int_0^1 exp(-z w) w dw = (1 - exp(-z)(1 + z)) / z^2 (1/2 at z = 0)."""
    return _piecewise(z, _C_G1, lambda x: (-np.expm1(-x) - x * np.exp(-x)) / (x * x))


def g2(z):
    """int_0^1 exp(-z w)(1 - w) dw = (z - 1 + exp(-z)) / z^2 (1/2 at z = 0)."""
    return _piecewise(z, _C_G2, lambda x: (x + np.expm1(-x)) / (x * x))


def f2(x):
    """(exp(x) - 1 - x) / x^2 (1/2 at x = 0)."""
    return _piecewise(x, _C_F2, lambda y: (np.expm1(y) - y) / (y * y))


def pdiff(b, h, p: float) -> np.ndarray:
    """(b + h)^p - b^p for b >= 0, h > 0, 0 < p <= 2, without cancellation.

    For h < b it is b^p * expm1(p * log1p(h / b)); otherwise the direct difference (b^p is at
    most a fixed fraction of (b + h)^p there, so nothing cancels badly).
    """
    b = np.asarray(b, dtype=float)
    h = np.broadcast_to(np.asarray(h, dtype=float), b.shape)
    out = np.empty(b.shape)
    near = h < b
    if np.any(near):
        bn = b[near]
        out[near] = bn**p * np.expm1(p * np.log1p(h[near] / bn))
    far = ~near
    if np.any(far):
        bf = b[far]
        out[far] = (bf + h[far]) ** p - bf**p
    return out


def rl_interval_weights(b, h, a: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B): int_b^{b+h} u^(a-1) [x_{k-1} (u-b)/h + x_k (1 - (u-b)/h)] du = A x_{k-1} + B x_k.

    Not divided by Gamma(a). Exact for the linear interpolant; b >= 0, h > 0, 0 < a <= 1.
    """
    b = np.asarray(b, dtype=float)
    h = np.broadcast_to(np.asarray(h, dtype=float), b.shape)
    q = a + 1.0
    i0 = pdiff(b, h, a) / a
    g = np.empty(b.shape)
    near = h < b  # r = h/b < 1: series-safe form b^q L^2 [q f2(qL) - a f2(aL)], L = log1p(h/b)
    if np.any(near):
        bn = b[near]
        lg = np.log1p(h[near] / bn)
        g[near] = bn**q * lg * lg * (q * f2(q * lg) - a * f2(a * lg))
    far = ~near  # b <= h: direct difference, mild cancellation at worst
    if np.any(far):
        bf, hf = b[far], h[far]
        g[far] = pdiff(bf, hf, q) / q - bf * pdiff(bf, hf, a) / a
    coef_a = g / h
    return coef_a, i0 - coef_a
