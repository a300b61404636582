"""Newton's method on the KKT system of the active set: the KKT-Newton polish.

ALGENCAN accelerates its augmented Lagrangian this way. Once the active constraints are
known, the first-order conditions of the scaled problem

    grad f~(x) + C(x)^T (m * nu) = 0,    m * c(x) = 0,    (1 - m) * nu = 0

(c stacks h, g, A x - b; m masks the equalities and the active inequalities) are a square
system, and Newton's method with the exact Hessian of the Lagrangian converges
quadratically from a nearby point. The augmented Lagrangian (:mod:`jrider.solver.outer`)
tries it after every outer iteration: before the active set is found, pure Newton steps
diverge and the point is rejected; once it is, a few steps certify a point at which the
augmented Lagrangian alone stalls short of the stationarity tolerance. (Tried every so
many inner iterations instead, from the PHR multiplier estimates, it certifies no
earlier and costs more than it saves.) The interior point (:mod:`jrider.solver.interior`)
polishes an undecided, nearly feasible end with it, on the active set of its
least-squares certificate.

The polished point is accepted only if it is a KKT point within the solver's tolerances:
finite, feasible, stationary, inequality multipliers >= 0, the active set kept (no
inactive constraint becomes violated), and an objective no higher than the given
solution's by more than 1e-6 relative (that point may be slightly infeasible, hence
slightly lower). Otherwise the solution is returned unchanged. The reduced Hessian is
not checked: the status certifies first-order optimality, as the methods' own tests do.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jrider.solver.options import SolverOptions
from jrider.solver.result import KKT, Solution, Status

#: the regularisation of the active rows' block of the KKT matrix
_DELTA_C = 1e-10


def kkt_polish(nlp, sol: Solution, params, opt: SolverOptions) -> Solution:
    """Up to ``opt.kkt_newton_steps`` Newton steps on the active-set KKT system, from
    ``sol`` (its params, multipliers, active sets and cost scale); returns ``sol``
    improved to CONVERGED, or unchanged. jit/vmap-friendly."""
    J0 = sol.cost_scale
    x0 = sol.params
    n, m_r = x0.shape[0], sol.residual.shape[0]
    ne, ni = sol.multipliers_eq.shape[0], sol.multipliers_ineq.shape[0]
    if nlp.linear_A is not None:
        A = jnp.asarray(nlp.linear_A)
        b = jnp.ravel(nlp.linear_b(params))
    else:
        A, b = jnp.zeros((0, n), x0.dtype), jnp.zeros((0,), x0.dtype)

    def evaluate(x):
        """r, c = [h; g; A x - b], grad f~, C = dc/dx, dr/dx: one forward pass of the
        NLP's compact stacked function (a handful of runs per solve, so its short
        compile is what counts)."""
        F, JF = nlp.stack_and_jacobian_compact(x, params)
        r, Jr = F[:m_r], JF[:m_r]
        c = jnp.concatenate([F[m_r:], A @ x - b])
        C = jnp.concatenate([JF[m_r:], A])
        return r, c, 2.0 * (Jr.T @ r) / J0, C, Jr

    def hessian(x, r, Jr, nu):
        """Hessian of the scaled Lagrangian: the Gauss-Newton part plus the stacked
        function's second order weighted by [2 r / J0; nu] (affine rows have none)."""
        w = jax.lax.stop_gradient(jnp.concatenate([2.0 * r / J0, nu[:ne + ni]]))
        return 2.0 * (Jr.T @ Jr) / J0 + nlp.hessian(x, params, w)

    # equalities always, inequalities as the solution marks them
    m = jnp.concatenate([jnp.ones((ne,), bool), sol.active_ineq,
                         sol.active_linear]).astype(x0.dtype)
    nu0 = m * jnp.concatenate([sol.multipliers_eq, sol.multipliers_ineq,
                               sol.multipliers_linear]) / J0

    steps = opt.kkt_newton_steps

    def step(carry, i):
        """Evaluate at x; unless this is the last pass, take the Newton step. The last
        pass only evaluates, for the test: one trace of the evaluation (its compile is
        the polish's largest part after the Hessian's)."""
        x, nu = carry
        r, c, grad_f, C, Jr = evaluate(x)

        def newton(_):
            F = jnp.concatenate([grad_f + C.T @ (nu * m), m * c + (1.0 - m) * nu])
            # -delta on the active rows (IPOPT's delta_c): active rows that depend on
            # each other (a joint resting on its limit over a whole piece makes all its
            # Bernstein coefficients active, more rows than the piece has parameters)
            # leave K singular; regularised, the multipliers' step is the least-norm one
            K = jnp.block([[hessian(x, r, Jr, nu * m), C.T * m[None, :]],
                           [C * m[:, None], jnp.diag(1.0 - m - _DELTA_C * m)]])
            d = jnp.linalg.solve(K, -F)
            x_new, nu_new = x + d[:n], nu + d[n:]
            ok = jnp.all(jnp.isfinite(x_new)) & jnp.all(jnp.isfinite(nu_new))
            return jnp.where(ok, x_new, x), jnp.where(ok, nu_new, nu)

        # i is the scan counter, never batched: a real branch under vmap too
        return (jax.lax.cond(i < steps, newton, lambda _: (x, nu), None),
                _Evaluation(r=r, c=c, grad_f=grad_f, C=C))

    (x, nu), evals = jax.lax.scan(step, (x0, nu0), jnp.arange(steps + 1))
    return _accepted(sol, opt, x, nu, m, jax.tree.map(lambda v: v[-1], evals))


