"""Tests of jrider.solver on problems with known solutions (and against SciPy SLSQP).

Every NLP object is built once per module so each (NLP, options) pair compiles once.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jrider  # noqa: F401  (float64)
from jrider.solver import KKT, Solution, SolverOptions, Status, solve
from jrider.solver.nlp import NLP

TIGHT = SolverOptions(tol_stationarity=1e-10, tol_feasibility=1e-10,
                      tol_complementarity=1e-10)
AL = dict(method="augmented_lagrangian")
# the known-optimum tests run each method alone ("auto" is the interior point when it
# converges, which these problems check)
METHODS = pytest.mark.parametrize("method", ["interior", "augmented_lagrangian"])


def _tight(method):
    return dataclasses.replace(TIGHT, method=method)


# ------------------------------------------------------------------ problems ---

def _qp():
    """min |L x - d|^2 s.t. x0+x1+x2 <= 1 (affine), x0-x1 <= 0.2 (as a nonlinear-form
    inequality), both active at the optimum; -x0 <= 5 and x2 <= 10 inactive."""
    rng = np.random.default_rng(3)
    L = rng.normal(size=(5, 3))
    d = L @ np.array([1.5, 0.2, 0.6])
    nlp = NLP(n_params=3,
              residual=lambda a, p: jnp.asarray(L) @ a - jnp.asarray(d),
              inequality=lambda a, p: jnp.array([a[0] - a[1] - 0.2, a[2] - 10.0]),
              linear_A=np.array([[1.0, 1.0, 1.0], [-1.0, 0.0, 0.0]]),
              linear_b=lambda p: jnp.array([1.0, 5.0]))
    # KKT with the known active set: 2 LᵀL x + Nᵀ y = 2 Lᵀ d, N x = b_act.
    N = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, 0.0]])
    K = np.block([[2 * L.T @ L, N.T], [N, np.zeros((2, 2))]])
    sol = np.linalg.solve(K, np.concatenate([2 * L.T @ d, [1.0, 0.2]]))
    x, y = sol[:3], sol[3:]
    assert np.all(y > 0)          # both really active
    return nlp, x, y


QP, QP_X, QP_Y = _qp()

SPHERE = NLP(n_params=3, residual=lambda a, p: a - p,
             equality=lambda a, p: jnp.array([a @ a - 1.0]),
             params=jnp.array([1.0, 2.0, 2.0]))


def _hs071():
    """Hock-Schittkowski 71 with f = x1 x4 (x1+x2+x3) + x3 = r^2 (f >= 1 on the box)."""
    f = lambda a: a[0] * a[3] * (a[0] + a[1] + a[2]) + a[2]
    A = np.concatenate([np.eye(4), -np.eye(4)])
    return NLP(n_params=4,
               residual=lambda a, p: jnp.sqrt(f(a))[None],
               equality=lambda a, p: jnp.array([a @ a - 40.0]),
               inequality=lambda a, p: jnp.array([25.0 - jnp.prod(a)]),
               linear_A=A, linear_b=lambda p: jnp.concatenate([5.0 * jnp.ones(4), -jnp.ones(4)])), f


HS071, HS071_F = _hs071()


def _hs071_reference():
    """Newton on the KKT system with the known active set {x1 = 1, h, g}."""
    f = HS071_F
    h = lambda a: a @ a - 40.0
    g = lambda a: 25.0 - jnp.prod(a)

    def kkt(z):
        a = jnp.concatenate([jnp.ones(1), z[:3]])
        lam, mu, nu = z[3], z[4], z[5]
        grad = jax.grad(f)(a) + lam * jax.grad(h)(a) + mu * jax.grad(g)(a) - nu * jnp.eye(4)[0]
        return jnp.concatenate([grad, jnp.array([h(a), g(a)])])

    newton = jax.jit(lambda z: z - jnp.linalg.solve(jax.jacfwd(kkt)(z), kkt(z)))
    z = jnp.array([4.743, 3.821, 1.379, 0.16, 0.55, 1.09])
    for _ in range(30):
        z = newton(z)
    assert float(jnp.max(jnp.abs(kkt(z)))) < 1e-13
    return np.concatenate([[1.0], np.asarray(z[:3])]), np.asarray(z[3:])


ROSENBROCK = NLP(n_params=2, residual=lambda a, p: jnp.array([10.0 * (a[1] - a[0] ** 2), 1.0 - a[0]]))

INFEASIBLE = NLP(n_params=1, residual=lambda a, p: a - 0.3,
                 inequality=lambda a, p: jnp.array([a[0] + 1.0, 1.0 - a[0]]))   # x<=-1, x>=1
LINEAR_INFEASIBLE = NLP(n_params=1, residual=lambda a, p: a - 0.3,
                        linear_A=np.array([[1.0], [-1.0]]),
                        linear_b=lambda p: jnp.array([-1.0, -1.0]))
MIXED_INFEASIBLE = NLP(n_params=1, residual=lambda a, p: a - 0.3,
                       inequality=lambda a, p: 1.0 - a,                     # x >= 1
                       linear_A=np.array([[1.0]]), linear_b=lambda p: jnp.array([-1.0]))

NAN_AT_START = NLP(n_params=2, residual=lambda a, p: jnp.sqrt(a) - 2.0)
# Finite only for x >= 1; the unconstrained minimiser (-3) lies in the NaN region.
NAN_WALL = NLP(n_params=1, residual=lambda a, p: jnp.concatenate([a + 3.0, 0.0 * jnp.sqrt(a - 1.0)]))


def _check_kkt(sol: Solution, tol=1e-8):
    assert int(sol.status) == Status.CONVERGED, sol.status_name
    assert bool(sol.converged)
    assert float(sol.max_violation) <= tol
    assert float(sol.kkt.stationarity) <= tol
    assert float(sol.kkt.complementarity) <= tol
    assert np.all(np.isfinite(np.asarray(sol.params)))


# ------------------------------------------------------------------- known optima ---

@METHODS
def test_convex_qp_with_active_inequalities(method):
    sol = solve(QP, x0=jnp.zeros(3), options=_tight(method))
    _check_kkt(sol)
    np.testing.assert_allclose(sol.params, QP_X, atol=1e-8)
    np.testing.assert_allclose(sol.multipliers_linear, [QP_Y[0], 0.0], atol=1e-7)
    np.testing.assert_allclose(sol.multipliers_ineq, [QP_Y[1], 0.0], atol=1e-7)
    assert sol.active_linear.tolist() == [True, False]
    assert sol.active_ineq.tolist() == [True, False]
    np.testing.assert_allclose(sol.objective, np.sum((np.asarray(QP.residual(QP_X, None))) ** 2),
                               rtol=1e-10)


def test_convex_qp_both_inequality_models():
    for model in ("piecewise", "active"):
        sol = solve(QP, x0=jnp.zeros(3), options=dataclasses.replace(TIGHT, inequality_model=model, **AL))
        _check_kkt(sol)
        np.testing.assert_allclose(sol.params, QP_X, atol=1e-8)


def test_step_qp_with_penalised_rows_is_optimal():
    """The inner step's QP, min 1/2 dᵀMd + cᵀd + sum rho/2 max(0, g + G d)^2 s.t. A d <= s,
    is convex: its answer must satisfy the KKT conditions, with rows switched both ways
    (active at d = 0 and not at d*, and the reverse), and match SciPy's."""
    from scipy.optimize import minimize

    from jrider.solver.qp import solve_qp
    rng = np.random.default_rng(3)
    n, ni, nl = 6, 9, 4
    B = rng.normal(size=(n, n))
    M = B @ B.T + 0.1 * np.eye(n)
    c = rng.normal(size=n)
    G = rng.normal(size=(ni, n))
    g = rng.normal(size=ni)
    rho = 10.0 ** rng.uniform(0, 3, size=ni)
    A = rng.normal(size=(nl, n))
    s = rng.uniform(-0.2, 1.0, size=nl)           # d = 0 violates some limits
    res = solve_qp(jnp.asarray(M), jnp.asarray(c), A, jnp.asarray(s), G=jnp.asarray(G),
                   g=jnp.asarray(g), rho=jnp.asarray(rho), max_iter=100, tol=1e-13)
    d, z = np.asarray(res.d), np.asarray(res.z)
    u = np.maximum(g + G @ d, 0.0)
    lag = M @ d + c + G.T @ (rho * u) + A.T @ z
    assert np.max(np.abs(lag)) <= 1e-9
    assert np.all(A @ d - s <= 1e-10) and np.all(z >= -1e-12)
    assert np.max(np.abs(z * (A @ d - s))) <= 1e-9
    on0, on = g > 0, g + G @ d > 1e-8
    assert np.any(on0 & ~on) and np.any(~on0 & on)       # the kinks were crossed
    assert np.any(A @ d - s > -1e-8)                       # and an affine limit is active

    def phi(x):
        return 0.5 * x @ M @ x + c @ x + 0.5 * np.sum(rho * np.maximum(g + G @ x, 0) ** 2)
    ref = minimize(phi, np.zeros(n), method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda x: s - A @ x}],
                   options={"ftol": 1e-14, "maxiter": 500})
    assert phi(d) <= ref.fun + 1e-9 * (1 + abs(ref.fun))
    np.testing.assert_allclose(d, ref.x, atol=1e-5)

    # two-sided rows (G = [G_h; -G_h]) and affine limits in +- pairs: the halved
    # factorisation gives the same step as the full one
    Gp, gp, rp = np.vstack([G, -G]), np.concatenate([g, -g - 1.0]), np.concatenate([rho, rho])
    Ap, sp = np.vstack([A, -A]), np.concatenate([s, s + 2.0])
    kw = dict(G=jnp.asarray(Gp), g=jnp.asarray(gp), rho=jnp.asarray(rp), max_iter=100, tol=1e-13)
    full = solve_qp(jnp.asarray(M), jnp.asarray(c), jnp.asarray(Ap), jnp.asarray(sp), **kw)
    half = solve_qp(jnp.asarray(M), jnp.asarray(c), Ap, jnp.asarray(sp), G_pairs=True, **kw)
    np.testing.assert_allclose(half.d, full.d, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(half.z, full.z, rtol=1e-9, atol=1e-11)


@METHODS
def test_start_outside_linear_limits(method):
    sol = solve(QP, x0=jnp.array([10.0, -10.0, 10.0]), options=_tight(method))
    _check_kkt(sol)
    np.testing.assert_allclose(sol.params, QP_X, atol=1e-8)


@METHODS
def test_equality_constrained_sphere(method):
    c = np.array([1.0, 2.0, 2.0])
    sol = solve(SPHERE, x0=jnp.array([1.0, 0.0, 0.0]), options=_tight(method))
    _check_kkt(sol)
    np.testing.assert_allclose(sol.params, c / 3.0, atol=1e-8)
    # 2 (x - c) + 2 lam x = 0 at x = c/|c|  =>  lam = |c| - 1 = 2
    np.testing.assert_allclose(sol.multipliers_eq, [2.0], atol=1e-7)
    np.testing.assert_allclose(sol.objective, 4.0, atol=1e-8)


@METHODS
def test_nonconvex_hs071(method):
    x_ref, (lam, mu, nu) = _hs071_reference()
    sol = solve(HS071, x0=jnp.array([1.0, 5.0, 5.0, 1.0]), options=_tight(method))
    _check_kkt(sol)
    np.testing.assert_allclose(sol.params, x_ref, atol=1e-8)
    np.testing.assert_allclose(sol.objective, 17.0140172891519, rtol=1e-9)
    np.testing.assert_allclose(sol.multipliers_eq, [lam], atol=1e-6)
    np.testing.assert_allclose(sol.multipliers_ineq, [mu], atol=1e-6)
    np.testing.assert_allclose(sol.multipliers_linear[4], nu, atol=1e-6)   # -x1 <= -1
    assert bool(sol.active_linear[4]) and int(np.sum(sol.active_linear)) == 1


@pytest.mark.parametrize("hessian", ["gauss_newton", "constraints", "exact"])
def test_augmented_lagrangian_model_hessians_reach_hs071s_optimum(hessian):
    """The AL's non-default inner models ("constraints", "exact": NLP.hessian with the
    residual rows weighted by zero or by 2 r / J0) reach the same KKT point as the
    default secant model."""
    x_ref, (lam, mu, nu) = _hs071_reference()
    opt = dataclasses.replace(_tight("augmented_lagrangian"), hessian=hessian)
    sol = solve(HS071, x0=jnp.array([1.0, 5.0, 5.0, 1.0]), options=opt)
    _check_kkt(sol)
    np.testing.assert_allclose(sol.params, x_ref, atol=1e-8)
    np.testing.assert_allclose(sol.multipliers_eq, [lam], atol=1e-6)
    np.testing.assert_allclose(sol.multipliers_ineq, [mu], atol=1e-6)


@METHODS
def test_unconstrained_rosenbrock(method):
    sol = solve(ROSENBROCK, x0=jnp.array([-1.2, 1.0]), options=_tight(method))
    _check_kkt(sol)
    np.testing.assert_allclose(sol.params, [1.0, 1.0], atol=1e-8)
    assert sol.multipliers_eq.shape == (0,) and sol.multipliers_linear.shape == (0,)


# ------------------------------------------------------------------------ bad input ---

def test_nan_at_start_is_reported_not_propagated():
    sol = solve(NAN_AT_START, x0=jnp.array([-1.0, 4.0]))
    assert int(sol.status) == Status.NON_FINITE and sol.status_name == "NON_FINITE"
    np.testing.assert_array_equal(sol.params, [-1.0, 4.0])


def test_nan_region_is_never_entered():
    sol = solve(NAN_WALL, x0=jnp.array([3.0]))
    x = np.asarray(sol.params)
    assert np.all(np.isfinite(x)) and x[0] >= 1.0
    assert np.isfinite(float(sol.objective))
    # the optimum of the finite region is its edge, where no step stays finite
    assert int(sol.status) in (Status.NON_FINITE, Status.MAX_ITERATIONS)
    assert abs(x[0] - 1.0) < 1e-6


def test_infeasible_nonlinear():
    sol = solve(INFEASIBLE, x0=jnp.array([0.7]))
    assert int(sol.status) == Status.INFEASIBLE, sol.status_name
    assert not bool(sol.converged)
    # the least violation is 1 (at x = 0); the verdict comes once the violation stops
    # falling by 1% per outer iteration, so the point is within that of it
    assert 1.0 <= float(sol.max_violation) <= 1.01
    np.testing.assert_allclose(sol.params, [0.0], atol=1e-2)


def test_infeasible_linear_limits():
    sol = solve(LINEAR_INFEASIBLE, x0=jnp.array([0.0]))
    assert int(sol.status) == Status.INFEASIBLE
    assert np.all(np.isfinite(np.asarray(sol.params)))


def test_infeasible_mixed_keeps_linear_limits():
    sol = solve(MIXED_INFEASIBLE, x0=jnp.array([0.0]))
    assert int(sol.status) == Status.INFEASIBLE
    # the affine limit x <= -1 is kept exactly; the nonlinear x >= 1 is violated by 2
    np.testing.assert_allclose(sol.params, [-1.0], atol=1e-8)
    np.testing.assert_allclose(sol.max_violation, 2.0, atol=1e-8)


@pytest.mark.parametrize("nlp, x0, x_least, violation", [
    (INFEASIBLE, 0.7, 0.0, 1.0),            # |g+|^2 / 2 least at x = 0
    (MIXED_INFEASIBLE, 0.0, -1.0, 2.0),     # the affine x <= -1 kept, x >= 1 violated by 2
    (LINEAR_INFEASIBLE, 0.0, None, None)])  # inconsistent affine limits: decided at the start
def test_interior_point_restoration_gives_the_infeasible_verdict(nlp, x0, x_least, violation):
    # no acceptable step; the restoration (LM steps on the violation, affine limits kept)
    # stops at a stationary point of the violation, from there and from the start: the
    # verdict, at the least-violation point; "auto" takes it without the AL
    ip = solve(nlp, x0=jnp.array([x0]), options=SolverOptions(method="interior"))
    assert int(ip.status) == Status.INFEASIBLE, ip.status_name
    assert np.all(np.isfinite(np.asarray(ip.params)))
    if x_least is not None:
        np.testing.assert_allclose(ip.params, [x_least], atol=1e-6)
        np.testing.assert_allclose(ip.max_violation, violation, rtol=1e-6)
    auto = solve(nlp, x0=jnp.array([x0]))
    np.testing.assert_array_equal(auto.params, ip.params)
    assert int(auto.inner_iterations) == int(ip.inner_iterations)


def test_auto_is_the_interior_point_where_it_converges():
    x0 = jnp.array([1.0, 5.0, 5.0, 1.0])
    auto = solve(HS071, x0=x0, options=TIGHT)
    ip = solve(HS071, x0=x0, options=_tight("interior"))
    np.testing.assert_array_equal(auto.params, ip.params)
    assert int(auto.inner_iterations) == int(ip.inner_iterations) < 30


def test_interior_point_iteration_cap_is_reported():
    sol = solve(HS071, x0=jnp.array([1.0, 5.0, 5.0, 1.0]),
                options=SolverOptions(method="interior", interior_max_iter=3))
    assert int(sol.status) == Status.MAX_ITERATIONS and int(sol.inner_iterations) == 3


def test_warm_start_from_near_the_optimum_reaches_it():
    opt = _tight("interior")
    ref = solve(HS071, x0=jnp.array([1.0, 5.0, 5.0, 1.0]), options=opt)
    near = ref.params + jnp.array([0.0, 1e-3, -1e-3, 1e-3])
    warm = solve(HS071, x0=near, options=opt, warm_start=True)
    assert int(warm.status) == Status.CONVERGED
    _check_kkt(warm)
    np.testing.assert_allclose(warm.params, ref.params, atol=1e-8)


def test_a_warm_attempt_without_a_verdict_is_followed_by_a_cold_one():
    """From a poor start the warm attempt is cut at interior_max_iter // 5 iterations;
    the cold one that follows is the cold solve, and the counts add both."""
    opt = dataclasses.replace(_tight("interior"), interior_max_iter=20)
    x0 = jnp.array([1.0, 5.0, 5.0, 1.0])
    cold = solve(HS071, x0=x0, options=opt)
    warm = solve(HS071, x0=x0, options=opt, warm_start=jnp.asarray(True))
    assert int(cold.status) == int(warm.status) == Status.CONVERGED
    assert int(warm.inner_iterations) == int(cold.inner_iterations) + 20 // 5
    np.testing.assert_allclose(warm.params, cold.params, rtol=1e-12, atol=1e-14)


def test_more_equalities_than_unknowns_is_warned_before_the_solve():
    two = NLP(n_params=1, residual=lambda a, p: a,
              equality=lambda a, p: jnp.stack([a[0] - 1.0, a[0] - 2.0]))
    with pytest.warns(RuntimeWarning, match="2 equality constraints on 1 unknowns: the problem is over-determined"):
        sol = solve(two)
    assert int(sol.status) != Status.CONVERGED


def test_warm_start_must_be_a_bool():
    with pytest.raises(TypeError, match="warm_start"):
        solve(HS071, warm_start=1)


# A feasible problem (optimum x = 1) on which the augmented Lagrangian, with penalties
# and multipliers capped this low, can only reach a stationary point at x ~ 1.2.
CAPPED = NLP(n_params=1, residual=lambda a, p: a - 3.0, inequality=lambda a, p: a - 1.0)
CAPPED_OPTIONS = dict(penalty_init=1.0, penalty_max=2.0, multiplier_max=0.01, max_outer=12)


def test_restoration_overturns_a_false_infeasible_verdict():
    stuck = solve(CAPPED, x0=jnp.zeros(1),
                  options=SolverOptions(feasibility_restoration=False, **CAPPED_OPTIONS, **AL))
    assert int(stuck.status) == Status.INFEASIBLE      # the verdict without restoration
    assert float(stuck.max_violation) > 0.1
    sol = solve(CAPPED, x0=jnp.zeros(1), options=SolverOptions(**CAPPED_OPTIONS, **AL))
    # restoration reaches x <= 1; from there the KKT-Newton step certifies the optimum
    _check_kkt(sol)
    np.testing.assert_allclose(sol.params, [1.0], atol=1e-10)
    np.testing.assert_allclose(sol.multipliers_ineq, [4.0], rtol=1e-8)    # -dJ/dx at 1


# Feasible around x = -pi/2 (sin x + 0.9 + 0.05 x <= 0, -3 <= x <= 7); near x = 3 pi / 2
# the violation has an infeasible local minimum, and the objective pulls there.
TWO_BASINS = NLP(n_params=1, residual=lambda a, p: a - 6.0,
                 inequality=lambda a, p: jnp.sin(a) + 0.9 + 0.05 * a,
                 linear_A=np.array([[-1.0], [1.0]]), linear_b=lambda p: jnp.array([3.0, 7.0]))


def test_restoration_tries_again_from_the_start():
    # weak penalties: from x0 = 1.2 the augmented Lagrangian crosses the hump and stalls
    # at x ~ 5.5; the violation minimised from there stops at its local minimum (x ~ 4.7),
    # minimised from x0 it reaches the feasible basin (x ~ -2.2). The weak augmented
    # Lagrangian then crosses the hump again and cannot converge, but the problem has
    # been shown feasible: no INFEASIBLE verdict.
    kw = dict(penalty_init=0.05, penalty_max=0.1, multiplier_max=0.01, max_outer=20)
    x0 = jnp.array([1.2])
    stuck = solve(TWO_BASINS, x0=x0, options=SolverOptions(feasibility_restoration=False, **kw, **AL))
    assert int(stuck.status) == Status.INFEASIBLE and float(stuck.params[0]) > 4.0
    sol = solve(TWO_BASINS, x0=x0, options=SolverOptions(**kw, **AL))
    assert int(sol.status) == Status.MAX_ITERATIONS, sol.status_name
    assert int(sol.outer_iterations) == 20


def test_restoration_verdict_is_a_stationary_point_of_the_violation():
    # x <= -1 and x >= 1: |g+|^2 / 2 is least at x = 0 (violation 1), where the
    # restoration stops; without it the verdict came 1e-11..1e-2 away from there
    sol = solve(INFEASIBLE, x0=jnp.array([0.7]))
    assert int(sol.status) == Status.INFEASIBLE
    np.testing.assert_allclose(sol.params, [0.0], atol=1e-8)
    np.testing.assert_allclose(sol.max_violation, 1.0, atol=1e-8)
    assert int(sol.outer_iterations) < SolverOptions().max_outer


def test_restoration_returns_on_the_violation_not_on_the_restored_slacks():
    """Four rows active at (0.5, 0.5), and a restoration that began at theta 3e-3 (the
    filter holds that iterate). One step from just outside reaches the constraints;
    theta at the restored slacks (mu / 100 on each active row: 4e-3) lies in the failed
    iterate's shadow, the violation itself does not: the phase returns."""
    from jrider.solver import interior as ip
    nlp = NLP(n_params=2, residual=lambda a, p: a - 2.0,
              inequality=lambda a, p: jnp.array([a[0] - 0.5, a[1] - 0.5, a[0] + a[1] - 1.0,
                                                 2.0 * a[0] - 1.0]))
    ctx = ip.context(nlp, nlp.params, SolverOptions())
    st = ip.init(ctx, jnp.array([0.5 + 1e-5, 0.5 + 1e-5]))
    theta_start = 3e-3
    filt = st.barrier.filt.at[0].set(jnp.array([theta_start, -1e3]))
    st = st._replace(barrier=st.barrier._replace(filt=filt, filt_k=jnp.asarray(1)),
                     resto=st.resto._replace(active=jnp.asarray(True),
                                             theta_start=jnp.asarray(theta_start)))
    out = jax.jit(lambda st: ip.step(ctx, st))(st)
    x = out.iterate.x
    F = nlp.stack(x, nlp.params)
    _, h, c = ip._split(ctx, F, x)
    th_v = float(jnp.sum(jnp.abs(h)) + jnp.sum(jnp.maximum(c, 0.0)))
    th, _ = ip._measures(ctx, F, x, jnp.maximum(-c, 1e-2 * st.barrier.mu), st.barrier.mu,
                         st.book.inv_J0)
    assert th_v <= 1e-2 * theta_start < theta_start < float(th)
    assert not bool(out.resto.active)                       # back in the barrier problem
    np.testing.assert_allclose(out.iterate.s, np.maximum(-np.asarray(c), 1e-3))


# --------------------------------------------------------------------- jit / vmap ---

@METHODS
def test_vmap_over_params_equals_separate_solves(method):
    cs = jnp.array([[1.0, 2.0, 2.0], [0.5, 0.1, 0.0], [-3.0, 1.0, 0.2], [0.0, 0.0, 2.0],
                    [0.3, -0.4, 0.0], [1.0, 1.0, 1.0]])
    x0 = jnp.array([1.0, 0.0, 0.0])
    batched = jax.vmap(lambda c: solve(SPHERE, x0=x0, params=c, options=_tight(method)))(cs)
    assert batched.params.shape == (6, 3) and batched.kkt.stationarity.shape == (6,)
    for i, c in enumerate(cs):
        one = solve(SPHERE, x0=x0, params=c, options=_tight(method))
        np.testing.assert_allclose(batched.params[i], one.params, atol=1e-10, rtol=0)
        np.testing.assert_allclose(batched.multipliers_eq[i], one.multipliers_eq, atol=1e-9)
        # (iteration counts may differ by one: batched and single arithmetic round
        # differently near the tolerance; the answers agree)
        assert int(batched.status[i]) == int(one.status)
        np.testing.assert_allclose(one.params, c / jnp.linalg.norm(c), atol=1e-8)
    assert all(n == "CONVERGED" for n in batched.status_name)


# (the augmented Lagrangian's vmap: the sweep's refill slots, test_sweep.py; here slow)
@pytest.mark.parametrize("method", ["interior", pytest.param("augmented_lagrangian", marks=pytest.mark.slow)])
def test_vmap_over_starts_and_jit(method):
    starts = jnp.array([[1.0, 5.0, 5.0, 1.0], [2.0, 2.0, 2.0, 2.0], [4.0, 4.0, 1.0, 2.0]])
    f = jax.jit(jax.vmap(lambda x0: solve(HS071, x0=x0, options=_tight(method))))
    batched = f(starts)
    for i in range(len(starts)):
        one = solve(HS071, x0=starts[i], options=_tight(method))
        np.testing.assert_allclose(batched.params[i], one.params, atol=1e-10, rtol=0)
        assert int(batched.status[i]) == int(one.status)


# -------------------------------------------------------------- against SLSQP ---

def _random_problem(n=10, m=60, seed=0):
    """Nonconvex constrained least squares like the rider problem: residuals from tanh
    and sin of affine maps, 6 nonlinear inequalities (+-bounds on sin features), 1
    nonlinear equality, affine box limits |a| <= 1."""
    rng = np.random.default_rng(seed)
    W1, b1 = rng.normal(size=(m, n)), rng.normal(size=m)
    W2, b2 = rng.normal(size=(m, n)), rng.normal(size=m)
    C, e = rng.normal(size=(3, n)), rng.normal(size=n) / np.sqrt(n)
    res = lambda a, p: 3.0 * jnp.tanh(W1 @ a + b1) + jnp.sin(W2 @ a + b2) + 2.0
    ineq = lambda a, p: jnp.concatenate([jnp.sin(C @ a) - 0.5, -jnp.sin(C @ a) - 0.5])
    eq = lambda a, p: jnp.array([jnp.sum(jnp.cos(a) * e) - 0.5 * np.sum(e)])
    A = np.concatenate([np.eye(n), -np.eye(n)])
    return NLP(n_params=n, residual=res, equality=eq, inequality=ineq, linear_A=A,
               linear_b=lambda p: jnp.ones(2 * n))


def _slsqp(nlp, x0):
    from scipy.optimize import minimize
    f = jax.jit(lambda a: nlp.objective(a))
    df = jax.jit(jax.grad(lambda a: nlp.objective(a)))
    h, dh = jax.jit(lambda a: nlp.equality(a, None)), jax.jit(jax.jacfwd(lambda a: nlp.equality(a, None)))
    g, dg = jax.jit(lambda a: -nlp.inequality(a, None)), jax.jit(jax.jacfwd(lambda a: -nlp.inequality(a, None)))
    A, b = nlp.linear_A, np.asarray(nlp.linear_b(None))
    cons = [dict(type="eq", fun=lambda a: np.asarray(h(a)), jac=lambda a: np.asarray(dh(a))),
            dict(type="ineq", fun=lambda a: np.asarray(g(a)), jac=lambda a: np.asarray(dg(a))),
            dict(type="ineq", fun=lambda a: b - A @ a, jac=lambda a: -A)]
    r = minimize(lambda a: float(f(a)), np.asarray(x0), jac=lambda a: np.asarray(df(a)),
                 constraints=cons, method="SLSQP", options=dict(maxiter=500, ftol=1e-14))
    viol = max(np.abs(np.asarray(h(r.x))).max(), np.max(-np.asarray(g(r.x))),
               np.max(A @ r.x - b), 0.0)
    return r.x, float(r.fun), viol


# the interior point needs its restoration phase on this one (without it, it stalls after
# 6 iterations); with it, it converges to the same optimum as the augmented Lagrangian
@pytest.mark.parametrize("method", ["auto", pytest.param("augmented_lagrangian", marks=pytest.mark.slow)])
def test_against_slsqp_random_nonconvex(method):
    nlp = _random_problem()
    sol = solve(nlp, x0=jnp.zeros(10), options=SolverOptions(method=method))
    _check_kkt(sol)
    J = float(sol.objective)
    _, J_sl, viol_sl = _slsqp(nlp, np.zeros(10))
    if viol_sl <= 1e-8:                       # same start: no worse than SLSQP
        assert J <= J_sl * (1 + 1e-6)
    # local optimality: SLSQP started at jrider's answer finds nothing better
    _, J_pol, viol_pol = _slsqp(nlp, np.asarray(sol.params))
    if viol_pol <= 1e-8:
        assert J_pol >= J * (1 - 1e-6)


# ---------------------------------------------------------------------- API ---

def test_options_and_status_api():
    o = SolverOptions(max_outer=7)
    assert hash(o) == hash(SolverOptions(max_outer=7)) and o != SolverOptions()
    with pytest.raises(TypeError):
        SolverOptions(1e-8)                     # keyword-only
    with pytest.raises(ValueError):
        SolverOptions(inner_method="newton")
    with pytest.raises(ValueError, match="inequality_model"):
        SolverOptions(inequality_model="smooth")
    with pytest.raises(ValueError, match="feasibility_restoration"):
        SolverOptions(feasibility_restoration="yes")
    with pytest.raises(ValueError, match="method"):
        SolverOptions(method="ipopt")
    with pytest.raises(ValueError, match="interior_max_iter"):
        SolverOptions(interior_max_iter=0)
    assert SolverOptions().method == "auto"
    assert [s.name for s in Status] == ["CONVERGED", "INFEASIBLE", "MAX_ITERATIONS",
                                        "NON_FINITE", "STALLED"]
    assert issubclass(KKT, tuple) and "params" in Solution._fields


# ------------------------------------------------------- KKT-Newton acceleration ---

def test_kkt_newton_polish_finishes_a_stopped_solve():
    """Stopped early (2 outer iterations), the augmented Lagrangian alone is not
    converged; Newton on the active set's KKT system then reaches the known HS071 point."""
    x_ref, (lam, mu, nu) = _hs071_reference()
    x0 = jnp.array([1.0, 5.0, 5.0, 1.0])
    raw = solve(HS071, x0=x0, options=dataclasses.replace(TIGHT, max_outer=2, kkt_newton_steps=0, **AL))
    assert int(raw.status) == Status.MAX_ITERATIONS
    sol = solve(HS071, x0=x0, options=dataclasses.replace(TIGHT, max_outer=2, **AL))
    _check_kkt(sol)
    np.testing.assert_allclose(sol.params, x_ref, atol=1e-8)
    np.testing.assert_allclose(sol.multipliers_eq, [lam], atol=1e-6)
    np.testing.assert_allclose(sol.multipliers_ineq, [mu], atol=1e-6)
    assert float(sol.objective) <= float(raw.objective) * (1 + 1e-6)


def test_kkt_newton_polish_does_not_certify_an_infeasible_point():
    bad = NLP(n_params=1, residual=lambda a, p: a, linear_A=np.array([[1.0], [-1.0]]),
              linear_b=lambda p: jnp.array([-1.0, -1.0]))     # x <= -1 and x >= 1
    sol = solve(bad, x0=jnp.zeros(1))
    assert int(sol.status) == Status.INFEASIBLE


# ------------------------------------------------------ degenerate active sets ---

def test_nnls_equals_scipy_with_free_unknowns_and_under_vmap():
    """Lawson-Hanson with free unknowns against SciPy's bounded least squares (BVLS),
    on random problems with a repeated column (a degenerate set); vmap equals a loop."""
    from scipy.optimize import lsq_linear

    from jrider.solver.nnls import nnls
    rng = np.random.default_rng(7)
    Ms = rng.normal(size=(6, 12, 3 + 20))
    Ms[:, :, 5] = Ms[:, :, 6]
    bs = rng.normal(size=(6, 12))
    batch = jax.jit(jax.vmap(lambda M, b: nnls(M, b, n_free=3)))(jnp.asarray(Ms), jnp.asarray(bs))
    for i in range(6):
        one = nnls(jnp.asarray(Ms[i]), jnp.asarray(bs[i]), n_free=3)
        ref = lsq_linear(Ms[i], bs[i], bounds=(np.r_[[-np.inf] * 3, [0.0] * 20], np.inf),
                         method="bvls", tol=1e-15)
        assert bool(one.converged)
        assert float(jnp.min(one.u[3:])) >= 0.0
        np.testing.assert_allclose(float(one.residual), np.linalg.norm(Ms[i] @ ref.x - bs[i]),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(batch.u[i], one.u, rtol=1e-12, atol=1e-12)


def test_degenerate_certificate_finds_the_valid_multipliers():
    """Three active rows on two unknowns. The plain certificate takes the two with the
    largest z / s, whose least-squares multipliers (-1, 1) are not valid; the
    nonnegative ones over all three, (0, 0, 1), are, and certify the point."""
    from jrider.solver import interior as ip
    nlp = NLP(n_params=2, residual=lambda a, p: a - jnp.array([1.0, 0.0]),
              linear_A=np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]),
              linear_b=lambda p: jnp.zeros(3))
    ctx = ip.context(nlp, nlp.params, SolverOptions())
    x = jnp.zeros(2)
    F, JF = nlp.stack_and_jacobian_compact(x, nlp.params)
    s, z = jnp.full(3, 1e-9), jnp.array([2.0, 2.0, 1.0])
    res = ip._residuals(ctx, F, JF, x, s, jnp.zeros(0), z, jnp.asarray(0.5))
    np.testing.assert_allclose(res.grad_f, [-1.0, 0.0])       # 2 inv_J0 Jrᵀ r
    plain = ip._certify(ctx, res, s, z)
    np.testing.assert_allclose(plain.z, [-1.0, 1.0, 0.0], atol=1e-12)
    assert not bool(plain.passed)
    nonneg = ip._certify_degenerate(ctx, res, s, z)
    np.testing.assert_allclose(nonneg.z, [0.0, 0.0, 1.0], atol=1e-12)
    assert bool(nonneg.passed)


