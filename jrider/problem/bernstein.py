"""Joint-angle bounds that hold at every instant: Bernstein coefficients of the pieces.

On an interval, a polynomial of degree d written in the Bernstein basis,
p(x) = Σ_q β_q C(d, q) x^q (1 - x)^(d - q) for x in [0, 1], lies within the convex hull
of its coefficients: min β <= p(x) <= max β. So lo <= β_q <= hi for every q is a
*sufficient* condition for lo <= p(x) <= hi on the whole interval. Each joint angle is a
polynomial on each piece whose coefficients are affine in the design vector a and the
boundary values b (:mod:`jrider.problem.parameterisation`), so the Bernstein
coefficients are too: ``β = G a + H b`` with static G, H. Bounding them is an exact,
affine, sufficient condition for the limits at every t in [t0, tf].

The hull of a piece's coefficients can be looser than the range of the polynomial;
splitting each piece into ``subdivisions`` equal parts (what de Casteljau's algorithm
does) gives each part its own, tighter hull, which converges to the range as the parts
shrink (quadratically in their length).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from jrider.problem.parameterisation import AffineMap, PiecewisePolynomial

__all__ = ["BernsteinMap", "bernstein_basis", "bernstein_map"]


def bernstein_basis(x, degree: int) -> np.ndarray:
    """(..., degree + 1) Bernstein basis polynomials of ``degree`` at x (...,) in [0, 1]."""
    x = np.asarray(x, np.float64)[..., None]
    q = np.arange(degree + 1)
    binom = np.array([math.comb(degree, int(k)) for k in q], np.float64)
    return binom * x ** q * (1.0 - x) ** (degree - q)


class BernsteinMap(NamedTuple):
    """The Bernstein coefficients of every joint angle on every part of every piece.

    coefficients: AffineMap, β_flat = G a + H b.reshape(-1), rows ordered like
                  :meth:`PiecewisePolynomial.design_matrices` with one "time" per
                  coefficient: row i*n_j + j is joint j's coefficient i, where
                  i = (k * subdivisions + s) * (d + 1) + q (piece k, part s, index q).
    intervals:    (n_p * subdivisions, 2) start and end time (s) of each part.
    subdivisions: parts per piece.
    """

    coefficients: AffineMap
    intervals: np.ndarray
    subdivisions: int


def _sample_points(degree: int) -> np.ndarray:
    # Chebyshev points inside (0, 1): the Bernstein collocation matrix is well conditioned
    # there, and no point lies on a knot, where the right-hand piece would be evaluated.
    m = np.arange(degree + 1)
    return 0.5 - 0.5 * np.cos((2 * m + 1) * np.pi / (2 * (degree + 1)))


def bernstein_map(spec: PiecewisePolynomial, subdivisions: int = 1) -> BernsteinMap:
    """The affine map from (a, b) to the Bernstein coefficients of θ on each part."""
    if isinstance(subdivisions, bool) or not isinstance(subdivisions, (int, np.integer)):
        raise TypeError(f"subdivisions must be an integer, got {subdivisions!r}")
    if subdivisions < 1:
        raise ValueError(f"subdivisions must be >= 1, got {subdivisions}")
    d, S = spec.degree, int(subdivisions)
    x = _sample_points(d)
    to_bernstein = np.linalg.inv(bernstein_basis(x, d))       # values at x -> coefficients
    edges = spec.t0 + (spec.tf - spec.t0) * np.arange(spec.n_pieces * S + 1) / (spec.n_pieces * S)
    intervals = np.stack([edges[:-1], edges[1:]], axis=1)
    times = (intervals[:, :1] + (intervals[:, 1:] - intervals[:, :1]) * x).reshape(-1)
    G, H = spec.design_matrices(times, orders=(0,))[0]
    n_j = spec.n_joints
    # Per part and joint: coefficients = to_bernstein @ (values at the part's points).
    G = np.einsum("qp,ipjn->iqjn", to_bernstein, G.reshape(len(intervals), d + 1, n_j, -1))
    H = np.einsum("qp,ipjn->iqjn", to_bernstein, H.reshape(len(intervals), d + 1, n_j, -1))
    rows = len(intervals) * (d + 1) * n_j
    return BernsteinMap(AffineMap(G.reshape(rows, -1), H.reshape(rows, -1)), intervals, S)
