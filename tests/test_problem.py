"""The optimisation problem: sizes, exact gradients, residual form, traced inputs, errors."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jrider
from jrider.physics import data
from jrider.problem.core import normalised_weights, sitting_trot, sudden_stop


@pytest.fixture(scope="module")
def trot4():
    return sitting_trot(formulation="thesis", limits="grid")


@pytest.fixture(scope="module")
def trot8():
    return sitting_trot(formulation="thesis", n_pieces=8, limits="grid")


def test_thesis_default_has_ten_parameters(trot4):
    assert trot4.n_params == 10
    assert sitting_trot(formulation="thesis", n_pieces=8, limits="grid").n_params == 50


def test_grids():
    assert sitting_trot(formulation="thesis", grid="frames", limits="grid").grid.size == 37          # 1.2 s at 30 fps
    assert sitting_trot(formulation="thesis", grid="quadrature", limits="grid").grid.size == 24
    np.testing.assert_allclose(sitting_trot(formulation="thesis", grid="knots", limits="grid").grid, [0, 0.3, 0.6, 0.9, 1.2])


def test_residual_reproduces_objective_and_terms(trot8):
    a = jnp.asarray(np.random.default_rng(0).normal(size=50) * 0.1)
    r = trot8.residual(a)
    J = trot8.objective(a)
    np.testing.assert_allclose(jnp.sum(r * r), J, rtol=1e-13)
    np.testing.assert_allclose(jnp.sum(trot8.cost_terms(a)), J, rtol=1e-13)
    # the terms are integrals of the weighted squares: check one against a fine trapezoid
    t = np.linspace(0, 1.2, 4801)
    ev = trot8.evaluate(a, times=t)
    f2 = np.sum(np.asarray(ev.horse_force) ** 2, axis=1)
    np.testing.assert_allclose(np.trapezoid(f2, t), trot8.cost_terms(a)[11], rtol=1e-5)


def _fd_check(f, a, h=1e-6, rtol=1e-6):
    """Jacobian of f at a vs central differences, relative to the Jacobian's scale."""
    J = np.asarray(jax.jit(jax.jacfwd(f))(a))
    Jr = np.asarray(jax.jit(jax.jacrev(f))(a))
    E = h * jnp.eye(a.size)
    fv = jax.jit(jax.vmap(f))
    fd = (np.asarray(fv(a + E)) - np.asarray(fv(a - E))).T / (2 * h)
    scale = np.max(np.abs(J)) + 1e-300
    assert np.max(np.abs(J - fd)) / scale < rtol
    np.testing.assert_allclose(J, Jr, rtol=1e-10, atol=1e-10 * scale)


@pytest.mark.slow
def test_gradients_match_finite_differences(trot8):
    # (the default run checks the riding problem's derivatives against central
    # differences in test_conditions.py, and these functions' structured derivatives
    # against JAX's below)
    rng = np.random.default_rng(1)
    a = jnp.asarray(rng.normal(size=50) * 0.2)
    p = trot8.params
    _fd_check(lambda x: trot8.nlp.objective(x, p)[None] / 1e6, a, h=1e-5)
    _fd_check(lambda x: trot8.nlp.equality(x, p), a)
    _fd_check(lambda x: trot8.nlp.inequality(x, p), a)


def _moved_point(problem, *, seed, mass_factor):
    """(rng, a, p): a random design vector (scale 0.1) and the problem's parameters with
    random weights in [0.1, 3] and the rider's masses times mass_factor, drawn in that
    order from default_rng(seed), whose later draws the caller continues."""
    rng = np.random.default_rng(seed)
    a = jnp.asarray(rng.normal(size=problem.n_params) * 0.1)
    model = problem.params.model
    p = problem.params.replace(weights=jnp.asarray(rng.uniform(0.1, 3.0, size=12)),
                               model=model.replace(mass=model.mass * mass_factor))
    return rng, a, p