def test_nnls_without_sign_constrained_unknowns_is_least_squares():
    from jrider.solver.nnls import nnls
    rng = np.random.default_rng(8)
    M, b = rng.normal(size=(7, 3)), rng.normal(size=7)
    r = nnls(jnp.asarray(M), jnp.asarray(b), n_free=3)
    np.testing.assert_allclose(r.u, np.linalg.lstsq(M, b, rcond=None)[0], rtol=1e-12)
    assert bool(r.converged)


def _stiff_case(seed, s_active, w_scale):
    """A 6-parameter problem whose rows 0, 1 and 4 (norms about 100, 100 and 1.4) are nearly active
    (slacks s_active), and its reduced matrix for a positive definite Hessian W."""
    from jrider.solver import interior as ip
    n = 6
    scale = jnp.array([100.0, 100.0, 1.0, 1.0])
    nlp = NLP(n_params=n, residual=lambda a, p: a - 0.3,
              equality=lambda a, p: jnp.array([a[0] ** 2 + a[1] - 1.0, a[2] - a[3] * a[4]]),
              inequality=lambda a, p: scale * jnp.array([a[0] + a[5] ** 2, a[1] - a[2] + a[3],
                                                         jnp.sin(a[4]), a[5] - a[0]]),
              linear_A=np.array([[1.0, 0, 0, 0, 0, 1.0], [0, 0, 1.0, 1.0, 0, 0]]),
              linear_b=lambda p: jnp.ones(2))
    ctx = ip.context(nlp, nlp.params, SolverOptions())
    rng = np.random.default_rng(seed)
    x = jnp.asarray(rng.normal(size=n))
    F, JF = nlp.stack_and_jacobian_compact(x, nlp.params)
    s = jnp.array([s_active, 2 * s_active, 0.5, 0.3, 10 * s_active, 0.7])
    z = jnp.asarray(rng.uniform(0.5, 2.0, size=6))
    y = jnp.asarray(rng.normal(size=2))
    res = ip._residuals(ctx, F, JF, x, s, y, z, jnp.asarray(0.5))
    G = rng.normal(size=(n, n))
    W = jnp.asarray(w_scale * (G @ G.T / n + 0.1 * np.eye(n)))     # the Lagrangian's Hessian
    stiff = ip._stiff_rows(ctx, s, z)
    Jg = res.Jc[:4]
    H = W + Jg.T @ (stiff.sigma_K[:4, None] * Jg)           # as nlp.derivatives gives it
    return ctx, res, W, s, z, stiff, ip._reduced(ctx, res, H, stiff)


