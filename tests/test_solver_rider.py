"""The solver on the rider problems themselves: the sitting trot at
n_p = 8 converges to a local optimum that SLSQP, started there, cannot improve; the
thesis default (n_p = 4) is reported infeasible no worse than SLSQP's best; a weighting
on which the augmented Lagrangian stalls in a locally infeasible region is rescued by the
feasibility restoration; the 90-parameter trot converges through the interior point's
restoration phase; a refinement round with no feasible point near it is decided
by the interior point itself, and its verdict survives SLSQP on the violation.

About a minute per problem on 2 cores (most of it the solver's compile)."""
from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest
from scipy.optimize import minimize

import jrider
from jrider.solver import SolverOptions, Status
from jrider.sweep import log_uniform_weights

assert jax.config.jax_enable_x64


def _slsqp(nlp, x0, *, maxiter):
    """SciPy SLSQP on the same NLP with jrider's exact derivatives: (x, J, violation)."""
    p = nlp.params
    f = jax.jit(lambda a: nlp.objective(a, p))
    df = jax.jit(jax.grad(lambda a: nlp.objective(a, p)))
    h = jax.jit(lambda a: nlp.equality(a, p))
    dh = jax.jit(jax.jacfwd(lambda a: nlp.equality(a, p)))
    g = jax.jit(lambda a: -nlp.inequality(a, p))
    dg = jax.jit(jax.jacfwd(lambda a: -nlp.inequality(a, p)))
    A, b = nlp.linear_A, np.asarray(nlp.linear_b(p))
    cons = [dict(type="eq", fun=lambda a: np.asarray(h(a)), jac=lambda a: np.asarray(dh(a))),
            dict(type="ineq", fun=lambda a: np.asarray(g(a)), jac=lambda a: np.asarray(dg(a))),
            dict(type="ineq", fun=lambda a: b - A @ a, jac=lambda a: -A)]
    r = minimize(lambda a: float(f(a)), np.asarray(x0), jac=lambda a: np.asarray(df(a)),
                 constraints=cons, method="SLSQP", options=dict(maxiter=maxiter, ftol=1e-12))
    viol = max(np.abs(np.asarray(h(r.x))).max(), np.max(-np.asarray(g(r.x))),
               np.max(A @ r.x - b), 0.0)
    return r.x, float(f(r.x)), viol


@pytest.fixture(scope="module")
def trot8():
    problem = jrider.sitting_trot(formulation="thesis", n_pieces=8, limits="grid")
    return problem, jrider.solve(problem)


@pytest.mark.slow
def test_trot_np8_interior_point_is_no_worse_than_the_augmented_lagrangian(trot8):
    # both from a = 0: the interior point's optimum (976 905) is no higher than the
    # augmented Lagrangian's (983 779); IPOPT from a = 0: 996 381
    problem, sol = trot8
    al = jrider.solve(problem, options=SolverOptions(method="augmented_lagrangian"))
    assert int(al.status) == Status.CONVERGED, al.status_name
    assert float(sol.objective) <= float(al.objective) * (1 + 1e-6)


def test_trot_np8_converges(trot8):
    problem, sol = trot8
    assert int(sol.status) == Status.CONVERGED, sol.status_name
    assert float(sol.max_violation) <= 1e-8
    assert float(sol.kkt.stationarity) <= 1e-8 and float(sol.kkt.complementarity) <= 1e-8
    assert np.all(np.asarray(sol.multipliers_ineq) >= -1e-8)
    stat, feas, comp = _first_order(problem.nlp, sol)
    assert stat <= 1e-8 and feas <= 1e-8 and comp <= 1e-8, (stat, feas, comp)
    # the default ("auto") is the interior point here: it converges, well before its cap
    assert int(sol.inner_iterations) < jrider.SolverOptions().interior_max_iter // 2
    # the thesis' formulation (limits at the knots) keeps its optimum
    assert float(sol.objective) == pytest.approx(976905.0538012155, rel=1e-9)


