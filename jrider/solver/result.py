"""What :func:`jrider.solver.solve` returns: a NamedTuple (a pytree: it jits and vmaps)."""
from __future__ import annotations

import enum
from typing import NamedTuple

import jax
import numpy as np


class Status(enum.IntEnum):
    """Why the solver stopped.

    CONVERGED:      first-order optimality within the tolerances (stationarity,
                    feasibility, complementarity; see SolverOptions).
    INFEASIBLE:     a local-infeasibility verdict; ``params`` is the least-violation point
                    found. Interior point: no acceptable step (the filter line search
                    failed), and its feasibility restoration (Levenberg-Marquardt steps
                    on the violation alone, the affine limits kept) stopped above
                    ``infeasible_violation`` at a stationary point of the violation, both
                    from where the line search failed and from the start. Augmented
                    Lagrangian: it stalled above ``infeasible_violation`` with its
                    penalties capped (``infeasible_patience`` outer iterations without a
                    1 % fall of the violation), and the feasibility restoration that
                    followed (see SolverOptions.feasibility_restoration) ended above it
                    too, at a stationary point of the violation or without lowering it.
                    Either method: or the affine limits alone are inconsistent. ``kkt``
                    and the multipliers are the method's last estimates. For nonlinear
                    constraints this is *local* infeasibility, as IPOPT's "converged to a
                    point of local infeasibility": no first-order change of the
                    parameters lowers the violation there, which a feasible problem can
                    have too. Try other starts (``jrider.multistart``) before concluding that a
                    problem has no solution.
    MAX_ITERATIONS: ``max_outer`` outer iterations without meeting the tolerances;
                    ``params`` is the last iterate (check ``kkt``).
    NON_FINITE:     the cost or constraints were NaN/inf at the start, or every step the
                    inner solver tried led to non-finite values; ``params`` is the last
                    finite iterate (never NaN).
    STALLED:        (interior-point method only) its feasibility restoration stopped at
                    a violation between the tolerance and ``infeasible_violation`` (a
                    precision limit or a shallow minimum of the violation, not a
                    verdict); ``params`` is the last iterate. With
                    ``method="auto"`` (the default) the augmented Lagrangian is then run
                    from the same start, which decides between CONVERGED and INFEASIBLE.
    """

    CONVERGED = 0
    INFEASIBLE = 1
    MAX_ITERATIONS = 2
    NON_FINITE = 3
    STALLED = 4


def decided(status):
    """True (elementwise) where a status is a verdict, CONVERGED or INFEASIBLE: what
    ``method="auto"`` takes from the interior point without asking the augmented
    Lagrangian. Works on numpy and traced jax arrays."""
    return (status == int(Status.CONVERGED)) | (status == int(Status.INFEASIBLE))


class KKT(NamedTuple):
    """First-order residuals of the scaled problem (definitions in SolverOptions)."""

    stationarity: jax.Array
    feasibility: jax.Array
    complementarity: jax.Array


class Solution(NamedTuple):
    """Result of a solve; every field may carry leading batch axes under ``vmap``.

    params:        (n,) the design vector a*.
    objective:     J(a*) = |r(a*)|^2, unscaled.
    residual:      (m,) r(a*) (the problem layer splits J into its terms from it).
    multipliers_eq, multipliers_ineq, multipliers_linear: (ne,), (ni,) >= 0, (nl,) >= 0
                   Lagrange multipliers of the *unscaled* problem
                   grad J + Jhᵀ lam + Jgᵀ mu + Aᵀ nu = 0.
    max_violation: max(|h|, g+, (A a - b)+) at a* (constraints as the NLP scales them).
    kkt:           KKT residuals of the scaled problem.
    active_ineq, active_linear: (ni,), (nl,) bool, inequalities active at a*
                   (g >= -active_tol or multiplier > 0): with the multipliers, what the
                   implicit differentiation of a* through the KKT system uses
                   (:mod:`jrider.solver.implicit`).
    cost_scale:    what the solver divided J by: J0, the cost at the (projected) start
                   (augmented Lagrangian), or J0 / 2 (interior point, whose scaled
                   objective is 2 J / J0).
    outer_iterations, inner_iterations: counts. Augmented Lagrangian: outer iterations and
                   inner (LM) steps in all; interior point: barrier-parameter decreases
                   and Newton iterations.
    status:        int code, see :class:`Status`.
    """

    params: jax.Array
    objective: jax.Array
    residual: jax.Array
    multipliers_eq: jax.Array
    multipliers_ineq: jax.Array
    multipliers_linear: jax.Array
    max_violation: jax.Array
    kkt: KKT
    active_ineq: jax.Array
    active_linear: jax.Array
    cost_scale: jax.Array
    outer_iterations: jax.Array
    inner_iterations: jax.Array
    status: jax.Array

    @property
    def converged(self):
        """True (elementwise under a batch) where status is CONVERGED."""
        return self.status == Status.CONVERGED

    @property
    def status_name(self):
        """Status name(s): a str, or a nested list of str for a batched Solution."""
        codes = np.asarray(self.status)
        if codes.ndim == 0:
            return Status(int(codes)).name
        return np.vectorize(lambda c: Status(int(c)).name, otypes=[object])(codes).tolist()