def test_inertia_test_sees_the_hessian_when_barrier_weights_are_huge(monkeypatch):
    """W is positive definite, so the inertia correction is 0. At Sigma ~ 1e14 on rows
    of norm 100 the assembled K = W + Jcᵀ Sigma Jc has lost W to rounding, and its
    Cholesky asks for corrections on most draws; in the stiff rows' basis it does not."""
    from jrider.solver import interior as ip

    def deltas():
        out = []
        for seed in range(6):
            ctx, res, W, s, z, stiff, red = _stiff_case(seed, 1e-14, 1e-2)
            out.append(float(ip._factor(ctx, red.T, jnp.asarray(0.0), red.w_scale).delta))
        return np.array(out)

    assert np.all(deltas() == 0.0)
    monkeypatch.setattr(ip, "_SIGMA_SPLIT", np.inf)
    assert np.sum(deltas() > 0.0) >= 2


@pytest.mark.parametrize("split", [True, False])
def test_newton_direction_solves_the_whole_system_when_barrier_weights_are_huge(split, monkeypatch):
    """Near the end the active rows' Sigma = z / s reaches 1e12 on rows of norm 100. The
    reduced direction, with the excess Sigma entering in the basis of the stiff rows'
    SVD, solves the unreduced primal-dual system (dx, dy, ds, dz) to 1e-7; with every
    Sigma assembled into K the Hessian is lost in K's rounding, and the direction is off
    in the null space of the active rows."""
    from jrider.solver import interior as ip
    if not split:
        monkeypatch.setattr(ip, "_SIGMA_SPLIT", np.inf)
    n = 6
    ctx, res, W, s, z, stiff, red = _stiff_case(3, 1e-12, 1.0)
    assert int(jnp.sum(stiff.on)) == (3 if split else 0)
    fac = ip._factor(ctx, red.T, jnp.asarray(0.0), red.w_scale)
    assert float(fac.delta) == 0.0
    mu = 1e-12
    r_p, r_c = res.c + s, mu - s * z
    d = ip._direction(ctx, ip._system(ctx, fac.L, red, res, r_c, s, z, stiff), r_p, res.h)
    # the unreduced system, solved directly
    Jh, Jc, nc = np.asarray(res.Jh), np.asarray(res.Jc), 6
    M = np.zeros((n + 2 + 2 * nc, n + 2 + 2 * nc))
    M[:n, :n], M[:n, n:n + 2], M[:n, n + 2 + nc:] = W, Jh.T, Jc.T
    M[n:n + 2, :n] = Jh
    M[n + 2:n + 2 + nc, :n], M[n + 2:n + 2 + nc, n + 2:n + 2 + nc] = Jc, np.eye(nc)
    M[n + 2 + nc:, n + 2:n + 2 + nc], M[n + 2 + nc:, n + 2 + nc:] = np.diag(z), np.diag(s)
    rhs = np.concatenate([-np.asarray(res.r_d), -np.asarray(res.h), -np.asarray(r_p), np.asarray(r_c)])
    exact = np.linalg.solve(M, rhs)
    err = np.max(np.abs(np.asarray(d.dx) - exact[:n])) / np.max(np.abs(exact[:n]))
    if split:
        assert err < 1e-7
        np.testing.assert_allclose(d.dy, exact[n:n + 2], rtol=1e-6)
    else:
        assert err > 1e-3