def test_structured_jacobian_equals_forward_mode(trot8):
    """NLP.stacked_jacobian (30 per-time tangents mapped to a) against jax.jacfwd of the
    stacked function: at a random point, with other weights and rider masses, and under
    vmap over parameters (what a sweep does)."""
    nlp = trot8.nlp
    assert nlp.stacked_jacobian is not None
    rng = np.random.default_rng(5)
    a = jnp.asarray(rng.normal(size=50) * 0.1)
    ps = [trot8.params,
          trot8.params.replace(weights=jnp.asarray(rng.uniform(0.1, 3.0, size=12)),
                               model=trot8.params.model.replace(
                                   mass=trot8.params.model.mass * 1.1))]
    ref = jax.jit(lambda x, p: (nlp.stack(x, p), jax.jacfwd(nlp.stack)(x, p)))
    new = jax.jit(nlp.stacked_jacobian)
    for p in ps:
        (F, JF), (F_ref, JF_ref) = new(a, p), ref(a, p)
        np.testing.assert_allclose(F, F_ref, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(JF, JF_ref, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(JF_ref))))
    # the torque limits are two-sided, as the NLP declares (the QP relies on it)
    assert nlp.inequality_pairs
    m_ne = nlp.residual(a, ps[0]).size + nlp.n_equality()
    Jg = np.asarray(new(a, ps[1])[1][m_ne:])
    h = Jg.shape[0] // 2
    assert Jg.shape[0] == nlp.n_inequality() and np.array_equal(Jg[:h], -Jg[h:])
    batched = jax.tree.map(lambda *l: jnp.stack(l), *ps)
    JF_b = jax.jit(jax.vmap(nlp.stacked_jacobian, in_axes=(None, 0)))(a, batched)[1]
    for i, p in enumerate(ps):
        np.testing.assert_allclose(JF_b[i], ref(a, p)[1], rtol=1e-12,
                                   atol=1e-12 * float(jnp.max(jnp.abs(JF_b[i]))))


@pytest.mark.slow
def test_stacked_equals_the_walk_form(trot8):
    """NLP.stacked (the inverse dynamics on whole link arrays, rnea_rows_compact, once
    for all times) against the problem's residual, equality and torque limits (the
    link-by-link walk, rnea_rows), and NLP.stacked_jacobian (13 per-time cotangents)
    against jax.jacfwd of the walk form, at other parameters too."""
    nlp = trot8.nlp
    assert nlp.stacked is not None and nlp.stacked_jacobian is not None
    walk = dataclasses.replace(nlp, stacked=None, stacked_jacobian=None, stacked_hessian=None)
    rng, a, p = _moved_point(trot8, seed=6, mass_factor=0.9)
    F, JF = jax.jit(nlp.stack_and_jacobian)(a, p)
    F_ref, JF_ref = jax.jit(walk.stack_and_jacobian)(a, p)
    assert F.dtype == JF.dtype == jnp.float64
    np.testing.assert_allclose(F, F_ref, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(jax.jit(nlp.stack)(a, p), F_ref, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(JF, JF_ref, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(JF_ref))))


@pytest.mark.slow
def test_structured_hessian_equals_jax_hessian(trot8):
    """NLP.stacked_hessian (10 per-time tangents of the gradient along the angles, the
    rates' curvature through the squared link rates, mapped to a) against jax.hessian of
    w·[r; h; g] in the walk form, at other weights and rider masses and under vmap."""
    nlp = trot8.nlp
    assert nlp.stacked_hessian is not None
    rng, a, p = _moved_point(trot8, seed=7, mass_factor=1.1)
    w = jnp.asarray(rng.normal(size=nlp.stack(a, p).shape[0]))
    walk = dataclasses.replace(nlp, stacked=None, stacked_jacobian=None, stacked_hessian=None)
    ref = jax.jit(lambda x, p, w: jax.hessian(lambda y: w @ walk.stack(y, p))(x))
    H = jax.jit(nlp.hessian)(a, p, w)
    H_ref = ref(a, p, w)
    assert H.dtype == jnp.float64 and H.shape == (50, 50)
    np.testing.assert_allclose(H, H_ref, rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(H_ref))))
    ps = jax.tree.map(lambda *l: jnp.stack(l), trot8.params, p)
    H_b = jax.jit(jax.vmap(nlp.hessian, in_axes=(None, 0, None)))(a, ps, w)
    np.testing.assert_allclose(H_b[1], H_ref, rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(H_ref))))
    np.testing.assert_allclose(H_b[0], ref(a, trot8.params, w), rtol=1e-11,
                               atol=1e-11 * float(jnp.max(jnp.abs(H_ref))))


