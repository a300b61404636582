"""The dense convex QP of every projected step, and the projection of a start onto the
affine limits A a <= b.

Both methods keep the affine limits exactly: each Levenberg-Marquardt step (the
augmented Lagrangian's inner steps, the interior point's feasibility restoration) is a
QP under the linearised limits, solved by a primal-dual Mehrotra interior point on
dense matrices (n <= 100: one n x n Cholesky per QP iteration).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.solver.common import Sizes, max_step
from jrider.solver.options import SolverOptions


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


class _QP(NamedTuple):
    """One QP's data (see :func:`solve_qp`), with the halved rows of +-pairs."""

    M: jax.Array
    c: jax.Array
    A: jax.Array
    s: jax.Array
    G: jax.Array
    g: jax.Array
    rho: jax.Array
    A_h: jax.Array
    fold_A: Callable
    G_h: jax.Array
    fold_G: Callable
    npair: int          # complementarity pairs, at least 1
    scale: jax.Array    # of the dual residuals: 1 + max |c|
    s_scale: jax.Array  # of the primal residuals: 1 + max |s|
    tol: float


def _pairs(X, is_pairs: bool):
    """(X_half, sum_halves): K's term Xᵀ diag(D) X as X_hᵀ diag(D_1 + D_2) X_h when the
    rows are +-pairs (X = [X_h; -X_h], two-sided limits): half the work."""
    if not is_pairs:
        return X, lambda D: D
    h = X.shape[0] // 2
    return X[:h], lambda D: D[:h] + D[h:]


def _residuals(q: _QP, st: _QPState):
    """(dual (n,), elastic (ni,), primal (nl,)) residuals."""
    u = q.g + q.G @ st.d + st.v
    r_d = q.M @ st.d + q.c + q.G.T @ (q.rho * u) + q.A.T @ st.z
    r_v = q.rho * u - st.zv
    r_p = q.A @ st.d + st.w - q.s
    return r_d, r_v, r_p


def _gap(q: _QP, st: _QPState):
    return (jnp.dot(st.w, st.z) + jnp.dot(st.v, st.zv)) / q.npair


def _converged(q: _QP, st: _QPState):
    r_d, r_v, r_p = _residuals(q, st)
    return ((jnp.max(jnp.abs(r_d)) <= q.tol * q.scale)
            & (jnp.max(jnp.abs(r_v), initial=0.0) <= q.tol * q.scale)
            & (jnp.max(jnp.abs(r_p), initial=0.0) <= q.tol * q.s_scale)
            & (_gap(q, st) <= q.tol * q.scale))


def _iteration(q: _QP, st: _QPState) -> _QPState:
    """One Mehrotra predictor-corrector iteration; a non-finite one leaves st as it was
    and ends the QP."""
    M, A, G, rho = q.M, q.A, q.G, q.rho
    r_d, r_v, r_p = _residuals(q, st)
    w, z, v, zv = st.w, st.z, st.v, st.zv
    mu = _gap(q, st)
    Dv = zv / v
    ev = rho / (rho + Dv)
    K = (M + q.A_h.T @ (q.fold_A(z / w)[:, None] * q.A_h)
         + q.G_h.T @ (q.fold_G(rho * Dv / (rho + Dv))[:, None] * q.G_h))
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
              + jnp.dot(v + a_aff * dv, zv + a_aff * dzv)) / q.npair
    sigma = (mu_aff / mu) ** 3
    dd, dw, dz, dv, dzv = direction(w * z + dw * dz - sigma * mu,
                                    v * zv + dv * dzv - sigma * mu)   # centred corrector
    alpha = 0.995 * jnp.minimum(jnp.minimum(max_step(w, dw), max_step(z, dz)),
                                jnp.minimum(max_step(v, dv), max_step(zv, dzv)))
    new = _QPState(d=st.d + alpha * dd, w=w + alpha * dw, z=z + alpha * dz, v=v + alpha * dv,
                   zv=zv + alpha * dzv, it=st.it + 1, done=st.done)
    ok = (jnp.all(jnp.isfinite(new.d)) & jnp.all(jnp.isfinite(new.z))
          & jnp.all(jnp.isfinite(new.zv)))
    new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, st)
    return new._replace(it=st.it + 1, done=(~ok) | _converged(q, new))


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
    the Cholesky's matrix, the bulk of an iteration.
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
    q = _QP(M=M, c=c, A=A, s=s, G=G, g=g, rho=rho, A_h=A_h, fold_A=fold_A, G_h=G_h,
            fold_G=fold_G, npair=max(nl + ni, 1), scale=1.0 + jnp.max(jnp.abs(c)),
            s_scale=1.0 + jnp.max(jnp.abs(s), initial=0.0), tol=tol)
    v0 = jnp.maximum(-g, 0.0) + 1.0
    st0 = _QPState(d=jnp.zeros(n, dt), w=jnp.maximum(s, 1.0), z=jnp.ones(nl, dt), v=v0,
                   zv=rho * (g + v0), it=jnp.asarray(0), done=jnp.asarray(False))
    st = jax.lax.while_loop(lambda st: (~st.done) & (st.it < max_iter),
                            lambda st: _iteration(q, st), st0)
    _, _, r_p = _residuals(q, st)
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


def project_start(x0, A, b, sz: Sizes, opt: SolverOptions):
    """(x0 with non-finite entries 0, projected onto A a <= b; whether it satisfies them
    to tol_feasibility). The projection is Euclidean (a QP), so that a solver can keep
    the affine limits exactly from the start. x0: (n,); A: (nl, n) numpy or None."""
    dt = jnp.float64
    x0 = jnp.asarray(x0, dt).reshape(sz.n)
    x0 = jnp.where(jnp.isfinite(x0), x0, 0.0)
    lin_ok = jnp.asarray(True)
    if sz.nl:
        s0 = b - A @ x0
        proj = solve_qp(jnp.eye(sz.n, dtype=dt), jnp.zeros(sz.n, dt), A, s0,
                        max_iter=opt.qp_max_iter, tol=opt.qp_tol)
        x0 = jnp.where(jnp.any(s0 < 0), x0 + proj.d, x0)
        lin_ok = jnp.max(A @ x0 - b) <= opt.tol_feasibility
    return x0, lin_ok