@pytest.mark.slow
def test_trot_np8_angle_hull_holds_the_limits_at_every_instant(trot8):
    """With angle_bounds="hull" the optimum keeps every angle within its limits on the
    1 ms grid (with the limits at the knots only, it does not), for a small rise of J."""
    problem, sol = trot8
    knots = problem.report(sol.params)
    assert knots["max_angle_violation_rad"] > np.deg2rad(1.0)
    hull = jrider.sitting_trot(formulation="thesis", n_pieces=8, angle_bounds="hull", limits="grid")
    hsol = jrider.solve(hull)
    assert int(hsol.status) == Status.CONVERGED, hsol.status_name
    assert float(hsol.max_violation) <= 1e-8
    dense = hull.report(hsol.params)
    assert dense["max_angle_violation_rad"] <= 1e-9
    assert float(hsol.objective) <= 1.01 * float(sol.objective)


def test_trot_np8_is_a_local_optimum_slsqp_cannot_improve(trot8):
    problem, sol = trot8
    x, J, viol = _slsqp(problem.nlp, sol.params, maxiter=200)
    J_star = float(sol.objective)
    assert not (viol <= 1e-6 and J < J_star * (1 - 1e-6)), (J, viol, J_star)


def _first_order(nlp, sol):
    """The strict tests recomputed from the Solution with jax.jacfwd of the NLP's own
    functions (not the solver's): (stationarity, feasibility, complementarity), scaled
    as the solver scales them (f~ = J / cost_scale). Complementarity: the lesser of the
    two measures of SolverOptions.tol_complementarity."""
    p, a = nlp.params, sol.params
    J0 = float(sol.cost_scale)
    grad_f = np.asarray(jax.grad(lambda x: nlp.objective(x, p))(a)) / J0
    A, b = np.asarray(nlp.linear_A), np.asarray(nlp.linear_b(p))
    h, g = np.asarray(nlp.equality(a, p)), np.asarray(nlp.inequality(a, p))
    Jh = np.asarray(jax.jacfwd(nlp.equality)(a, p))
    Jg = np.asarray(jax.jacfwd(nlp.inequality)(a, p))
    y, z, zl = (np.asarray(v) / J0 for v in (sol.multipliers_eq, sol.multipliers_ineq,
                                             sol.multipliers_linear))
    r_d = grad_f + Jh.T @ y + Jg.T @ z + A.T @ zl
    stat = np.abs(r_d).max() / max(1.0, np.abs(grad_f).max())
    c = np.concatenate([g, A @ np.asarray(a) - b])
    feas = max(np.abs(h).max(), c.max(), 0.0)
    mult = np.concatenate([z, zl])
    # the augmented Lagrangian's test |min(-c, mu)| or the interior point's products
    # (-c)+ mu (SolverOptions.tol_complementarity): a CONVERGED solve meets one of them
    comp = min(np.abs(np.minimum(-c, mult)).max(), (np.maximum(-c, 0.0) * mult).max())
    return stat, feas, comp


def test_interior_point_certifies_where_its_own_multipliers_stall(trot8):
    # Member 0 of the 16 log-uniform weightings: the interior point's x stops moving
    # (|dx| ~ 1e-12) while its barrier multipliers leave the stationarity at 9e-8 (with
    # them alone it would stall and leave the point to the augmented Lagrangian). The
    # least-squares multipliers of the active set certify it; checked here against the
    # NLP's own derivatives.
    problem, _ = trot8
    w = log_uniform_weights(16, low=0.1, high=10.0, seed=0)[0]
    nlp = dataclasses.replace(problem.nlp, params=problem.params.replace(weights=jax.numpy.asarray(w)))
    sol = jrider.solve(nlp, options=SolverOptions(method="interior"))
    assert int(sol.status) == Status.CONVERGED, sol.status_name
    stat, feas, comp = _first_order(nlp, sol)
    assert stat <= 1e-8 and feas <= 1e-8 and comp <= 1e-8, (stat, feas, comp)
    assert np.all(np.asarray(sol.multipliers_ineq) >= 0)
    assert np.all(np.asarray(sol.multipliers_linear) >= 0)


