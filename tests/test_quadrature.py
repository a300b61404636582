"""Gauss–Legendre quadrature: seed Table 6.1 and exactness of degree 2 n_g - 1."""
import numpy as np
import pytest
from numpy.polynomial import Polynomial

import jrider  # noqa: F401  (float64)
from jrider.problem.quadrature import gauss_legendre, piecewise_rule

# Seed Table 6.1, as printed: (weight, node). Nine decimals each; x3, x4 are printed
# as ±0.2386191860, a tenth decimal that is truncated, not rounded (the root is
# 0.23861918608...), so they are compared to nine decimals like the others.
TABLE_6_1 = [
    (0.171324492, -0.932469514),
    (0.360761573, -0.661209386),
    (0.467913935, -0.2386191860),
    (0.467913935, 0.2386191860),
    (0.360761573, 0.661209386),
    (0.171324492, 0.932469514),
]
KNOTS = np.array([0.0, 0.13, 0.5, 0.55, 0.9, 1.2])  # non-uniform on purpose


def test_six_points_match_seed_table_6_1():
    x, w = gauss_legendre(6)
    for i, (wi, xi) in enumerate(TABLE_6_1):
        # to the printed digits: within half a unit of the ninth decimal
        assert abs(w[i] - wi) <= 0.5e-9, (i, w[i], wi)
        assert abs(x[i] - xi) <= 0.5e-9, (i, x[i], xi)
    assert np.all(np.diff(x) > 0)


class _CentredPoly:
    """Σ c_i (t - m)^i with its exact integral: centred so that neither the value nor the
    reference integral loses digits to cancellation (global monomials would)."""

    def __init__(self, coef, m):
        self.p, self.m = Polynomial(coef), m

    def __call__(self, t):
        return self.p(np.asarray(t) - self.m)

    def integral(self, a, b):
        P = self.p.integ()
        return P(b - self.m) - P(a - self.m)


def _check_exact(q, t, w, a, b):
    exact = q.integral(a, b)
    approx = np.sum(w * q(t))
    # relative to the integral of |q| (the scale of the summands' rounding)
    assert abs(approx - exact) <= 1e-13 * max(abs(exact), np.sum(w * np.abs(q(t))))


@pytest.mark.parametrize("n_g", [1, 2, 3, 4, 6, 8])
def test_exact_for_degree_2ng_minus_1_on_each_piece_and_interval(n_g):
    rng = np.random.default_rng(n_g)
    times, weights = piecewise_rule(KNOTS, n_g)
    deg = 2 * n_g - 1
    # whole interval: a polynomial of degree 2 n_g - 1 is one on every piece too
    _check_exact(_CentredPoly(rng.normal(size=deg + 1), 0.6), times, weights,
                 KNOTS[0], KNOTS[-1])
    # each piece separately, with a different polynomial per piece
    tp, wp = times.reshape(-1, n_g), weights.reshape(-1, n_g)
    for k in range(KNOTS.size - 1):
        m = 0.5 * (KNOTS[k] + KNOTS[k + 1])
        # scale coefficients by the half-width so every term matters on the piece
        hw = 0.5 * (KNOTS[k + 1] - KNOTS[k])
        coef = rng.normal(size=deg + 1) / hw ** np.arange(deg + 1)
        _check_exact(_CentredPoly(coef, m), tp[k], wp[k], KNOTS[k], KNOTS[k + 1])


@pytest.mark.parametrize("n_g", [1, 2, 3, 6])
def test_not_exact_for_degree_2ng(n_g):
    # (t - m)^(2 n_g) on a piece: the rule's error is a nonzero multiple of its
    # 2 n_g-th derivative, so this shows the exactness test above can fail.
    times, weights = piecewise_rule(KNOTS, n_g)
    a, b = KNOTS[0], KNOTS[1]
    m = 0.5 * (a + b)
    p = Polynomial([-m, 1.0]) ** (2 * n_g)
    exact = p.integ()(b) - p.integ()(a)
    approx = np.sum(weights[:n_g] * p(times[:n_g]))
    assert abs(approx - exact) > 1e-6 * abs(exact)


def test_layout_and_weights():
    n_g = 6
    times, weights = piecewise_rule(KNOTS, n_g)
    assert times.shape == weights.shape == ((KNOTS.size - 1) * n_g,)
    tp = times.reshape(-1, n_g)
    assert np.all(tp > KNOTS[:-1, None]) and np.all(tp < KNOTS[1:, None])
    assert np.all(np.diff(times) > 0)
    np.testing.assert_allclose(weights.reshape(-1, n_g).sum(1), np.diff(KNOTS), rtol=1e-14)
    assert np.all(weights > 0)


def test_cached_rule_not_mutable_by_callers():
    x, w = gauss_legendre(6)
    x[:] = 0.0
    assert gauss_legendre(6)[0][0] == pytest.approx(-0.9324695142)


@pytest.mark.parametrize("knots, n_g, match", [
    ([0.0, 0.5, 0.5, 1.0], 6, "strictly increasing"),
    ([1.0, 0.0], 6, "strictly increasing"),
    ([0.0], 6, ">= 2"),
    ([0.0, np.nan], 6, "finite"),
    ([0.0, 1.0], 0, "n_g must be >= 1"),
])
def test_bad_input(knots, n_g, match):
    with pytest.raises(ValueError, match=match):
        piecewise_rule(knots, n_g)
    with pytest.raises(TypeError):
        gauss_legendre(2.5)
