"""Piecewise-polynomial parameterisation: conditions, counts, exact derivatives, layouts."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.polynomial import Legendre

import jrider  # noqa: F401  (float64)
from jrider.problem.parameterisation import Boundary, PiecewisePolynomial, boundary_values, projection
from jrider.problem.quadrature import piecewise_rule

# Seed Table A.21 posture (deg), in jrider.physics.model.JOINT_NAMES order; only used as test data here.
POSTURE = np.deg2rad([51.0, 69.0, -110.0, 0.0, 0.0, 70.0, -35.0, 0.0, 0.0, 0.0])


def _random(spec, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=spec.n_params)
    posture = rng.uniform(-1.5, 1.5, spec.n_joints)
    b = boundary_values(posture, rng.normal(size=spec.n_joints),
                        rng.normal(size=spec.n_joints),
                        final_posture=rng.uniform(-1.5, 1.5, spec.n_joints),
                        final_rate=rng.normal(size=spec.n_joints),
                        final_acceleration=rng.normal(size=spec.n_joints))
    return jnp.asarray(a), b


def _piece_derivs(spec, c, k, s, order):
    """Independent evaluation (numpy Legendre class) of d^r θ/dt^r on piece k at local s.

    c: (n_j, n_p, d_p + 1). Returns (value (n_j,), scale (n_j,)), scale = Σ_m of the
    terms' magnitudes |c_m φ_m^(r)|: the size of the rounding error to expect. Used to
    take one-sided limits at the knots.
    """
    norm = np.sqrt(spec.n_pieces * (2 * np.arange(spec.degree + 1) + 1))
    basis = np.array([Legendre.basis(m).deriv(order)(2 * s - 1) if order
                      else Legendre.basis(m)(2 * s - 1) for m in range(spec.degree + 1)])
    terms = np.asarray(c[:, k, :]) * norm * basis * (2 / spec.step) ** order
    return terms.sum(axis=1), np.abs(terms).sum(axis=1)


SPECS = [
    PiecewisePolynomial(),
    PiecewisePolynomial(n_pieces=8),
    PiecewisePolynomial(boundary="periodic"),
    PiecewisePolynomial(n_pieces=6, degree=5, continuity=3, t0=0.2, tf=2.0,
                        boundary=["fixed_periodic", "periodic", "fixed", "fixed_start",
                                  "fixed_end", "free", Boundary("fixed", order=2),
                                  Boundary("periodic", order=1), "free", "fixed_periodic"]),
    PiecewisePolynomial(n_pieces=6, degree=9, continuity=4, n_joints=3,
                        boundary=["fixed_periodic", "periodic", "free"]),
]


# ----------------------------------------------------------------------- counts


def test_thesis_default_has_ten_parameters():
    spec = PiecewisePolynomial()
    assert (spec.t0, spec.tf, spec.n_pieces, spec.degree, spec.continuity) == (0.0, 1.2, 4, 3, 2)
    assert spec.n_params == 10
    assert spec.params_per_joint == (1,) * 10
    np.testing.assert_allclose(spec.knots, [0.0, 0.3, 0.6, 0.9, 1.2], atol=1e-15)


@pytest.mark.parametrize("n_p, d_p, d_c", [(4, 3, 2), (8, 3, 2), (12, 3, 2), (5, 3, 2),
                                           (4, 5, 2), (6, 4, 3), (4, 3, 1), (3, 5, 4)])
def test_fixed_periodic_count(n_p, d_p, d_c):
    # per joint: n_p (d_p + 1) coefficients - (d_c + 1)(n_p - 1) continuity - 6 boundary
    spec = PiecewisePolynomial(n_pieces=n_p, degree=d_p, continuity=d_c)
    expected = n_p * (d_p + 1) - (d_c + 1) * (n_p - 1) - 6
    assert spec.params_per_joint == (expected,) * 10
    assert spec.n_params == 10 * expected


def test_richer_counts():
    assert PiecewisePolynomial(n_pieces=8).n_params == 50     # 5 parameters a joint
    assert PiecewisePolynomial(n_pieces=12).n_params == 90
    # periodic only: 16 - 9 - 3 = 4 per joint, 30 more than the thesis' 10
    assert PiecewisePolynomial(boundary="periodic").n_params == 40
    assert PiecewisePolynomial(boundary="free").n_params == 70          # 16 - 9
    assert PiecewisePolynomial(boundary="fixed").n_params == 50         # 16 - 9 - 2
    # three C2 cubics with fixed-periodic ends are fully determined: 0 parameters
    assert PiecewisePolynomial(n_pieces=3).n_params == 0
    # mixed: joint 3 free, the others fixed periodic
    kinds = ["fixed_periodic"] * 10
    kinds[3] = "free"
    spec = PiecewisePolynomial(boundary=kinds)
    assert spec.params_per_joint == (1, 1, 1, 7, 1, 1, 1, 1, 1, 1)
    assert spec.joint_slices[3] == slice(3, 10) and spec.joint_slices[4] == slice(10, 11)


def test_redundant_but_consistent_conditions_are_accepted():
    # linear pieces, periodic to order 3: θ̇ periodicity is 0 = 0 on one line, θ̈, θ⃛ rows
    # vanish; 4 conditions on 2 coefficients but consistent: the constant remains.
    spec = PiecewisePolynomial(n_pieces=1, degree=1, continuity=0, n_joints=2,
                               boundary=Boundary("periodic", order=3))
    assert spec.params_per_joint == (1, 1)


# ----------------------------------------------------------------- conditions


@pytest.mark.parametrize("spec", SPECS)
def test_continuity_at_every_interior_knot(spec):
    for seed in range(3):
        a, b = _random(spec, seed)
        c = np.asarray(spec.coefficients(a, b))
        for k in range(spec.n_pieces - 1):
            for r in range(spec.continuity + 2):
                left, sl = _piece_derivs(spec, c, k, 1.0, r)
                right, sr = _piece_derivs(spec, c, k + 1, 0.0, r)
                jump = np.abs(left - right)
                # relative to the magnitude of the summed terms (rounding scale)
                scale = np.maximum(1.0, np.maximum(sl, sr))
                if r <= spec.continuity:
                    assert np.all(jump <= 1e-12 * scale), (k, r, jump)
                else:
                    # order d_c + 1 jumps for random a (joints with parameters)
                    has = np.array(spec.params_per_joint) > 0
                    assert np.all(jump[has] > 1e-6), (k, r, jump)


def _at_ends(spec, a, b, r):
    """d^r θ/dt^r at (t0, tf): values (2, n_j) from evaluate, rounding scales (2, n_j)."""
    t = jnp.array([spec.t0, spec.tf])
    c = np.asarray(spec.coefficients(a, b))
    scales = [_piece_derivs(spec, c, 0, 0.0, r)[1], _piece_derivs(spec, c, -1, 1.0, r)[1]]
    return np.asarray(spec.evaluate(a, b, t, order=r)), np.maximum(1.0, np.array(scales))


@pytest.mark.parametrize("spec", SPECS)
def test_boundary_conditions(spec):
    a, b = _random(spec, 1)
    a2, _ = _random(spec, 2)
    bn = np.asarray(b)
    top = max(bc.resolved_order(spec.continuity) for bc in spec.boundary)
    for r in range(top + 1):
        v, scale = _at_ends(spec, a, b, r)
        w, _ = _at_ends(spec, a2, b, r)
        tol = 1e-12 * scale       # (2, n_j), relative to the summed terms' magnitude
        for j, bc in enumerate(spec.boundary):
            if r > bc.resolved_order(spec.continuity):
                continue
            (v0, v1), (w0, w1), (e0, e1) = v[:, j], w[:, j], tol[:, j]
            if bc.kind == "fixed_periodic":
                assert abs(v0 - bn[j, 0, r]) <= e0 and abs(v1 - bn[j, 0, r]) <= e1
            elif bc.kind == "periodic":
                assert abs(v0 - v1) <= max(e0, e1)
                assert abs(v0 - w0) > 1e-6          # ... and the value itself is free
            elif bc.kind == "fixed":
                if bc.at in ("start", "both"):
                    assert abs(v0 - bn[j, 0, r]) <= e0
                else:
                    assert abs(v0 - w0) > 1e-6
                if bc.at in ("end", "both"):
                    assert abs(v1 - bn[j, 1, r]) <= e1
                else:
                    assert abs(v1 - w1) > 1e-6


def test_thesis_default_boundary_values_table_a21():
    spec = PiecewisePolynomial()
    b = boundary_values(POSTURE)              # rate 0.5 rad/s, acceleration 0.5 rad/s²
    a = jnp.asarray(np.random.default_rng(3).normal(size=10))
    th, thd, thdd = spec.angles(a, b, jnp.array([0.0, 1.2]))
    np.testing.assert_allclose(th, np.stack([POSTURE] * 2), atol=1e-12)
    np.testing.assert_allclose(thd, 0.5, atol=1e-12)
    np.testing.assert_allclose(thdd, 0.5, atol=1e-12)


def test_constraint_matrices_and_null_space():
    for spec in SPECS:
        N = spec.N
        np.testing.assert_allclose(N.T @ N, np.eye(spec.n_params), atol=1e-12)
        n_c = spec.n_coefficients
        for j, sl in enumerate(spec.joint_slices):
            C, E, labels = spec.joint_constraints(j)
            assert len(labels) == C.shape[0] == E.shape[0]
            rows = slice(j * n_c, (j + 1) * n_c)
            scale = np.maximum(1.0, np.abs(C).max(axis=1, initial=0.0))[:, None]
            assert np.all(np.abs(C @ N[rows, sl]) <= 1e-12 * scale)
            Pj = spec.P[rows, j * 6:(j + 1) * 6]
            assert np.all(np.abs(C @ Pj - E) <= 1e-11 * scale)
            # block structure: joint j's coefficients use only its own block of a
            mask = np.ones(spec.n_params, bool)
            mask[sl] = False
            assert np.all(N[rows][:, mask] == 0)


def test_joint_depends_only_on_its_block():
    spec = SPECS[3]
    a, b = _random(spec, 4)
    t = jnp.linspace(spec.t0, spec.tf, 37)
    base = np.asarray(spec.evaluate(a, b, t))
    for j, sl in enumerate(spec.joint_slices):
        if sl.stop == sl.start:
            continue
        moved = np.asarray(spec.evaluate(a.at[sl].add(0.3), b, t))
        changed = np.abs(moved - base).max(axis=0) > 1e-9
        assert changed[j] and changed.sum() == 1


def test_scaling_a_is_rms_of_free_motion():
    # |a_j| = RMS over [t0, tf] of θ_j(a, b) - θ_j(0, b), whatever n_p and d_p
    for spec in SPECS:
        a, b = _random(spec, 5)
        t, w = piecewise_rule(spec.knots, spec.degree + 1)       # exact for θ²
        d = np.asarray(spec.evaluate(a, b, t) - spec.evaluate(jnp.zeros_like(a), b, t))
        ms = (w[:, None] * d ** 2).sum(0) / (spec.tf - spec.t0)
        expect = [float(np.sum(np.asarray(a[sl]) ** 2)) for sl in spec.joint_slices]
        np.testing.assert_allclose(ms, expect, rtol=1e-11, atol=1e-13)


def test_particular_solution_is_still_and_shift_equivariant():
    spec = PiecewisePolynomial()
    t = jnp.linspace(0.0, 1.2, 121)
    # zero rates: a = 0 holds the posture exactly
    th, thd, _ = spec.angles(jnp.zeros(10), boundary_values(POSTURE, 0.0, 0.0), t)
    np.testing.assert_allclose(th, np.broadcast_to(POSTURE, th.shape), atol=1e-12)
    np.testing.assert_allclose(thd, 0.0, atol=1e-11)
    # shifting the posture by δ shifts θ by δ at any a
    a = jnp.asarray(np.random.default_rng(6).normal(size=10))
    b = boundary_values(POSTURE)
    shifted = spec.evaluate(a, boundary_values(POSTURE + 0.2), t)
    np.testing.assert_allclose(shifted - spec.evaluate(a, b, t), 0.2, atol=1e-12)


# -------------------------------------------------------------- exact derivatives


@pytest.mark.parametrize("spec", SPECS)
def test_derivatives_match_central_differences(spec):
    a, b = _random(spec, 7)
    rng = np.random.default_rng(8)
    # interior points of the pieces (finite differences must not straddle a knot)
    k = rng.integers(0, spec.n_pieces, 20)
    t = spec.t0 + (k + rng.uniform(0.05, 0.95, 20)) * spec.step
    h = 1e-5 * spec.step
    f = [np.asarray(spec.evaluate(a, b, jnp.asarray(t + s * h))) for s in (-1, 0, 1)]
    th, thd, thdd = (np.asarray(x) for x in spec.angles(a, b, jnp.asarray(t)))
    np.testing.assert_allclose(th, f[1], rtol=0, atol=1e-14 * np.abs(f[1]).max())
    fd1 = (f[2] - f[0]) / (2 * h)
    np.testing.assert_allclose(thd, fd1, rtol=1e-6, atol=1e-6 * np.abs(thd).max())
    g = [np.asarray(spec.evaluate(a, b, jnp.asarray(t + s * h), order=1)) for s in (-1, 1)]
    fd2 = (g[1] - g[0]) / (2 * h)
    np.testing.assert_allclose(thdd, fd2, rtol=1e-6, atol=1e-6 * np.abs(thdd).max())
    # evaluate(order=r) agrees with angles()
    np.testing.assert_allclose(spec.evaluate(a, b, jnp.asarray(t), order=2), thdd, rtol=1e-14)


def test_time_derivative_by_autodiff_is_the_analytic_one():
    spec = PiecewisePolynomial(n_pieces=8)
    a, b = _random(spec, 9)
    t = jnp.array([0.0, 0.07, 0.15, 0.6, 0.91, 1.2])
    th_dot = jax.vmap(jax.jacfwd(lambda s: spec.evaluate(a, b, s)))(t)
    th_ddot = jax.vmap(jax.jacfwd(jax.jacfwd(lambda s: spec.evaluate(a, b, s))))(t)
    np.testing.assert_allclose(th_dot, spec.evaluate(a, b, t, 1), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(th_ddot, spec.evaluate(a, b, t, 2), rtol=1e-12, atol=1e-10)


def test_evaluate_shapes():
    spec = PiecewisePolynomial()
    a, b = _random(spec)
    assert spec.evaluate(a, b, 0.4).shape == (10,)
    assert spec.evaluate(a, b, jnp.zeros((3, 5))).shape == (3, 5, 10)
    assert spec.coefficients(a, b).shape == (10, 4, 4)
    assert b.shape == spec.b_shape == (10, 2, 3)
    with pytest.raises(ValueError, match="a must have shape"):
        spec.evaluate(a[:5], b, 0.1)
    with pytest.raises(ValueError, match="b must have shape"):
        spec.evaluate(a, b[:3], 0.1)
    with pytest.raises(ValueError, match="expected"):
        spec.boundary_values(POSTURE[:4])


# ------------------------------------------------------------ design matrices


@pytest.mark.parametrize("spec", SPECS)
def test_design_matrices_reproduce_evaluate(spec):
    a, b = _random(spec, 10)
    qt, _ = spec.quadrature(6)
    times = np.concatenate([spec.knots, qt, np.arange(spec.t0, spec.tf, 1 / 30)])
    maps = spec.design_matrices(times)
    T, n_j = times.size, spec.n_joints
    for r, (G, H) in enumerate(maps):
        assert G.shape == (T * n_j, spec.n_params) and H.shape == (T * n_j, n_j * 6)
        flat = G @ np.asarray(a) + H @ np.asarray(b).reshape(-1)
        ref = np.asarray(spec.evaluate(a, b, jnp.asarray(times), order=r))
        scale = np.abs(ref).max()
        np.testing.assert_allclose(flat.reshape(T, n_j), ref, atol=1e-12 * scale)
        np.testing.assert_allclose(maps[r](a, b), ref, atol=1e-12 * scale)
        # block sparsity: row (i, j) uses only joint j's parameters and boundary values
        G3 = G.reshape(T, n_j, -1)
        H3 = H.reshape(T, n_j, n_j, 6)
        for j, sl in enumerate(spec.joint_slices):
            mask = np.ones(spec.n_params, bool)
            mask[sl] = False
            assert np.all(G3[:, j][:, mask] == 0)
            assert np.all(np.delete(H3[:, j], j, axis=1) == 0)


def test_design_matrices_reject_times_outside():
    with pytest.raises(ValueError, match=r"\[t0, tf\]"):
        PiecewisePolynomial().design_matrices([0.0, 1.3])


# ------------------------------------------------------------ jit, vmap, hashing


def test_jit_vmap_over_postures_without_recompiling():
    spec = PiecewisePolynomial()
    t, _ = spec.quadrature()
    a = jnp.asarray(np.random.default_rng(11).normal(size=10))

    @jax.jit
    def f(posture, rate):
        return jax.vmap(lambda p: spec.angles(a, boundary_values(p, rate), t))(posture)

    rng = np.random.default_rng(12)
    P1, P2 = rng.normal(size=(2, 5, 10))
    out1 = f(P1, 0.5)
    out2 = f(P2, 0.3)
    assert f._cache_size() == 1
    for i in range(5):
        ref = spec.angles(a, boundary_values(P2[i], 0.3), t)
        for x, y in zip(out2, ref):
            np.testing.assert_allclose(x[i], y, rtol=1e-13, atol=1e-13)
    assert out1[0].shape == (5, t.size, 10)


def test_hashable_static_config():
    s1 = PiecewisePolynomial()
    s2 = PiecewisePolynomial(boundary=["fixed_periodic"] * 10, tf=1.2)
    assert s1 == s2 and hash(s1) == hash(s2)
    assert s1 != PiecewisePolynomial(n_pieces=8)
    f = jax.jit(lambda spec, a, b: spec.evaluate(a, b, 0.5), static_argnums=0)
    a, b = _random(s1)
    f(s1, a, b)
    f(s2, a + 1, b)
    assert f._cache_size() == 1
    s8 = dataclasses.replace(s1, n_pieces=8)
    assert s8.n_params == 50
    with pytest.raises(dataclasses.FrozenInstanceError):
        s1.n_pieces = 5
    with pytest.raises(ValueError):
        s1.N[0, 0] = 1.0                          # derived arrays are read-only


# ------------------------------------------------------------------- bad input


def test_overdetermined_raises_naming_the_joint():
    with pytest.raises(ValueError, match=r"joint 0: .*fixed_periodic.*6 conditions on 4"):
        PiecewisePolynomial(n_pieces=1, degree=3, continuity=2)
    kinds = ["free"] * 10
    kinds[3] = "fixed_periodic"
    with pytest.raises(ValueError, match=r"joint 3: .*over-determines.*b\[3, 0, 1\]"):
        PiecewisePolynomial(n_pieces=2, boundary=kinds)
    # fixed θ, θ̇, θ̈ at both ends on one cubic: 6 conditions on 4 coefficients
    with pytest.raises(ValueError, match=r"joint 1: .*'fixed'"):
        PiecewisePolynomial(n_pieces=1, n_joints=2,
                            boundary=["free", Boundary("fixed", order=2)])


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_pieces=0), "n_pieces must be >= 1, got 0"),
    (dict(continuity=3), r"continuity=3, degree=3"),
    (dict(continuity=-1), "continuity must be >= 0, got -1"),
    (dict(tf=0.0), "tf must be > t0, got t0=0.0, tf=0.0"),
    (dict(t0=2.0), "tf must be > t0"),
    (dict(boundary="periodical"), "unknown boundary kind 'periodical'"),
    (dict(boundary=["fixed_periodic"] * 9), "boundary has 9 entries.*n_joints=10"),
    (dict(n_joints=0), "n_joints must be >= 1"),
])
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PiecewisePolynomial(**kwargs)


def test_bad_boundary_specs():
    with pytest.raises(ValueError, match="unknown boundary kind 'cyclic'"):
        Boundary("cyclic")
    with pytest.raises(ValueError, match="order must be <= 2"):
        Boundary("fixed", order=3)
    with pytest.raises(ValueError, match="kind 'fixed' only"):
        Boundary("periodic", at="start")
    with pytest.raises(TypeError, match="n_pieces must be an integer"):
        PiecewisePolynomial(n_pieces=4.5)
    with pytest.raises(TypeError):
        PiecewisePolynomial(boundary=3)


# -- projection between piece counts (the coarse-to-fine start) ------------------------

def test_projection_onto_nested_pieces_is_exact():
    # 4 pieces nest in 12 (same degree, continuity, boundary): the same trajectories,
    # so the projected parameters give the same angles, rates and accelerations
    src = PiecewisePolynomial(n_pieces=4)
    dst = dataclasses.replace(src, n_pieces=12)
    a, b = _random(src, seed=3)
    a_dst = projection(src, dst)(a, b)
    t = np.random.default_rng(4).uniform(src.t0, src.tf, 301)
    for r in range(3):
        np.testing.assert_allclose(dst.evaluate(a_dst, b, t, r), src.evaluate(a, b, t, r),
                                   rtol=0, atol=1e-10 * 10.0 ** r)


def test_projection_is_the_l2_nearest_trajectory():
    # 8 pieces do not nest in 12: the error of the fit is L2-orthogonal to every
    # trajectory change dst allows. Checked with a 10-point Gauss rule on 48 pieces
    # (48 = lcm(8, 12) * 2), other nodes than the projection's own (exact: degree 6 <= 19)
    src = PiecewisePolynomial(n_pieces=8, boundary="periodic")
    dst = dataclasses.replace(src, n_pieces=12)
    a, b = _random(src, seed=5)
    a_dst = np.asarray(projection(src, dst)(a, b))
    t, w = piecewise_rule(np.linspace(src.t0, src.tf, 49), 10)
    (G, _), = dst.design_matrices(t, (0,))
    err = np.asarray(dst.evaluate(a_dst, b, t) - src.evaluate(a, b, t)).reshape(-1)
    inner = G.T @ (np.repeat(w, dst.n_joints) * err)          # <d theta/d a_k, error>
    assert np.max(np.abs(err)) > 1e-3                           # not a nested pair
    np.testing.assert_allclose(inner, 0.0, atol=1e-12)


def test_projection_maps_batches_and_checks_its_specs():
    src = PiecewisePolynomial(n_pieces=4)
    dst = dataclasses.replace(src, n_pieces=8)
    P = projection(src, dst)
    pairs = [_random(src, seed=k) for k in range(3)]
    A = np.stack([np.asarray(a) for a, _ in pairs])
    Bv = np.stack([np.asarray(b) for _, b in pairs])
    np.testing.assert_allclose(P(A, Bv), np.stack([P(a, b) for a, b in pairs]), rtol=0, atol=1e-14)
    same = projection(dst, dst)
    np.testing.assert_allclose(same.M, np.eye(dst.n_params), atol=1e-12)
    np.testing.assert_allclose(same.K, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="same tf: 1.2 against 1.0"):
        projection(src, dataclasses.replace(dst, tf=1.0))