@pytest.mark.parametrize("member", [105, 38])
def test_interior_point_ends_a_feasible_stall_with_the_kkt_polish(trot8, member):
    # Members of the 1024 log-uniform weightings (seed 0) that the loop alone leaves
    # undecided or nearly so. 105: the line search keeps failing at a feasible, nearly
    # stationary point (certificate at 4.6e-8), where a restoration with fresh
    # multipliers would only return at once; that stall ends the loop STALLED and
    # Newton's method on the certificate's active set certifies the point. 38: a
    # restoration's first try can crawl; one that has not returned after 100 steps
    # starts again from the start (at the objective scale 2 |r|^2 / J0 this member
    # converges without a restoration, so the restart is not exercised here). Checked
    # against the NLP's own derivatives.
    problem, _ = trot8
    w = log_uniform_weights(1024, low=0.1, high=10.0, seed=0)[member]
    nlp = dataclasses.replace(problem.nlp, params=problem.params.replace(weights=jax.numpy.asarray(w)))
    sol = jrider.solve(nlp, options=SolverOptions(method="interior"))
    assert int(sol.status) == Status.CONVERGED, sol.status_name
    assert int(sol.inner_iterations) < SolverOptions().interior_max_iter     # not the cap
    stat, feas, comp = _first_order(nlp, sol)
    assert stat <= 1e-8 and feas <= 1e-8 and comp <= 1e-8, (stat, feas, comp)
    assert np.all(np.asarray(sol.multipliers_ineq) >= -1e-8)
    assert np.all(np.asarray(sol.multipliers_linear) >= -1e-8)