def _assert_derivatives_equal(nlp, ref, a, p, weights):
    """NLP.derivatives(a, p, weights) against ref(a, p) = (F, JF, H); returns H."""
    F, JF, H = jax.jit(lambda x, p: nlp.derivatives(x, p, weights))(a, p)
    F_r, JF_r, H_r = jax.jit(ref)(a, p)
    assert H.dtype == jnp.float64 and H.shape == (nlp.n_params, nlp.n_params)
    np.testing.assert_allclose(F, F_r, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(F_r))))
    np.testing.assert_allclose(JF, JF_r, rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(JF_r))))
    np.testing.assert_allclose(H, H_r, rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(H_r))))
    return H_r


def test_structured_derivatives_equal_jax_jacobian_and_hessian(trot8):
    """NLP.stacked_derivatives (F, JF and the Hessian of w·F + JFᵀ diag(d) JF at one
    point, the Gram part summed over times with the second order) against the
    composition of the pieces that the two tests above check against jax.jacfwd and
    jax.hessian (stacked_jacobian, stacked_hessian) and the dense product, with weights
    that depend on F as the interior point's do, at other weights and rider masses and
    under vmap."""
    nlp = trot8.nlp
    assert nlp.stacked_derivatives is not None
    rng, a, p = _moved_point(trot8, seed=13, mass_factor=0.9)
    M = nlp.stack(a, p).shape[0]
    w0, d0 = jnp.asarray(rng.normal(size=M)), jnp.asarray(rng.uniform(size=M))
    weights = lambda F: (w0 + 0.5 * F, d0 * (1.0 + F ** 2))
    pieces = dataclasses.replace(nlp, stacked_derivatives=None)

    def ref(x, p):
        F, JF = pieces.stack_and_jacobian(x, p)
        w, d = weights(F)
        return F, JF, pieces.hessian(x, p, w) + JF.T @ (d[:, None] * JF)

    H_r = _assert_derivatives_equal(nlp, ref, a, p, weights)
    ps = jax.tree.map(lambda *l: jnp.stack(l), trot8.params, p)
    H_b = jax.jit(jax.vmap(lambda x, p: nlp.derivatives(x, p, weights)[2], in_axes=(None, 0)))(a, ps)
    np.testing.assert_allclose(H_b[1], H_r, rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(H_r))))
    H0_r = jax.jit(ref)(a, trot8.params)[2]
    np.testing.assert_allclose(H_b[0], H0_r, rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(H0_r))))


@pytest.mark.slow          # (the same checks at 50 parameters run by default, above)
def test_structured_derivatives_of_the_thesis_problem_equal_jax(trot4):
    """At 10 parameters too: F and JF from NLP.derivatives against the walk form and
    jax.jacfwd of it; the Hessian of w·F + JFᵀ diag(d) JF against central differences
    of the (so checked) gradient JFᵀ w, w held at the point's value. (jax.hessian of the
    walk form would take 30-50 s to compile here.)"""
    nlp = trot4.nlp
    assert nlp.n_params == 10
    assert None not in (nlp.stacked_jacobian, nlp.stacked_hessian, nlp.stacked_derivatives)
    rng, a, p = _moved_point(trot4, seed=17, mass_factor=1.05)
    walk = dataclasses.replace(nlp, stacked=None, stacked_jacobian=None, stacked_hessian=None,
                               stacked_derivatives=None)
    F_r = walk.stack(a, p)
    M = F_r.shape[0]
    w0, d0 = jnp.asarray(rng.normal(size=M)), jnp.asarray(rng.uniform(size=M))
    weights = lambda F: (w0 + 0.5 * F, d0 * (1.0 + F ** 2))

    F, JF, H = jax.jit(lambda x, p: nlp.derivatives(x, p, weights))(a, p)
    JF_r = jax.jit(jax.jacfwd(walk.stack))(a, p)
    assert H.dtype == jnp.float64 and H.shape == (10, 10)
    np.testing.assert_allclose(F, F_r, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(F_r))))
    np.testing.assert_allclose(JF, JF_r, rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(JF_r))))
    w, d = weights(F_r)
    grad = jax.jit(lambda y: nlp.stacked_jacobian(y, p)[1].T @ w)
    h = 3e-5                                   # error ~4e-10 of max |H| here (1e-3: 5e-7)
    E = np.eye(10) * h
    H_fd = jnp.stack([(grad(a + E[i]) - grad(a - E[i])) / (2 * h) for i in range(10)], axis=1)
    H_r = H_fd + JF_r.T @ (d[:, None] * JF_r)
    np.testing.assert_allclose(H, H_r, rtol=0, atol=1e-8 * float(jnp.max(jnp.abs(H_r))))


