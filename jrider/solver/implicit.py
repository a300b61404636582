"""Derivatives of a solution with respect to the problem's parameters: the implicit
function theorem on the KKT system of the active set.

At a solution a* with multipliers y (equalities, active inequalities, active affine
rows; c = [h; g; A a - b] the constraints), the first-order conditions

    grad_a L(a, y, p) = 0,    c_act(a, p) = 0,    L = |r|^2 + y . c

hold in a neighbourhood of p for the same active set (strict complementarity), and
differentiating them gives the tangent (da, dy) of a change dp of the parameters:

    [ H   C^T ] [da]     [ d/dp grad_a L . dp ]
    [ C    0  ] [dy] = - [ d/dp c_act    . dp ]

H is the Hessian of the Lagrangian in a (exact: the NLP's own second derivatives, the
Newton matrix of the solver's iteration), C the Jacobian of the active constraints.
jrider solves it by the null-space method, which also copes with a dependent active set:
an SVD of the row-normalised C gives a particular solution da_p (its pseudo-inverse,
the least-squares one when C is rank deficient) and a basis Z of its null space, and
the reduced Hessian Z^T H Z gives the rest, da = da_p + Z w with
Z^T H Z w = -Z^T (d grad_a L . dp + H da_p). The map dp -> (da, dy) is linear with
matrices of the primal point only, so JAX transposes it: reverse mode (``grad``, ``vjp``)
costs one vector-Jacobian product of grad_a L and of c in p, besides the factorisation.

Degenerate points, where the derivative is one of several one-sided ones or is not
unique, are flagged (:class:`Degeneracy`): a weakly active constraint (active, with a
multiplier below ``WEAK`` times the cost scale), a dependent active set (fewer
independent rows than active rows: the multipliers' tangent is then the least-squares
one), or a reduced Hessian that is singular or indefinite (relative eigenvalue below
``SINGULAR``: the pseudo-inverse's tangent is returned). The derivative given there is
that of the active set found.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jrider.solver.common import Sizes, sizes

#: an active inequality with a (scaled) multiplier below this is weakly active
WEAK = 1e-6
#: singular values of the row-normalised active Jacobian below this, relative to the
#: largest, count as dependent rows
RANK = 1e-9
#: eigenvalues of the reduced Hessian below this, relative to the Hessian's largest,
#: make it singular
SINGULAR = 1e-11


class Degeneracy(NamedTuple):
    """What makes a solution's derivative ill-defined (each may carry batch axes).

    weakly_active:  number of active inequalities with a multiplier below WEAK times
                    the cost scale (the derivative is then one-sided).
    dependent:      the active constraints' Jacobian has fewer independent rows than
                    active rows (the multipliers are not unique).
    singular:       the reduced Hessian is singular or indefinite on the active set's
                    null space (the optimum is not an isolated strict minimum).
    degenerate:     any of the three.
    """

    weakly_active: jax.Array
    dependent: jax.Array
    singular: jax.Array
    degenerate: jax.Array


class Factors(NamedTuple):
    """The primal parts of the implicit system at one solution, reused by every tangent.

    hessian (n, n): H of the Lagrangian; jr (m, n): the residuals' Jacobian;
    row_scale (M,): 1 / |row| on the active rows of c = [h; g; A a - b], 0 elsewhere;
    u (M, n), s_inv (n,), vt (n, n): the SVD of the row-normalised active Jacobian
    (s_inv 0 beyond its rank); null (n,) bool: the columns of vt^T that span its null
    space; q (n, n), lam_inv (n,): the eigendecomposition of the reduced Hessian in the
    coordinates vt (lam_inv 0 where singular); degeneracy: :class:`Degeneracy`.
    """

    hessian: jax.Array
    jr: jax.Array
    row_scale: jax.Array
    u: jax.Array
    s_inv: jax.Array
    vt: jax.Array
    null: jax.Array
    q: jax.Array
    lam_inv: jax.Array
    degeneracy: Degeneracy


class Tangent(NamedTuple):
    """The first-order change of a solution along dp: params (n,), objective (),
    residual (m,), multipliers_eq (ne,), multipliers_ineq (ni,), multipliers_linear (nl,)."""

    params: jax.Array
    objective: jax.Array
    residual: jax.Array
    multipliers_eq: jax.Array
    multipliers_ineq: jax.Array
    multipliers_linear: jax.Array


def _affine(nlp, sz: Sizes, p):
    """(A (nl, n), b(p) (nl,)): the affine rows, empty when there are none."""
    if sz.nl == 0:
        return jnp.zeros((0, sz.n)), jnp.zeros((0,))
    return jnp.asarray(nlp.linear_A, jnp.float64), jnp.ravel(nlp.linear_b(p))


def _multipliers(sol) -> jax.Array:
    """[y_eq; y_ineq] (ne + ni,) of the solution (the nonlinear rows)."""
    return jnp.concatenate([sol.multipliers_eq, sol.multipliers_ineq])


def _active(sol, sz: Sizes) -> jax.Array:
    """(M,) bool: the equalities and the active inequalities of c = [h; g; A a - b]."""
    return jnp.concatenate([jnp.ones((sz.ne,), bool), sol.active_ineq, sol.active_linear])


def _constraints(nlp, sz: Sizes, a, p):
    """(c (M,) = [h; g; A a - b(p)], r (m,)) at (a, p)."""
    A, b = _affine(nlp, sz, p)
    F = nlp.stack_compact(a, p)
    return jnp.concatenate([F[sz.m:], A @ a - b]), F[:sz.m]


def kkt_functions(nlp, sol, p):
    """(grad_a L (n,), c (M,), r (m,)) at (a*, p) with the solution's multipliers held:
    the functions of p whose tangents make the implicit system's right-hand side."""
    sz = sizes(nlp, p)
    y = jnp.concatenate([_multipliers(sol), sol.multipliers_linear])

    def lagrangian(x):
        c, r = _constraints(nlp, sz, x, p)
        return jnp.sum(r * r) + jnp.dot(c, y)

    c, r = _constraints(nlp, sz, sol.params, p)
    return jax.grad(lagrangian)(sol.params), c, r


