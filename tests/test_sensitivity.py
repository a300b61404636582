"""Derivatives of the rider's optimum at 10 parameters: da*/dθ through jrider.solve
against central differences of warm-started re-solves (a weight, a link mass, a saddle
coefficient, an active torque limit); objective_gradient against the derivative through
the solve; the recovery of known weights by fit_weights (inverse optimal control; slow:
benchmarks/fit_recovery.py measures it). The 50-parameter checks, the envelope theorem
and the named report are in test_sensitivity_50.py.

The solves use tight tolerances: the derivative is that of the point found, and at the
default tolerances (1e-8) the re-solves' differences agree with it only to ~3e-4 on
these ill-conditioned problems. About a minute of compilation per problem."""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jrider
from jrider import Conditions
from jrider.inverse import target_from_solution
from jrider.solver import SolverOptions

assert jax.config.jax_enable_x64

TIGHT = SolverOptions(tol_stationarity=1e-11, tol_feasibility=1e-11, tol_complementarity=1e-11,
                      method="interior")
TRUNK = jrider.RiderModel.link_names.index("trunk")


def _zeros(tree):
    return jax.tree_util.tree_map(jnp.zeros_like, tree)


class Case(NamedTuple):
    problem: jrider.Problem
    solution: jrider.Solution
    directions: dict      # name -> a ProblemParams-shaped direction
    jac_params: jax.Array      # (n, k) da*/ds along the k directions
    jac_objective: jax.Array   # (k,) dJ*/ds


def _directions(p, active_torque):
    """The parameter directions checked, each a relative change of one parameter (the
    torque limits: of the active ones), then the 12 weights one by one (unit steps)."""
    z = _zeros(p)
    saddle = _zeros(p.saddle.params)
    saddle["cos"] = saddle["cos"].at[1].set(p.saddle.params["cos"][1])    # vertical range
    saddle = dataclasses.replace(p.saddle, params=saddle)
    out = {
        "weight T_A": z.replace(weights=z.weights.at[0].set(p.weights[0])),
        "mass trunk": z.replace(model=z.model.replace(mass=z.model.mass.at[TRUNK].set(p.model.mass[TRUNK]))),
        "saddle vertical": z.replace(saddle=saddle),
        "torque limit": z.replace(torque_limits=p.torque_limits * active_torque),
    }
    for i in range(12):
        out[f"w{i}"] = z.replace(weights=z.weights.at[i].set(1.0))
    return out


def _along(p, d, s):
    return jax.tree_util.tree_map(lambda a, b: a + s * b, p, d)


def _case(problem) -> Case:
    """The solve, and the derivatives of a* and J* along every direction through it (a
    jvp each: they share one compiled tangent program, where jacfwd's batched one takes
    three times as long to compile)."""
    sol = jrider.solve(problem, options=TIGHT)
    assert sol.status_name == "CONVERGED"
    p = problem.params
    torques = np.abs(np.asarray(problem.evaluate(sol.params, times=problem.grid).torques))
    active = (torques >= np.asarray(p.torque_limits) * (1 - 1e-8)).any(axis=0)
    assert active.any(), "no torque limit is active: the check would test nothing"
    dirs = _directions(p, jnp.asarray(active, jnp.float64))

    def optimum(q):
        out = jrider.solve(problem, params=q, options=TIGHT)
        return out.params, out.objective

    tangents = [jax.jvp(optimum, (p,), (d,))[1] for d in dirs.values()]
    return Case(problem, sol, dirs, jnp.stack([t[0] for t in tangents], axis=1),
                jnp.stack([t[1] for t in tangents]))


@pytest.fixture(scope="module")
def free10():
    """10 parameters: the thesis' 4 pieces without the position conditions (with them
    no 10-parameter trot is feasible)."""
    free = Conditions(seat=False, stirrup="off", rein=False, gaze=False)
    return jrider.sitting_trot(formulation="thesis", limits="grid", conditions=free)


@pytest.fixture(scope="module")
def ten(free10):
    """The 10-parameter trot with joint A's torque limit lowered to 97 % of its peak
    there, so that it is active."""
    base = free10
    sol = jrider.solve(base, options=TIGHT)
    peak = np.abs(np.asarray(base.evaluate(sol.params, times=base.grid).torques)).max(axis=0)
    limits = np.asarray(base.params.torque_limits).copy()
    limits[0] = 0.97 * peak[0]
    return _case(base.with_params(torque_limits=limits))


