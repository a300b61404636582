"""The projected Levenberg-Marquardt step on the PHR augmented Lagrangian, written as a
sum of squares: the augmented Lagrangian's inner step, and (with zero multipliers and
unit penalties, so that it measures the violation alone) the interior point's
feasibility restoration step.

For fixed multipliers (lam, mu) and penalties (rho_e, rho_i) the PHR augmented Lagrangian
is, up to a constant, a sum of squares of the stacked residual

    R(a) = [ r / sqrt(J0) ;  sqrt(rho_e/2) (h + lam/rho_e) ;  sqrt(rho_i/2) max(0, g + mu/rho_i) ]

so phi = |R|^2 is minimised subject to the affine limits A a <= b, which are kept exactly:
each step solves the damped model QP (:mod:`jrider.solver.qp`)

    min_d  grad.d + 1/2 dᵀ(H + diag(tau)) d   s.t.  A d <= b - A a,   H = 2 JRᵀJR (+ S)

whose multipliers nu are the affine-limit multipliers. With ``kinks_in_qp`` the
inequality rows are not in H: their penalty rho/2 max(0, g + mu/rho + G d)^2 of the
linearised rows is a term of the QP itself, so the model is exact across the kinks a
step crosses. S is an optional second-order part (exact constraint Hessians, or a
structured secant estimate: :func:`jrider.solver.inner.secant_update`). The damping
follows Nielsen's rule on the gain ratio (actual over predicted decrease of phi).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jrider.solver.qp import damped_step


class ALData(NamedTuple):
    """What the step's sum of squares depends on, fixed during one inner solve (scaled
    units). Zero multipliers and inv_J0, unit penalties: phi = |h|^2/2 + |g+|^2/2, the
    violation alone."""

    lam: jax.Array     # (ne,)
    mu: jax.Array      # (ni,)
    rho_e: jax.Array   # (ne,)
    rho_i: jax.Array   # (ni,)
    inv_J0: jax.Array  # ()
    b: jax.Array       # (nl,)


def row_weights(F, al: ALData, m: int, ne: int):
    """(Ftilde, c2): phi = sum(c2 * Ftilde**2) with Ftilde = [r; h + lam/rho; g + mu/rho].

    c2 = [1/J0; rho_e/2; rho_i/2 * (g + mu/rho > 0)]: the squared row scales of R.
    """
    r, h, g = F[:m], F[m:m + ne], F[m + ne:]
    he = h + al.lam / al.rho_e
    gi = g + al.mu / al.rho_i
    Ft = jnp.concatenate([r, he, gi])
    c2 = jnp.concatenate([jnp.full_like(r, al.inv_J0), 0.5 * al.rho_e,
                          jnp.where(gi > 0, 0.5 * al.rho_i, 0.0)])
    return Ft, c2


def phi_value(F, al, m, ne):
    """phi minus its constant part sum(lam^2/(2 rho)) + sum(mu^2/(2 rho)), in the form
    f~ + lam.h + rho/2 h^2 + sum psi(g) that does not lose the O(1) variation of phi to
    rounding when the multipliers are large (psi = mu g + rho g^2/2 where
    g >= -mu/rho, else -mu^2/(2 rho)). Differences of it are differences of phi."""
    r, h, g = F[:m], F[m:m + ne], F[m + ne:]
    psi = jnp.where(g >= -al.mu / al.rho_i, al.mu * g + 0.5 * al.rho_i * g * g,
                    -0.5 * al.mu * al.mu / al.rho_i)
    return (al.inv_J0 * jnp.sum(r * r) + jnp.sum(al.lam * h + 0.5 * al.rho_e * h * h)
            + jnp.sum(psi))


def gauss_newton(F, JF, al, m, ne, kink: float = 0.0, model_rows: int | None = None):
    """(phi, grad (n,), H (n, n), grad_f (n,), diag (n,)): the AL value, its gradient
    (= gradient of the scaled Lagrangian at the PHR-updated multipliers), the GN Hessian
    2 JRᵀJR, the scaled cost's gradient (for the relative stationarity scale), and the
    diagonal of the full GN Hessian (for the Marquardt damping).

    kink > 0: inequalities within ``kink`` of the max(0, .) switch (g + mu/rho > -kink)
    count in H (not in grad): the model then sees the penalty a step would switch on.
    model_rows: H from the first ``model_rows`` rows of R only (the others are the QP's
    penalised rows); ``diag`` always counts every row.
    """
    Ft, c2 = row_weights(F, al, m, ne)
    grad = 2.0 * (JF.T @ (c2 * Ft))
    if kink > 0:
        gi = Ft[m + ne:]
        c2 = c2.at[m + ne:].set(jnp.where(gi > -kink, 0.5 * al.rho_i, 0.0))
    diag = 2.0 * (c2 @ (JF * JF))
    k = F.shape[0] if model_rows is None else model_rows
    H = 2.0 * (JF[:k].T @ (c2[:k, None] * JF[:k]))
    grad_f = 2.0 * al.inv_J0 * (JF[:m].T @ F[:m])
    return phi_value(F, al, m, ne), grad, H, grad_f, diag



class Proposal(NamedTuple):
    """The GN model at x and its damped step (one QP)."""

    phi: jax.Array    # AL value at x
    grad: jax.Array   # (n,) AL gradient = scaled Lagrangian gradient at PHR multipliers
    H: jax.Array      # (n, n) model Hessian (without the penalised rows if kinks_in_qp)
    d: jax.Array      # (n,) step (may be non-finite: the caller rejects it)
    nu: jax.Array     # (nl,) affine-limit multipliers from the QP
    stat: jax.Array   # ||grad + Aᵀnu||_inf / max(1, ||grad f~||_inf)
    comp: jax.Array   # max |min(b - A x, nu)|
    pred: jax.Array   # the model's predicted decrease of phi for d (undamped model)


def propose(x, F, JF, tau_rel, al: ALData, *, A, m: int, ne: int, qp_max_iter: int,
            qp_tol: float, curvature: Callable | None = None,
            marquardt: bool = True, kink: float = 0.0, ni: int = 0,
            kinks_in_qp: bool = False, ineq_pairs: bool = False) -> Proposal:
    """Model of phi at x (F, JF evaluated there) and the LM step with relative damping
    tau_rel * diag(H) (Marquardt; floored at 1e-8 max diag) or tau_rel * max(diag H)
    (Levenberg), the affine limits kept by the QP.

    curvature: None (Gauss-Newton) or (x, F) -> (n, n), the second-order part of the AL
    Hessian (multiplier-weighted constraint Hessians, optionally the residuals'); the
    model is then made positive definite by taking the absolute value of each of its
    eigenvalues (floored at 1e-10 of the largest), before the damping is added. That keeps
    every direction's curvature scale, where a uniform shift by the most negative
    eigenvalue damps the soft directions as much as the negative one and the inner solves
    crawl.

    kinks_in_qp: the ``ni`` inequality rows' penalty rho/2 max(0, g + mu/rho)^2 enters the
    step's QP as a piecewise-quadratic term of the linearised rows (see
    :func:`jrider.solver.qp.solve_qp`) instead of through the Gauss-Newton Hessian of the
    rows active at x: the model then sees every row a step switches on or off, and the
    predicted decrease is that of the piecewise model.
    """
    pw = kinks_in_qp and ni > 0
    i0 = F.shape[0] - ni
    # the piecewise model's H leaves the inequality rows to the QP; the damping still
    # scales with the full diagonal (the rows active at x included)
    phi, grad, H, grad_f, dH = gauss_newton(F, JF, al, m, ne, kink,
                                            model_rows=i0 if pw else None)
    big = jnp.maximum(jnp.max(dH), 1e-300)
    # Marquardt: damp each coordinate by its own curvature, so the soft directions (the
    # cost's, ~1e-2) are not drowned by a damping sized for the stiff penalty ones (~1e3).
    tau = tau_rel * (jnp.maximum(dH, 1e-8 * big) if marquardt else jnp.full_like(dH, big))
    penalised = None
    c = grad
    if pw:
        # the inequality rows enter the QP as penalised rows
        G = JF[i0:]
        ghat, rho = row_weights(F, al, m, ne)[0][i0:], al.rho_i     # g + mu/rho
        c = grad - G.T @ (rho * jnp.maximum(ghat, 0.0))
        penalised = (G, ghat, rho)
    if curvature is not None:
        H = H + curvature(x, F)
        H = 0.5 * (H + H.T)
        ev, V = jnp.linalg.eigh(H)
        floor = 1e-10 * jnp.maximum(jnp.max(jnp.abs(ev)), 1e-300)
        H = (V * jnp.maximum(jnp.abs(ev), floor)) @ V.T
        H = 0.5 * (H + H.T)
    if A is None or A.shape[0] == 0:
        s = jnp.zeros((0,), x.dtype)
    else:
        s = al.b - jnp.asarray(A) @ x
    d, nu = damped_step(H, c, tau, A, s, max_iter=qp_max_iter, tol=qp_tol,
                        penalised=penalised, G_pairs=ineq_pairs)
    dd = jnp.where(jnp.isfinite(d), d, 0.0)
    pred = -(c @ dd + 0.5 * dd @ (H @ dd))
    if penalised is not None:
        pen = lambda y: 0.5 * jnp.sum(rho * jnp.maximum(y, 0.0) ** 2)
        pred = pred - (pen(ghat + G @ dd) - pen(ghat))
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(grad_f), initial=0.0))
    if A is None or A.shape[0] == 0:
        lag = grad
        comp = jnp.asarray(0.0, x.dtype)
    else:
        lag = grad + jnp.asarray(A).T @ nu
        comp = jnp.max(jnp.abs(jnp.minimum(s, nu)))
    stat = jnp.max(jnp.abs(lag), initial=0.0) / scale
    return Proposal(phi, grad, H, d, nu, stat, comp, pred)


def gain_ratio(prop: Proposal, phi_trial):
    """(actual / predicted decrease, predicted decrease) of the step's model for prop.d."""
    pred = prop.pred
    return (prop.phi - phi_trial) / jnp.where(pred > 0, pred, 1.0), pred


def nielsen_update(tau_rel, nielsen, accept, gain):
    """Nielsen's damping rule: smooth shrink on good steps, geometric growth on bad."""
    shrink = jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
    tau_new = jnp.where(accept, jnp.maximum(tau_rel * shrink, 1e-12), tau_rel * nielsen)
    return tau_new, jnp.where(accept, 2.0, 2.0 * nielsen)


def second_order_weights(F, al: ALData, m: int, ne: int):
    """w with sum_k w_k Hess F_k = the second-order part of the AL Hessian:
    [2 r / J0; lam + rho h; max(0, mu + rho g)] (the PHR multipliers)."""
    r, h, g = F[:m], F[m:m + ne], F[m + ne:]
    return jnp.concatenate([2.0 * al.inv_J0 * r, al.lam + al.rho_e * h,
                            jnp.maximum(0.0, al.mu + al.rho_i * g)])

