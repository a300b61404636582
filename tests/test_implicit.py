"""Derivatives of the optimum (jrider.solver.implicit): on a small parametric NLP against
central differences of warm-started re-solves, against CasADi's parametric derivative of
an IPOPT solution, across jax's transformations (jacfwd = jacrev, jit, vmap = a loop);
NaN where the solve did not converge; the degeneracy flags on constructed degenerate
points. The rider problem's own checks are in test_sensitivity.py."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jrider.solver import NLP, SolverOptions, degeneracy, solve

assert jax.config.jax_enable_x64

#: what every toy solve asks for: tight tolerances, so that differences of re-solves are
#: accurate to ~1e-8
TIGHT = SolverOptions(tol_stationarity=1e-12, tol_feasibility=1e-12, tol_complementarity=1e-12,
                      method="interior")

# strongly typed leaves: _unflat's slices are too, and the solve is compiled once
P0 = dict(target=jnp.array([2.0, 1.0, 3.0]), curvature=jnp.array(1.5, jnp.float64),
          bound=jnp.array([1.0]), weight=jnp.array([1.0, 2.0, 0.5]))


def _toy() -> NLP:
    """min |w (a - t) + 0.1 a0 a1|^2 s.t. a2 = c a0^2 - 0.2, a0^2 + a1^2 <= 2 c,
    a0 + a1 <= b: the affine row is active at the optimum, the disc is not; the
    equality couples a2 to a0."""
    return NLP(
        n_params=3,
        residual=lambda a, p: p["weight"] * (a - p["target"]) + 0.1 * a[0] * a[1],
        equality=lambda a, p: jnp.array([a[2] - p["curvature"] * a[0] ** 2 + 0.2]),
        inequality=lambda a, p: jnp.array([a[0] ** 2 + a[1] ** 2 - 2.0 * p["curvature"]]),
        linear_A=np.array([[1.0, 1.0, 0.0]]), linear_b=lambda p: p["bound"], params=P0)


NLP_TOY = _toy()


def _flat(p):
    return jnp.concatenate([jnp.ravel(v) for v in jax.tree_util.tree_leaves(p)])


def _unflat(v):
    leaves, tree = jax.tree_util.tree_flatten(P0)
    out, i = [], 0
    for leaf in leaves:
        out.append(jnp.reshape(v[i:i + leaf.size], leaf.shape))
        i += leaf.size
    return jax.tree_util.tree_unflatten(tree, out)


def _central(fn, p, eps=1e-6):
    """(n_out, n_p) central differences of fn(p) over the flattened parameters."""
    v = _flat(p)
    cols = []
    for i in range(v.size):
        e = jnp.zeros_like(v).at[i].set(eps)
        cols.append((fn(_unflat(v + e)) - fn(_unflat(v - e))) / (2 * eps))
    return jnp.stack(cols, axis=-1)


@pytest.fixture(scope="module")
def toy():
    sol = solve(NLP_TOY, options=TIGHT)
    assert sol.status_name == "CONVERGED"
    assert bool(sol.active_linear[0]) and not bool(sol.active_ineq[0])
    return sol


def _optimum(p, x0=None):
    return solve(NLP_TOY, params=p, x0=x0, options=TIGHT)


def test_derivatives_equal_central_differences_of_warm_started_resolves(toy):
    fd_a = _central(lambda p: _optimum(p, toy.params).params, P0)
    fd_J = _central(lambda p: _optimum(p, toy.params).objective, P0)
    fd_nu = _central(lambda p: _optimum(p, toy.params).multipliers_linear, P0)
    jac = jax.jacfwd(lambda v: _optimum(_unflat(v)).params)(_flat(P0))
    grad = jax.grad(lambda v: _optimum(_unflat(v)).objective)(_flat(P0))
    jac_nu = jax.jacfwd(lambda v: _optimum(_unflat(v)).multipliers_linear)(_flat(P0))
    np.testing.assert_allclose(jac, fd_a, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(grad, fd_J, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(jac_nu, fd_nu, rtol=1e-6, atol=1e-7)
    assert np.abs(np.asarray(jac)).max() > 0.1          # a derivative that can be wrong


def test_jacfwd_equals_jacrev_and_jit_equals_eager(toy):
    fn = lambda v: _optimum(_unflat(v)).params
    fwd, rev = jax.jacfwd(fn)(_flat(P0)), jax.jacrev(fn)(_flat(P0))
    np.testing.assert_allclose(fwd, rev, rtol=1e-12, atol=1e-13)
    jitted = jax.jit(jax.jacrev(fn))(_flat(P0))
    np.testing.assert_allclose(jitted, rev, rtol=1e-9, atol=1e-11)
    primal, tangent = jax.jvp(fn, (_flat(P0),), (jnp.ones(8),))
    _, back = jax.vjp(fn, _flat(P0))
    np.testing.assert_allclose(tangent, fwd @ jnp.ones(8), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(back(jnp.ones(3))[0], jnp.ones(3) @ rev, rtol=1e-12, atol=1e-13)


@pytest.mark.slow          # (a sweep's vmapped gradients against each member's: test_sweep.py)
def test_vmap_of_gradients_over_weightings_equals_a_loop():
    weights = jnp.asarray(np.random.default_rng(0).uniform(0.5, 2.0, (8, 3)))
    grad = jax.grad(lambda w: _optimum(dict(P0, weight=w)).objective)
    batched = jax.vmap(grad)(weights)
    looped = jnp.stack([grad(w) for w in weights])
    np.testing.assert_allclose(batched, looped, rtol=1e-9, atol=1e-11)
    assert np.ptp(np.asarray(batched), axis=0).max() > 1e-2   # the members differ


def test_envelope_theorem_on_the_weights(toy):
    """r_i = w_i (a_i - t_i) + 0.1 a0 a1 and no constraint depends on w:
    dJ*/dw_i = 2 r_i(a*) (a*_i - t_i) exactly."""
    grad = jax.grad(lambda w: _optimum(dict(P0, weight=w)).objective)(P0["weight"])
    np.testing.assert_allclose(grad, 2 * toy.residual * (toy.params - P0["target"]), rtol=1e-10)


def test_a_solve_that_did_not_converge_has_nan_derivatives():
    capped = SolverOptions(method="interior", interior_max_iter=2)
    sol = solve(NLP_TOY, options=capped)
    assert sol.status_name == "MAX_ITERATIONS"
    jac = jax.jacfwd(lambda v: solve(NLP_TOY, params=_unflat(v), options=capped).params)(_flat(P0))
    assert np.all(np.isnan(jac))
    # reverse mode: the envelope gradient of the same solution (the transpose of the
    # same NaN-masked map)
    from jrider.solver import objective_gradient
    assert np.all(np.isnan(_flat(objective_gradient(NLP_TOY, sol, params=P0))))


def _degeneracy_of(nlp):
    sol = solve(nlp, options=TIGHT)
    assert sol.status_name == "CONVERGED"
    return degeneracy(nlp, sol)


def test_degeneracy_flags_on_constructed_points(toy):
    plain = degeneracy(NLP_TOY, toy)
    assert not bool(plain.degenerate) and int(plain.weakly_active) == 0
    # min (a0 - 1)^2 + (a1 - 1)^2 with a0 <= 1: active with a zero multiplier
    weak = NLP(n_params=2, residual=lambda a, p: a - 1.0, linear_A=np.array([[1.0, 0.0]]),
               linear_b=lambda p: jnp.array([1.0]))
    flags = _degeneracy_of(weak)
    assert int(flags.weakly_active) == 1 and bool(flags.degenerate)
    assert not bool(flags.dependent) and not bool(flags.singular)
    # the same row twice, strongly active: dependent
    twice = NLP(n_params=2, residual=lambda a, p: a - 2.0,
                linear_A=np.array([[1.0, 0.0], [2.0, 0.0]]), linear_b=lambda p: jnp.array([1.0, 2.0]))
    flags = _degeneracy_of(twice)
    assert bool(flags.dependent) and bool(flags.degenerate) and not bool(flags.singular)
    # J = (a0 + a1 - 1)^2: a valley, the reduced Hessian is singular
    valley = NLP(n_params=2, residual=lambda a, p: jnp.array([a[0] + a[1] - 1.0]))
    flags = _degeneracy_of(valley)
    assert bool(flags.singular) and bool(flags.degenerate) and not bool(flags.dependent)


def test_derivative_at_a_dependent_active_set_equals_central_differences():
    """Two copies of the active row (the Bernstein rows of a joint resting on its limit
    are such a set): a* still has a unique derivative in the bound."""
    nlp = NLP(n_params=2, residual=lambda a, p: a - jnp.array([2.0, 1.0]) + 0.3 * a[::-1] ** 2,
              linear_A=np.array([[1.0, 1.0], [2.0, 2.0]]),
              linear_b=lambda p: jnp.array([1.0, 2.0]) * p, params=jnp.array(0.5))
    at = lambda b, x0=None: solve(nlp, params=b, x0=x0, options=TIGHT)
    sol = at(0.5)
    assert bool(degeneracy(nlp, sol).dependent)
    fd = (at(0.5 + 1e-6, sol.params).params - at(0.5 - 1e-6, sol.params).params) / 2e-6
    np.testing.assert_allclose(jax.jacfwd(lambda b: at(b).params)(0.5), fd, rtol=1e-6)


def test_derivatives_agree_with_casadi_parametric_ipopt(toy):
    """CasADi's derivative of its IPOPT solution in the parameters (nlpsol's own
    forward sensitivities, exact Hessian) on the same NLP."""
    ca = pytest.importorskip("casadi")
    getattr(ca.GlobalOptions, "setNumpyMode", lambda mode: None)(-1)
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 8)
    bound, curvature, target, weight = p[0], p[1], p[2:5], p[5:8]
    r = weight * (x - target) + 0.1 * x[0] * x[1]
    g = ca.vertcat(x[2] - curvature * x[0] ** 2 + 0.2, x[0] ** 2 + x[1] ** 2 - 2 * curvature,
                   x[0] + x[1] - bound)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12,
            "ipopt.bound_relax_factor": 0.0, "calc_lam_p": False}
    S = ca.nlpsol("S", "ipopt", dict(x=x, p=p, f=ca.dot(r, r), g=g), opts)
    # jax flattens the dict's leaves in key order: bound, curvature, target, weight
    p0 = np.asarray(_flat(P0))
    args = dict(x0=np.asarray(toy.params), p=p0, lbg=[0, -np.inf, -np.inf], ubg=[0, 0, 0])
    out = S(**args)
    np.testing.assert_allclose(np.ravel(out["x"]), toy.params, rtol=1e-8, atol=1e-10)
    # nlpsol's derivative takes every row with a nonzero multiplier as active, and IPOPT
    # leaves one on the inactive disc even with its bound removed (1e-14, or 1e-39,
    # depending on the start's last bits): the derivative is taken of the problem
    # without that row, which near the optimum, where the disc is inactive (toy), is
    # the same problem
    S2 = ca.nlpsol("S2", "ipopt", dict(x=x, p=p, f=ca.dot(r, r), g=ca.vertcat(g[0], g[2])), opts)
    sens = S2.factory("sens", S2.name_in(), ["jac:x:p", "jac:f:p"])
    d = sens(x0=args["x0"], p=p0, lbx=-np.inf, ubx=np.inf, lbg=[0, -np.inf], ubg=[0, 0],
             lam_x0=0, lam_g0=0)
    jac = jax.jacfwd(lambda v: _optimum(_unflat(v)).params)(_flat(P0))
    grad = jax.grad(lambda v: _optimum(_unflat(v)).objective)(_flat(P0))
    np.testing.assert_allclose(jac, np.asarray(d["jac_x_p"]), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(grad, np.ravel(d["jac_f_p"]), rtol=1e-6, atol=1e-9)


def test_objective_gradient_by_the_envelope_theorem_equals_grad_through_the_solve(toy):
    from jrider.solver import objective_gradient
    env = objective_gradient(NLP_TOY, toy)
    through = jax.grad(lambda p: _optimum(p).objective)(P0)
    for key in P0:
        np.testing.assert_allclose(env[key], through[key], rtol=1e-10, atol=1e-12)
    assert abs(float(env["bound"][0])) > 1.0      # the active row's shadow price