@pytest.mark.slow
def test_host_side_polish_is_the_traced_polish(trot8):
    # Untraced, solve runs the polish as a program of its own, only where the loop's end
    # needs it; traced (sweep, jit, vmap), it is a lax.cond in the solve's program. Member
    # 105 ends the loop STALLED at a feasible point: both must give the same Solution.
    # (x0 and params are the jit's arguments: closed-over constants would be folded into
    # the program and change its rounding, and with it the iterates.)
    from jrider.solver import _interior_unpolished_jit, _Structure
    from jrider.solver.interior import needs_polish
    problem, _ = trot8
    opt = SolverOptions(method="interior")
    w = log_uniform_weights(1024, low=0.1, high=10.0, seed=0)[105]
    nlp = dataclasses.replace(problem.nlp, params=problem.params.replace(weights=jax.numpy.asarray(w)))
    x0 = jax.numpy.zeros((nlp.n_params,))
    loop_sol, _ = _interior_unpolished_jit(_Structure(nlp), opt, x0, nlp.params, False)
    assert needs_polish(np.asarray(loop_sol.status), np.asarray(loop_sol.max_violation), opt)
    host = jrider.solve(nlp, x0=x0, options=opt)
    traced = jax.jit(lambda x0, p: jrider.solve(nlp, x0=x0, params=p, options=opt))(x0, nlp.params)
    assert int(host.status) == int(traced.status) == Status.CONVERGED, host.status_name
    for a, b in zip(jax.tree.leaves(host), jax.tree.leaves(traced)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.fixture(scope="module")
def trot12():
    problem = jrider.sitting_trot(formulation="thesis", n_pieces=12, limits="grid")
    return problem, jrider.solve(problem, options=SolverOptions(method="interior"))


@pytest.mark.slow
def test_trot_np12_interior_point_restores_feasibility_and_converges(trot12):
    # 90 parameters from a = 0: the barrier steps crawl far from feasibility (theta ~ 10,
    # where a method without restoration stalls); the restoration phase, entered once
    # theta falls by less than 10 % over 10 iterations, lowers the violation and hands
    # back to the barrier problem. Checked against the NLP's own derivatives, not the
    # solver's residuals.
    problem, sol = trot12
    assert int(sol.status) == Status.CONVERGED, sol.status_name
    stat, feas, comp = _first_order(problem.nlp, sol)
    assert stat <= 1e-8 and feas <= 1e-8 and comp <= 1e-8, (stat, feas, comp)


@pytest.mark.slow
def test_trot_np12_from_the_coarse_start_converges_lower_in_fewer_iterations(trot12):
    # jrider.coarse_start: the thesis' 4-piece problem (INFEASIBLE: no point meets every
    # limit) solved and its least-violation angles projected onto 12 pieces, exactly, as
    # 4 pieces nest in 12. From there the interior point skips the crawl it makes from
    # a = 0 (J 951 240 in 71 iterations against 1 018 822 in 110)
    problem, sol0 = trot12
    opt = SolverOptions(method="interior")
    start = jrider.coarse_start(problem, options=opt)
    assert start.problem.n_params == 10 and start.solution.status_name == "INFEASIBLE"
    t = np.linspace(problem.t0, problem.tf, 97)
    b = jrider.boundary_values(problem.params.posture, problem.params.rate,
                               problem.params.acceleration)
    np.testing.assert_allclose(problem.spec.evaluate(start.params, b, t),
                               start.problem.spec.evaluate(start.solution.params, b, t),
                               rtol=0, atol=1e-12)
    sol = jrider.solve(problem, x0=start.params, options=opt)
    assert int(sol.status) == Status.CONVERGED, sol.status_name
    stat, feas, comp = _first_order(problem.nlp, sol)
    assert stat <= 1e-8 and feas <= 1e-8 and comp <= 1e-8, (stat, feas, comp)
    assert float(sol.objective) < float(sol0.objective), (float(sol.objective), float(sol0.objective))
    assert int(sol.inner_iterations) < int(sol0.inner_iterations)


def test_coarse_start_checks_its_arguments(trot8):
    problem, _ = trot8
    with pytest.raises(ValueError, match="pieces must be between 1 and the problem's 7, got 8"):
        jrider.coarse_start(problem, pieces=8)
    with pytest.raises(ValueError, match="n_pieces=3 leaves no free parameter"):
        jrider.coarse_start(problem, pieces=3)
    with pytest.raises(TypeError, match="pieces must be an integer"):
        jrider.coarse_start(problem, pieces=4.5)
    with pytest.raises(TypeError, match="needs a jrider Problem"):
        jrider.coarse_start(problem.nlp)


@pytest.mark.slow
def test_thesis_default_is_infeasible_no_worse_than_slsqp():
    problem = jrider.sitting_trot(formulation="thesis", limits="grid")                     # n_p = 4: 10 parameters
    sol = jrider.solve(problem)
    _, _, viol_slsqp = _slsqp(problem.nlp, np.zeros(problem.n_params), maxiter=500)
    if int(sol.status) == Status.CONVERGED:
        assert float(sol.max_violation) <= 1e-8
    else:
        assert int(sol.status) == Status.INFEASIBLE, sol.status_name
        assert float(sol.max_violation) <= viol_slsqp, (float(sol.max_violation), viol_slsqp)
        # the verdict needs a stationary point of the violation: the second restoration
        # try reaches it by Newton steps once its Gauss-Newton start is done (47
        # iterations in all; 154-183 with Gauss-Newton throughout)
        assert int(sol.inner_iterations) < 100, int(sol.inner_iterations)


@pytest.mark.slow
def test_restoration_from_the_start_rescues_a_stalled_weighting(trot8):
    # Member 11 of 16 log-uniform weightings (seed 0, as benchmarks/sweep.py draws them):
    # the augmented Lagrangian stalls at violation 2.2e-3 where the violation itself has a
    # local minimum; IPOPT from a = 0 finds J = 247 273 (benchmarks, one run). Same
    # structure as trot8, other weights: no recompile.
    problem, _ = trot8
    w = log_uniform_weights(16, low=0.1, high=10.0, seed=0)[11]
    nlp = dataclasses.replace(problem.nlp, params=problem.params.replace(weights=jax.numpy.asarray(w)))
    AL = dict(method="augmented_lagrangian")
    stuck = jrider.solve(nlp, options=SolverOptions(feasibility_restoration=False, **AL))
    assert int(stuck.status) == Status.INFEASIBLE and float(stuck.max_violation) > 1e-3
    sol = jrider.solve(nlp, options=SolverOptions(**AL))
    assert int(sol.status) == Status.CONVERGED, sol.status_name
    assert float(sol.max_violation) <= 1e-8
    x, J, viol = _slsqp(nlp, sol.params, maxiter=200)
    assert not (viol <= 1e-6 and J < float(sol.objective) * (1 - 1e-6)), (J, viol, float(sol.objective))


@pytest.mark.slow
def test_full_dual_step_converges_where_the_primal_step_gave_a_false_verdict(trot8):
    # Random start 10 of 16 (feasible_starts, seed 0, spread 0.5), n_p = 8: with the
    # equality multipliers moved by the primal step length (the default) the interior point
    # ends INFEASIBLE after 417 iterations, though feasible points
    # exist; with the whole Newton step for y (IPOPT's alpha_for_y=full) it converges in
    # about 50 and passes the strict first-order tests.
    from jrider.sweep.multistart import feasible_starts
    problem, _ = trot8
    nlp = problem.nlp
    X0 = feasible_starts(nlp.linear_A, np.asarray(nlp.linear_b(nlp.params)), 16, seed=0, spread=0.5)
    opt = SolverOptions(method="interior", interior_dual_step="full")
    sol = jrider.solve(problem, x0=jax.numpy.asarray(X0[10]), options=opt)
    assert int(sol.status) == Status.CONVERGED, sol.status_name
    assert int(sol.inner_iterations) < 150
    stat, feas, comp = _first_order(nlp, sol)
    assert stat <= 1e-8 and feas <= 1e-8 and comp <= 1e-8, (stat, feas, comp)


def test_interior_dual_step_is_checked():
    with pytest.raises(ValueError, match="interior_dual_step.*'half'"):
        SolverOptions(interior_dual_step="half")


def test_an_infeasible_refinement_round_is_decided_by_the_interior_point():
    # The riding trot at 5 pieces (50 parameters): the refinement's second round, with the
    # 8 times the first round's optimum breaks on the 1 ms grid, has no feasible point
    # near it. The interior point alone gives the verdict (it took 500 iterations without
    # one, crawling at mu0 and then in its restoration phase; IPOPT: 120 iterations),
    # and the verdict is honest: SLSQP minimising the violation from the verdict's point,
    # under the same affine limits, lowers it by less than 1 %.
    from jrider.problem.refine import Tolerances, check
    problem = jrider.sitting_trot(5)
    first = jrider.solve(problem)
    assert int(first.status) == Status.CONVERGED, first.status_name
    new = check(problem, np.asarray(first.params), Tolerances()).new
    assert new.size > 0
    second = problem.with_path_times(np.concatenate([problem.path_times, new]))
    sol = jrider.solve(second, x0=first.params, options=SolverOptions(method="interior"))
    assert int(sol.status) == Status.INFEASIBLE, sol.status_name
    assert int(sol.inner_iterations) < 250, int(sol.inner_iterations)
    nlp, p = second.nlp, second.params
    viol = jax.jit(lambda a: 0.5 * (jax.numpy.sum(nlp.equality(a, p) ** 2)
                                    + jax.numpy.sum(jax.numpy.maximum(nlp.inequality(a, p), 0.0) ** 2)))
    dviol = jax.jit(jax.grad(viol))
    A, b = nlp.linear_A, np.asarray(nlp.linear_b(p))
    v0 = float(viol(sol.params))
    r = minimize(lambda a: float(viol(a)), np.asarray(sol.params),
                 jac=lambda a: np.asarray(dviol(a)), method="SLSQP",
                 constraints=[dict(type="ineq", fun=lambda a: b - A @ a, jac=lambda a: -A)],
                 options=dict(maxiter=500, ftol=1e-14))
    assert np.max(A @ r.x - b) <= 1e-8
    assert float(viol(r.x)) >= 0.99 * v0, (float(viol(r.x)), v0)
