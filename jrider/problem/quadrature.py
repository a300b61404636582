"""Gauss–Legendre quadrature, on [-1, 1] and mapped onto every piece of a partition.

The cost J(a) = ∫ L(t) dt is integrated by an n_g-point Gauss–Legendre rule on each
polynomial piece (seed §6.4, eq. 6.27; the seed uses n_g = 6, Table 6.1). An n_g-point
rule is exact for polynomials of degree <= 2 n_g - 1 on each piece, so integrating on the
pieces (not across the knots, where the integrand is only C^d_c) keeps that exactness.

Everything here is static numpy: the quadrature times are fixed when a problem is built,
so the trajectory basis can be precomputed at them.
"""
from __future__ import annotations

import functools
import operator

import numpy as np

__all__ = ["gauss_legendre", "piecewise_rule"]


def _check_n_g(n_g) -> int:
    try:
        n = operator.index(n_g)
    except TypeError:
        raise TypeError(f"n_g must be an integer, got {n_g!r}") from None
    if n < 1:
        raise ValueError(f"n_g must be >= 1, got {n}")
    return n


@functools.lru_cache(maxsize=None)
def _leggauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    # Read-only: cached arrays are shared between callers.
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def gauss_legendre(n_g: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of the n_g-point Gauss–Legendre rule on [-1, 1].

    Returns (x, w), each (n_g,), x ascending: ∫_{-1}^{1} f(x) dx ≈ Σ w_i f(x_i), exact for
    polynomials of degree <= 2 n_g - 1. n_g = 6 reproduces seed Table 6.1.
    """
    x, w = _leggauss(_check_n_g(n_g))
    return x.copy(), w.copy()


def piecewise_rule(knots, n_g: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """The n_g-point Gauss–Legendre rule on every piece [knots[k], knots[k+1]].

    knots: (n_p + 1,) strictly increasing times (s), t0 = knots[0], tf = knots[-1].
    Returns (times, weights), each (n_p * n_g,), piece-major: entry k * n_g + i is node i
    of piece k, so ∫_{t0}^{tf} f(t) dt ≈ Σ weights * f(times) (weights in s). Mapping of
    seed eq. 6.27: t = (b - a)/2 x + (b + a)/2, dt = (b - a)/2 dx.
    """
    knots = np.asarray(knots, dtype=np.float64)
    if knots.ndim != 1 or knots.size < 2:
        raise ValueError(f"knots must be a 1-D array of >= 2 times, got shape {knots.shape}")
    if not np.all(np.isfinite(knots)):
        raise ValueError(f"knots must be finite, got {knots}")
    if not np.all(np.diff(knots) > 0):
        raise ValueError(f"knots must be strictly increasing, got {knots}")
    x, w = _leggauss(_check_n_g(n_g))
    half = 0.5 * np.diff(knots)                    # (n_p,)
    mid = 0.5 * (knots[1:] + knots[:-1])           # (n_p,)
    times = mid[:, None] + half[:, None] * x[None, :]
    weights = half[:, None] * w[None, :]
    return times.reshape(-1), weights.reshape(-1)
