"""Inner step of the augmented Lagrangian: projected Levenberg-Marquardt pieces.

For fixed multipliers (lam, mu) and penalties (rho_e, rho_i) the PHR augmented Lagrangian
is, up to a constant, a sum of squares of the stacked residual

    R(a) = [ r / sqrt(J0) ;  sqrt(rho_e/2) (h + lam/rho_e) ;  sqrt(rho_i/2) max(0, g + mu/rho_i) ]

so phi = |R|^2 is minimised subject to the affine limits A a <= b, which are kept exactly:
each step solves the damped model QP

    min_d  grad.d + 1/2 dᵀ(H + diag(tau)) d   s.t.  A d <= b - A a,   H = 2 JRᵀJR (+ S)

by a dense Mehrotra interior-point method (n <= 100: one n x n Cholesky per QP
iteration). Its multipliers nu are the affine-limit multipliers. By default
(``inequality_model="piecewise"``) the inequality rows are not in H: their penalty
rho/2 max(0, g + mu/rho + G d)^2 of the linearised rows is a term of the QP itself, so
the model is exact across the kinks a step crosses. S is an optional
second-order part (exact constraint Hessians, or a structured Dennis-Gay-Welsch secant
estimate of the residuals' and constraints' curvature built from the Jacobians the step
needs anyway). The loop that uses these pieces (gain ratio, Nielsen damping, stopping)
is in jrider.solver.outer: it evaluates the raw stacked values F = [r; h; g] and their
exact ``jacfwd`` Jacobian once per iteration, at the trial point.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# ----------------------------------------------------------------------------- QP ---

class QPResult(NamedTuple):
    d: jax.Array        # (n,) step
    z: jax.Array        # (nl,) multipliers of A d <= s (>= 0)
    primal_res: jax.Array  # ||A d + w - s||_inf at exit (w >= 0 slack)
    iterations: jax.Array


class _QPState(NamedTuple):
    d: jax.Array
    w: jax.Array    # (nl,) slack of A d <= s
    z: jax.Array    # (nl,) its multiplier
    v: jax.Array    # (ni,) elastic variable of the penalised rows (>= 0)
    zv: jax.Array   # (ni,) its multiplier
    it: jax.Array
    done: jax.Array


def max_step(v, dv, tau=1.0):
    """Largest alpha in (0, 1] with v + alpha dv >= (1 - tau) v (v > 0): the fraction to
    the boundary (tau = 1: v + alpha dv >= 0)."""
    ratio = jnp.where(dv < 0, -tau * v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio, initial=jnp.inf))


def _pairs(X, is_pairs: bool):
    """(X_half, sum_halves): K's term Xᵀ diag(D) X as X_hᵀ diag(D_1 + D_2) X_h when the
    rows are +-pairs (X = [X_h; -X_h], two-sided limits): half the work."""
    if not is_pairs:
        return X, lambda D: D
    h = X.shape[0] // 2
    return X[:h], lambda D: D[:h] + D[h:]


def solve_qp(M, c, A, s, *, G=None, g=None, rho=None, G_pairs: bool = False,
             max_iter: int, tol: float) -> QPResult:
    """min 1/2 dᵀ M d + cᵀ d + sum_k rho_k/2 max(0, g_k + G_k d)^2  s.t.  A d <= s,
    by a primal-dual (Mehrotra) interior point.

    M: (n, n) symmetric positive definite; c: (n,); A: (nl, n) static or None; s: (nl,)
    may have negative entries (the start d = 0 need not be feasible). Optional penalised
    rows G: (ni, n), g: (ni,), rho: (ni,) > 0: the piecewise-quadratic PHR penalty of
    linearised inequalities, written smoothly as min over v >= 0 of rho/2 (g + G d + v)^2
    (v = max(0, -(g + G d))), so the QP decides which rows the step switches on or off:
    the model is exact across the penalty's kinks. Infeasible-start method on slacks
    w = s - A d >= 0, v >= 0 and their multipliers z, zv >= 0; each iteration is one
    (n, n) Cholesky (v is eliminated through its diagonal block).

    Two-sided limits give rows in +- pairs (second half = -first half). A static numpy A
    is checked for it; G_pairs=True declares it for G. Either halves the cost of forming
    the Cholesky's matrix, the bulk of an iteration (trot, n = 50: 0.16 -> 0.07 ms; the
    whole QP 3.6 -> 2.5 ms).
    """
    n = M.shape[0]
    dt = M.dtype
    A_pairs = (isinstance(A, np.ndarray) and A.shape[0] % 2 == 0 and A.shape[0] > 0
               and np.array_equal(A[:A.shape[0] // 2], -A[A.shape[0] // 2:]))
    A = jnp.zeros((0, n), dt) if A is None else jnp.asarray(A, dt)
    s = jnp.zeros((0,), dt) if s is None else s
    if G is None:
        G, g, rho = jnp.zeros((0, n), dt), jnp.zeros((0,), dt), jnp.zeros((0,), dt)
    nl, ni = A.shape[0], G.shape[0]
    A_h, fold_A = _pairs(A, A_pairs)
    G_h, fold_G = _pairs(G, G_pairs and ni % 2 == 0)
    npair = max(nl + ni, 1)
    scale = 1.0 + jnp.max(jnp.abs(c))
    s_scale = 1.0 + jnp.max(jnp.abs(s), initial=0.0)

    def residuals(st):
        u = g + G @ st.d + st.v
        r_d = M @ st.d + c + G.T @ (rho * u) + A.T @ st.z
        r_v = rho * u - st.zv
        r_p = A @ st.d + st.w - s
        return r_d, r_v, r_p

    def gap(st):
        return (jnp.dot(st.w, st.z) + jnp.dot(st.v, st.zv)) / npair

    def converged(st):
        r_d, r_v, r_p = residuals(st)
        return ((jnp.max(jnp.abs(r_d)) <= tol * scale)
                & (jnp.max(jnp.abs(r_v), initial=0.0) <= tol * scale)
                & (jnp.max(jnp.abs(r_p), initial=0.0) <= tol * s_scale)
                & (gap(st) <= tol * scale))

    def body(st):
        r_d, r_v, r_p = residuals(st)
        w, z, v, zv = st.w, st.z, st.v, st.zv
        mu = gap(st)
        Dv = zv / v
        ev = rho / (rho + Dv)
        K = (M + A_h.T @ (fold_A(z / w)[:, None] * A_h)
             + G_h.T @ (fold_G(rho * Dv / (rho + Dv))[:, None] * G_h))
        L = jnp.linalg.cholesky(K)

        def direction(r_c, r_cv):
            rhs = (-r_d - A.T @ ((z * r_p - r_c) / w)
                   + G.T @ (ev * (r_v + r_cv / v)))
            dd = jax.scipy.linalg.cho_solve((L, True), rhs)
            dw = -r_p - A @ dd
            dz = (-r_c - z * dw) / w
            dv = (-r_v - r_cv / v - rho * (G @ dd)) / (rho + Dv)
            dzv = (-r_cv - zv * dv) / v
            return dd, dw, dz, dv, dzv

        dd, dw, dz, dv, dzv = direction(w * z, v * zv)          # affine (predictor)
        a_aff = jnp.minimum(jnp.minimum(max_step(w, dw), max_step(z, dz)),
                            jnp.minimum(max_step(v, dv), max_step(zv, dzv)))
        mu_aff = (jnp.dot(w + a_aff * dw, z + a_aff * dz)
                  + jnp.dot(v + a_aff * dv, zv + a_aff * dzv)) / npair
        sigma = (mu_aff / mu) ** 3
        dd, dw, dz, dv, dzv = direction(w * z + dw * dz - sigma * mu,
                                        v * zv + dv * dzv - sigma * mu)   # centred corrector
        alpha = 0.995 * jnp.minimum(jnp.minimum(max_step(w, dw), max_step(z, dz)),
                                    jnp.minimum(max_step(v, dv), max_step(zv, dzv)))
        new = _QPState(st.d + alpha * dd, w + alpha * dw, z + alpha * dz, v + alpha * dv,
                       zv + alpha * dzv, st.it + 1, st.done)
        ok = (jnp.all(jnp.isfinite(new.d)) & jnp.all(jnp.isfinite(new.z))
              & jnp.all(jnp.isfinite(new.zv)))
        new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, st)
        return new._replace(it=st.it + 1, done=(~ok) | converged(new))

    v0 = jnp.maximum(-g, 0.0) + 1.0
    st0 = _QPState(jnp.zeros(n, dt), jnp.maximum(s, 1.0), jnp.ones(nl, dt), v0,
                   rho * (g + v0), jnp.asarray(0), jnp.asarray(False))
    st = jax.lax.while_loop(lambda st: (~st.done) & (st.it < max_iter), body, st0)
    _, _, r_p = residuals(st)
    return QPResult(st.d, st.z, jnp.max(jnp.abs(r_p), initial=0.0), st.it)


def damped_step(H, grad, tau, A, s, *, max_iter: int, tol: float, penalised=None,
                G_pairs: bool = False):
    """The LM step: QP with M = H + diag(tau) under the affine limits (and the optional
    penalised rows ``penalised = (G, g, rho)``, see :func:`solve_qp`), or a Cholesky
    solve when there is neither. tau: (n,) damping per coordinate.

    Returns (d (n,), nu (nl,)). NaN in d (singular system) is left for the caller to
    reject.
    """
    M = H + jnp.diag(tau)
    no_lin = A is None or A.shape[0] == 0
    if no_lin and penalised is None:
        L = jnp.linalg.cholesky(M)
        d = jax.scipy.linalg.cho_solve((L, True), -grad)
        return d, jnp.zeros((0,), H.dtype)
    G, g, rho = (None, None, None) if penalised is None else penalised
    res = solve_qp(M, grad, None if no_lin else A, None if no_lin else s, G=G, g=g, rho=rho,
                   G_pairs=G_pairs, max_iter=max_iter, tol=tol)
    return res.d, res.z


# ------------------------------------------------------------- the AL least squares ---

class ALData(NamedTuple):
    """What the inner problem depends on, fixed during one inner solve."""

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


# ------------------------------------------------------------------- the LM step ---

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
    every direction's curvature scale: the uniform shift by the most negative eigenvalue
    used before damped the soft directions as much as the negative one, and the inner
    solves crawled (n_p = 8 trot from a = 0, with the KKT-Newton acceleration after every
    outer iteration: certified after 4 outer and 757 inner iterations at J = 982 969.256,
    where the shift needed 8 and 1600 and stopped at another local optimum, 983 778.597).

    kinks_in_qp: the ``ni`` inequality rows' penalty rho/2 max(0, g + mu/rho)^2 enters the
    step's QP as a piecewise-quadratic term of the linearised rows (see :func:`solve_qp`)
    instead of through the Gauss-Newton Hessian of the rows active at x: the model then
    sees every row a step switches on or off, and the predicted decrease is that of the
    piecewise model.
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


# --------------------------------------------------- structured secant curvature ---

def second_order_weights(F, al: ALData, m: int, ne: int):
    """w with sum_k w_k Hess F_k = the second-order part of the AL Hessian:
    [2 r / J0; lam + rho h; max(0, mu + rho g)] (the PHR multipliers)."""
    r, h, g = F[:m], F[m:m + ne], F[m + ne:]
    return jnp.concatenate([2.0 * al.inv_J0 * r, al.lam + al.rho_e * h,
                            jnp.maximum(0.0, al.mu + al.rho_i * g)])


def al_gradient(F, JF, al: ALData, m: int, ne: int):
    Ft, c2 = row_weights(F, al, m, ne)
    return 2.0 * (JF.T @ (c2 * Ft))


def secant_update(S, step, y, y_sharp):
    """Dennis-Gay-Welsch (NL2SOL) structured update of S ~ sum w_k Hess F_k.

    step = x+ - x; y = grad L_A(x+) - grad L_A(x) (same AL data); y_sharp =
    (JF(x+) - JF(x))ᵀ w(x+). S is first sized down (min(1, |s.y#| / |s.S.s|)), and the
    update skipped where the curvature condition s.y > 0 fails.
    """
    sy = step @ y
    sSs = step @ (S @ step)
    size = jnp.minimum(1.0, jnp.abs(step @ y_sharp) / jnp.where(jnp.abs(sSs) > 0, jnp.abs(sSs), 1.0))
    S = jnp.where(jnp.abs(sSs) > 0, size * S, S)
    v = y_sharp - S @ step
    ok = sy > 1e-12 * jnp.sqrt((step @ step) * (y @ y))
    syc = jnp.where(ok, sy, 1.0)
    S_new = S + (jnp.outer(v, y) + jnp.outer(y, v)) / syc - (v @ step) * jnp.outer(y, y) / syc ** 2
    return jnp.where(ok & jnp.all(jnp.isfinite(S_new)), S_new, S)