def _hessian(nlp, sz: Sizes, sol, p):
    """(H (n, n), JF (m+ne+ni, n)): the Lagrangian's Hessian in a and the stacked
    Jacobian at a*, from the NLP's derivatives (the solver's own Newton matrix)."""
    y = _multipliers(sol)

    def weights(F):
        w = jnp.concatenate([2.0 * F[:sz.m], y])
        d = jnp.concatenate([jnp.full((sz.m,), 2.0), jnp.zeros((sz.ne + sz.ni,))])
        return w, d

    _, JF, H = nlp.derivatives(sol.params, p, weights)
    return 0.5 * (H + H.T), JF


def factors(nlp, sol, p) -> Factors:
    """The :class:`Factors` of ``sol`` (unbatched; vmap it over a batch)."""
    sz = sizes(nlp, p)
    H, JF = _hessian(nlp, sz, sol, p)
    A, _ = _affine(nlp, sz, p)
    C = jnp.concatenate([JF[sz.m:], A])                                    # (M, n)
    norm = jnp.linalg.norm(C, axis=1)
    act = _active(sol, sz) & (norm > 0)
    row_scale = jnp.where(act, 1.0 / jnp.where(norm > 0, norm, 1.0), 0.0)
    # padded with n zero rows so that vt is (n, n) whatever the number of rows
    padded = jnp.concatenate([C * row_scale[:, None], jnp.zeros((sz.n, sz.n))])
    u, s, vt = jnp.linalg.svd(padded, full_matrices=False)
    ranked = s > RANK * jnp.maximum(s[0], 1.0)
    s_inv = jnp.where(ranked, 1.0 / jnp.where(ranked, s, 1.0), 0.0)
    null = ~ranked
    scale = jnp.maximum(jnp.max(jnp.abs(jnp.linalg.eigvalsh(H))), 1e-300)
    reduced = (vt @ H @ vt.T) * (null[:, None] & null[None, :])
    reduced = reduced + jnp.diag(jnp.where(null, 0.0, scale))
    lam, q = jnp.linalg.eigh(reduced)
    solid = lam > SINGULAR * scale
    lam_inv = jnp.where(solid, 1.0 / jnp.where(solid, lam, 1.0), 0.0)
    weak = sol.multipliers_ineq <= WEAK * sol.cost_scale
    weak_lin = sol.multipliers_linear <= WEAK * sol.cost_scale
    n_weak = (jnp.sum(sol.active_ineq & weak & act[sz.ne:sz.ne + sz.ni])
              + jnp.sum(sol.active_linear & weak_lin & act[sz.ne + sz.ni:]))
    dependent = jnp.sum(ranked) < jnp.sum(act)
    singular = ~jnp.all(solid)
    deg = Degeneracy(weakly_active=n_weak, dependent=dependent, singular=singular,
                     degenerate=(n_weak > 0) | dependent | singular)
    return Factors(hessian=H, jr=JF[:sz.m], row_scale=row_scale, u=u[:C.shape[0]],
                   s_inv=s_inv, vt=vt, null=null, q=q, lam_inv=lam_inv, degeneracy=deg)