def test_joint_blocks_map_like_the_dense_design(trot8):
    """The joint-block sums (sum_t D_tᵀ H_t D_t, and d D_t) equal the dense products, and
    a design whose rows reach another joint's parameters is refused."""
    from jrider.problem.blocks import joint_blocks, map_to_params, sum_over_times
    spec = trot8.spec
    t = np.linspace(spec.t0, spec.tf, 7)
    D = np.stack([m.G.reshape(7, 10, -1) for m in spec.design_matrices(t)], axis=1).reshape(7, 30, -1)
    blocks = joint_blocks(D, spec.joint_slices)
    rng = np.random.default_rng(11)
    H_t = rng.normal(size=(7, 30, 30))
    d = rng.normal(size=(7, 4, 30))
    ref = np.einsum("tkn,tkl,tlm->nm", D, H_t, D)
    np.testing.assert_allclose(sum_over_times(jnp.asarray(H_t), blocks), ref, rtol=1e-12,
                               atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(map_to_params(jnp.asarray(d), blocks),
                               np.einsum("tok,tkn->otn", d, D), rtol=1e-12, atol=1e-12)
    D_bad = D.copy()
    D_bad[0, 3, 0] = 1.0                     # joint 3's angle on joint 0's parameter
    with pytest.raises(ValueError, match="joint 3"):
        joint_blocks(D_bad, spec.joint_slices)


@pytest.mark.slow
def test_check_grads_second_order(trot4):
    a = jnp.asarray(np.random.default_rng(2).normal(size=10) * 0.2)
    p = trot4.params
    check_grads(lambda x: trot4.nlp.objective(x, p) / 1e6, (a,), order=2,
                modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)


def test_equalities_agree_with_the_trajectory(trot4):
    a = jnp.asarray(np.random.default_rng(3).normal(size=10) * 0.3)
    ev = trot4.evaluate(a, times=np.array([0.0, 0.3, 0.6, 0.9]))
    h = np.asarray(trot4.equality(a)) * 0.01
    np.testing.assert_allclose(h[:3], ev.rider_com[1:, 0] - ev.rider_com[0, 0], atol=1e-14)
    np.testing.assert_allclose(h[3:], ev.foot_com[1:, 1] - ev.foot_com[0, 1], atol=1e-14)


def test_boundary_conditions_hold(trot8):
    a = jnp.asarray(np.random.default_rng(4).normal(size=50))
    ev = trot8.evaluate(a, times=np.array([0.0, 1.2]))
    q0 = np.deg2rad(data.POSTURE_DEG)
    for k in (0, 1):
        np.testing.assert_allclose(ev.theta[k], q0, atol=1e-12)
        np.testing.assert_allclose(ev.theta_dot[k], 0.5, atol=1e-11)
        np.testing.assert_allclose(ev.theta_ddot[k], 0.5, atol=1e-10)


def test_no_recompilation_for_new_weights_postures_loads(trot4):
    a = trot4.initial_guess()
    f = trot4._fns["objective"]
    J0 = trot4.objective(a)
    n0 = f._cache_size()
    p2 = trot4.with_params(weights=normalised_weights())
    posture = np.deg2rad(np.array(data.POSTURE_DEG)) + 0.05
    p3 = trot4.with_params(posture=posture)
    p4 = trot4.with_params(model=trot4.params.model.with_loads(stirrup=100.0))
    p5 = trot4.with_params(saddle=jrider.saddle.trot(vertical_range=0.06))
    values = [float(p.objective(a)) for p in (p2, p3, p4, p5)]
    assert f._cache_size() == n0
    assert all(abs(v - float(J0)) > 1e-6 * float(J0) for v in values)


def test_vmap_over_weights(trot4):
    a = trot4.initial_guess()
    W = jnp.stack([jnp.ones(12), jnp.asarray(normalised_weights())])
    Js = jax.vmap(lambda w: trot4.nlp.objective(a, trot4.params.replace(weights=w)))(W)
    np.testing.assert_allclose(Js[1], trot4.with_params(weights=W[1]).objective(a), rtol=1e-13)


def test_report_finds_violations():
    prob = sitting_trot(formulation="thesis", torque_limits=np.full(10, 5.0))
    rep = prob.report(prob.initial_guess())
    assert rep["max_torque_violation_Nm"] > 0
    worst = max(rep["torques"], key=lambda v: v.amount)
    assert 0.0 <= worst.time <= 1.2 and abs(abs(worst.value) - 5.0 - worst.amount) < 1e-9
    assert len(rep["angles"]) == 20 and len(rep["equalities"]) == 2


def test_sudden_stop_has_no_torque_constraints():
    stop = sudden_stop(formulation="thesis", limits="grid")
    assert stop.nlp.inequality is None
    assert stop.inequality(stop.initial_guess()).shape == (stop.nlp.n_linear(),)


def test_bad_input():
    with pytest.raises(ValueError, match="continuity"):
        sitting_trot(formulation="thesis", degree=3, continuity=3, limits="grid")
    with pytest.raises(ValueError, match="joint 0"):
        sitting_trot(formulation="thesis", n_pieces=1, limits="grid")
    bad = np.deg2rad(np.array(data.POSTURE_DEG)); bad[1] = np.deg2rad(140.0)
    with pytest.raises(ValueError, match="posture of joint B = 140.000 deg is outside"):
        sitting_trot(formulation="thesis", posture=bad, limits="grid")
    w = np.ones(12); w[3] = -1
    with pytest.raises(ValueError, match=r"weight 3 \(T_L5\) = -1"):
        sitting_trot(formulation="thesis", weights=w, limits="grid")
    with pytest.raises(ValueError, match="shape \\(12,\\)"):
        sitting_trot(formulation="thesis", weights=np.ones(11), limits="grid")
    lim = np.deg2rad(np.array(data.ANGLE_LIMITS_DEG)); lim[2] = lim[2][::-1]
    with pytest.raises(ValueError, match="joint C: min"):
        sitting_trot(formulation="thesis", angle_limits=lim)
    with pytest.raises(ValueError, match="unknown grid"):
        sitting_trot(formulation="thesis", grid="seconds", limits="grid")


@pytest.mark.slow          # (what the coarse start, slow-marked too, is built on)
def test_with_pieces_is_the_problem_built_with_those_pieces(trot8):
    # same params, grid rule (knots: its own), constraints; kept, so one structure
    p = trot8.with_params(weights=np.linspace(0.5, 2.0, 12))
    coarse = p.with_pieces(4)
    ref = sitting_trot(formulation="thesis", n_pieces=4, weights=np.linspace(0.5, 2.0, 12), limits="grid")
    a = np.random.default_rng(0).normal(scale=0.2, size=ref.n_params)
    assert coarse.n_params == 10
    np.testing.assert_array_equal(coarse.grid, ref.grid)
    np.testing.assert_allclose(coarse.objective(a), ref.objective(a), rtol=1e-13)
    np.testing.assert_allclose(coarse.inequality(a), ref.inequality(a), rtol=0, atol=1e-13)
    np.testing.assert_allclose(coarse.equality(a), ref.equality(a), rtol=0, atol=1e-13)
    again = trot8.with_pieces(4)
    assert again.nlp.residual is coarse.nlp.residual                # no second compile
    np.testing.assert_array_equal(np.asarray(again.params.weights), 1.0)   # its own params
    frames = sitting_trot(formulation="thesis", n_pieces=8, grid="frames", limits="grid").with_pieces(4)
    assert frames.grid.size == 37


def test_more_equalities_than_parameters_is_said_before_any_solve():
    over = sitting_trot(8, formulation="thesis", limits="grid", grid="quadrature", boundary="periodic")
    assert over.n_equality == 96 and over.n_params == 80
    assert "96 equality constraints" in over.overdetermined() and "80 parameters" in over.overdetermined()
    fine = sitting_trot()
    assert fine.n_equality <= fine.n_params and fine.overdetermined() is None