class _Evaluation(NamedTuple):
    r: jax.Array        # (m_r,) residuals
    c: jax.Array        # (ne + ni + nl,) [h; g; A x - b]
    grad_f: jax.Array   # (n,) gradient of f~
    C: jax.Array        # (ne + ni + nl, n) dc/dx


def _accepted(sol: Solution, opt: SolverOptions, x, nu, m, ev: _Evaluation) -> Solution:
    """The polished Solution at (x, nu) (ev: the values there) if it passes the tests
    (module docstring), else ``sol``."""
    J0 = sol.cost_scale
    ne, ni = sol.multipliers_eq.shape[0], sol.multipliers_ineq.shape[0]
    r, c, grad_f, C = ev
    stat = jnp.max(jnp.abs(grad_f + C.T @ (nu * m)), initial=0.0)
    stat_rel = stat / jnp.maximum(1.0, jnp.max(jnp.abs(grad_f), initial=0.0))
    feas = jnp.maximum(jnp.max(jnp.abs(c[:ne]), initial=0.0), jnp.max(c[ne:], initial=0.0))
    nu_in = nu[ne:]
    comp = jnp.max(jnp.abs(jnp.minimum(-c[ne:], nu_in)), initial=0.0)
    J = jnp.sum(r * r)
    accept = ((sol.status != int(Status.CONVERGED))
              & jnp.all(jnp.isfinite(x)) & jnp.isfinite(J)
              & (stat_rel <= opt.tol_stationarity) & (feas <= opt.tol_feasibility)
              & (comp <= opt.tol_complementarity)
              & jnp.all(nu_in >= -opt.tol_complementarity)
              & (J <= sol.objective + 1e-6 * jnp.abs(sol.objective)))
    new = sol._replace(
        params=x, objective=J, residual=r,
        multipliers_eq=J0 * nu[:ne], multipliers_ineq=J0 * nu[ne:ne + ni],
        multipliers_linear=J0 * nu[ne + ni:], max_violation=jnp.maximum(feas, 0.0),
        kkt=KKT(stat_rel, jnp.maximum(feas, 0.0), comp),
        active_ineq=(c[ne:ne + ni] >= -opt.active_tol) | (nu[ne:ne + ni] > opt.active_tol),
        active_linear=(c[ne + ni:] >= -opt.active_tol) | (nu[ne + ni:] > opt.active_tol),
        status=jnp.where(accept, int(Status.CONVERGED), sol.status))
    return jax.tree_util.tree_map(lambda a, b: jnp.where(accept, a, b), new, sol)