def _valid(sol):
    """1 where the solve converged, NaN elsewhere: what every derivative is multiplied by."""
    return jnp.where(sol.status == 0, 1.0, jnp.nan)


def objective_tangent(nlp, sol, p, dp):
    """dJ* along dp by the envelope theorem: dL/dp . dp at fixed (a*, y), exact at a KKT
    point, independent of da (no factorisation: the gradient of J* alone never computes
    one), y of the inactive rows not counted. NaN where not CONVERGED."""
    sz = sizes(nlp, p)
    y = jnp.concatenate([_multipliers(sol), sol.multipliers_linear])
    y = jnp.where(_active(sol, sz), y, 0.0)
    _, (d_c, d_r) = jax.jvp(lambda q: _constraints(nlp, sz, sol.params, q), (p,), (dp,))
    return _valid(sol) * (2.0 * jnp.dot(sol.residual, d_r) + jnp.dot(y, d_c))


def tangent(nlp, sol, p, fac: Factors, dp) -> Tangent:
    """The :class:`Tangent` of ``sol`` along the parameter change ``dp`` (a pytree like
    p), linear in dp; its objective from :func:`objective_tangent`. NaN everywhere where
    the solve did not converge (status other than CONVERGED: there is no optimum to
    differentiate)."""
    sz = sizes(nlp, p)
    _, (d_grad, d_c, d_r) = jax.jvp(lambda q: kkt_functions(nlp, sol, q), (p,), (dp,))
    vt, u, H = fac.vt, fac.u, fac.hessian
    # the particular solution of C da = -dc (least squares where C is dependent)
    da_p = vt.T @ (fac.s_inv * (u.T @ (-d_c * fac.row_scale)))
    # the rest, in the null space of C, from the reduced Hessian
    rhs = jnp.where(fac.null, vt @ (-d_grad - H @ da_p), 0.0)
    w = fac.q @ (fac.lam_inv * (fac.q.T @ rhs))
    da = da_p + vt.T @ jnp.where(fac.null, w, 0.0)
    # multipliers: C^T dy = -(d grad + H da), least squares over the active rows
    dy = fac.row_scale * (u @ (fac.s_inv * (vt @ (-d_grad - H @ da))))
    dr = fac.jr @ da + d_r
    nan = _valid(sol)
    return Tangent(params=nan * da, objective=objective_tangent(nlp, sol, p, dp),
                   residual=nan * dr, multipliers_eq=nan * dy[:sz.ne],
                   multipliers_ineq=nan * dy[sz.ne:sz.ne + sz.ni],
                   multipliers_linear=nan * dy[sz.ne + sz.ni:])


def objective_gradient(nlp, sol, p):
    """dJ*/dp (a pytree like p) by the envelope theorem: the transpose of
    :func:`objective_tangent`, the gradient in p of the Lagrangian |r|^2 + y . c at
    (a*, y) fixed. Equal to the gradient of ``solve(...).objective`` for a fraction of
    its cost: no Hessian, no factorisation. NaN where not CONVERGED."""
    zero = jax.tree_util.tree_map(jnp.zeros_like, p)
    return jax.linear_transpose(lambda dp: objective_tangent(nlp, sol, p, dp), zero)(
        jnp.asarray(1.0))[0]