#: the central differences' steps: Richardson's extrapolation of the steps EPS and EPS / 2
#: (error O(EPS^4)). A single step is either too short for the re-solves' own accuracy
#: (the weight's error grows as 1/eps: 7e-5, 1.5e-4, 2.9e-4 at eps = 2e-4, 1e-4, 5e-5 at
#: 50 parameters) or too long for the curvature (the others' grows as eps^2).
EPS = 1e-3


def _central(problem, sol, p, d, eps):
    plus = jrider.solve(problem, params=_along(p, d, eps), x0=sol.params, options=TIGHT)
    minus = jrider.solve(problem, params=_along(p, d, -eps), x0=sol.params, options=TIGHT)
    ok = plus.status_name == minus.status_name == "CONVERGED"
    return ok, (plus.params - minus.params) / (2 * eps), (plus.objective - minus.objective) / (2 * eps)


def _check_directions(case: Case, rtol):
    problem, sol, p = case.problem, case.solution, case.problem.params
    for k, name in enumerate(list(case.directions)[:4]):
        d = case.directions[name]
        ok1, fd1, fdj1 = _central(problem, sol, p, d, EPS)
        ok2, fd2, fdj2 = _central(problem, sol, p, d, EPS / 2)
        assert ok1 and ok2, name
        fd, fd_J = (4 * fd2 - fd1) / 3, (4 * fdj2 - fdj1) / 3
        err = float(jnp.linalg.norm(fd - case.jac_params[:, k]) / jnp.linalg.norm(fd))
        assert float(jnp.linalg.norm(fd)) > 1e-3, name           # a derivative that can be wrong
        assert err < rtol, f"{name}: relative error {err:.2e}"
        assert float(case.jac_objective[k]) == pytest.approx(float(fd_J), rel=1e-6), name


@pytest.mark.slow
def test_derivatives_at_10_parameters_equal_central_differences(ten):
    _check_directions(ten, rtol=1e-4)


@pytest.mark.slow
def test_objective_gradient_equals_the_derivative_through_the_solve(ten):
    env = jrider.objective_gradient(ten.problem, ten.solution)
    for k, d in enumerate(ten.directions.values()):
        along = sum(jnp.sum(a * b) for a, b in zip(jax.tree_util.tree_leaves(env),
                                                    jax.tree_util.tree_leaves(d)))
        assert float(along) == pytest.approx(float(ten.jac_objective[k]), rel=1e-9, abs=1e-9)


#: the weights the inverse problem's target was made with: unit weights, four changed
TRUE = np.ones(12)
TRUE[[3, 4, 6, 10]] = [4.0, 0.25, 3.0, 0.5]


@pytest.fixture(scope="module")
def recovered(free10):
    """Inverse optimal control: the optimum with known weights is the target, the fit
    starts from unit weights (the solves with the same options as above: the same
    compiled programs)."""
    truth = jrider.solve(free10, params=free10.params.replace(weights=TRUE), options=TIGHT)
    assert truth.status_name == "CONVERGED"
    target = target_from_solution(free10, truth.params, times=np.linspace(0.0, 1.2, 37))
    start = jrider.solve(free10, options=TIGHT)
    return target, start, jrider.fit_weights(free10, target, max_steps=60, options=TIGHT)


@pytest.mark.slow
def test_the_fit_reproduces_the_target_it_was_made_from(free10, recovered):
    target, start, fit = recovered
    angles = np.asarray(free10.evaluate(start.params, times=target.times).theta)
    before = np.degrees(np.sqrt(np.mean((angles - target.angles) ** 2)))
    assert fit.solution.status_name == "CONVERGED"
    assert fit.history[0] == pytest.approx(before, rel=1e-6)
    assert fit.rms_deg < 1e-3, (fit.rms_deg, before, fit.message)
    assert all(b <= a * (1 + 1e-12) for a, b in zip(fit.history, fit.history[1:]))


@pytest.mark.slow
def test_identifiable_weight_ratios_are_recovered(recovered):
    """Among the weights with a leverage over 0.1 deg per 10 %, the ratios are those of
    the target's weights within 10 %; a weight with no leverage is not identified."""
    _, _, fit = recovered
    strong = fit.leverage_deg > 0.1
    assert strong.sum() >= 4, fit.leverage_deg
    ratio = lambda w: np.log(w[strong] / np.exp(np.mean(np.log(w[strong]))))
    err = np.abs(ratio(fit.weights) - ratio(TRUE))
    assert np.all(err < np.log(1.1)), (err, fit.leverage_deg)
    # T_E, trebled in the target, barely moves the optimum: flagged, and not recovered
    assert not fit.identifiable[6]
