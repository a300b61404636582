"""The augmented Lagrangian's inner iteration: one projected Levenberg-Marquardt step
(:func:`jrider.solver.lm.propose`) on the PHR augmented Lagrangian at the outer loop's
multipliers and penalties, accepted by its gain ratio, with Nielsen's damping.

The step's model is Gauss-Newton, optionally with a second-order part
(``SolverOptions.hessian``): the exact multiplier-weighted Hessians, or a structured
Dennis-Gay-Welsch secant estimate S of the residuals' and constraints' curvature built
from the Jacobians the step computes anyway (no extra evaluation, no extra trace); each
step then uses Gauss-Newton or Gauss-Newton + S, whichever predicted the last step
better, as NL2SOL does. The loop state is :class:`jrider.solver.al_state.LoopState`.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jrider.solver.al_state import Context, LoopState
from jrider.solver.common import feasibility
from jrider.solver.lm import (
    ALData,
    Proposal,
    gain_ratio,
    nielsen_update,
    phi_value,
    propose,
    row_weights,
    second_order_weights,
)
from jrider.solver.result import Status


def step_data(st: LoopState, b) -> ALData:
    """The data of the inner steps: the augmented Lagrangian's, or in restoration the
    violation alone (no objective, no multipliers, unit penalties: phi = |h|^2/2 +
    |g+|^2/2). b: (nl,) the affine limits' right-hand side."""
    r, o = st.resto.active, st.outer
    return ALData(jnp.where(r, 0.0, o.lam), jnp.where(r, 0.0, o.mu),
                  jnp.where(r, 1.0, o.rho_e), jnp.where(r, 1.0, o.rho_i),
                  jnp.where(r, 0.0, st.iterate.inv_J0), b)


def _curvature(ctx: Context, al: ALData):
    """Second-order part of the AL Hessian at PHR multipliers, (x, F) -> (n, n), or None
    (Gauss-Newton)."""
    opt, sz = ctx.opt, ctx.sz
    exact = opt.hessian == "exact"
    if opt.hessian in ("gauss_newton", "secant") or (not exact and sz.ne + sz.ni == 0):
        return None

    def S(x, F):
        r, h, g = F[:sz.m], F[sz.m:sz.m + sz.ne], F[sz.m + sz.ne:]
        w_r = 2.0 * al.inv_J0 * r if exact else jnp.zeros_like(r)
        w = jnp.concatenate([w_r, al.lam + al.rho_e * h,
                             jnp.maximum(0.0, al.mu + al.rho_i * g)])
        return ctx.nlp.hessian(x, ctx.p, jax.lax.stop_gradient(w))
    return S


def proposal(ctx: Context, st: LoopState, al: ALData) -> Proposal:
    """The LM step at x, with the best affine-multiplier estimate seen at x: x is
    unchanged across rejected steps, and a heavily damped QP gives a poor estimate, so
    the test must not drift with the damping."""
    opt, sz, it, inn = ctx.opt, ctx.sz, st.iterate, st.inner
    if opt.hessian == "secant":
        # the secant estimate is the AL's curvature: Gauss-Newton in restoration
        curvature = lambda x, F: jnp.where(inn.use_S & ~st.resto.active, inn.S, 0.0)
    else:
        curvature = _curvature(ctx, al)
    pr = propose(it.x, it.F, it.JF, inn.tau_rel, al, A=ctx.A, m=sz.m, ne=sz.ne,
                 qp_max_iter=opt.qp_max_iter, qp_tol=opt.qp_tol, curvature=curvature,
                 marquardt=opt.damping == "marquardt", kink=opt.kink_margin,
                 ni=sz.ni, kinks_in_qp=opt.inequality_model == "piecewise",
                 ineq_pairs=ctx.nlp.inequality_pairs)
    better = inn.fresh | (jnp.maximum(pr.stat, pr.comp) < jnp.maximum(inn.x_stat, inn.x_comp))
    return pr._replace(nu=jnp.where(better, pr.nu, inn.x_nu),
                       stat=jnp.where(better, pr.stat, inn.x_stat),
                       comp=jnp.where(better, pr.comp, inn.x_comp))


def solved(ctx: Context, st: LoopState, pr: Proposal):
    """Whether the inner problem is done: solved to eps, no descent left (damping at
    its cap, or a step that did not move x), or the inner iteration cap."""
    opt, inn = ctx.opt, st.inner
    return st.progress.started & (((pr.stat <= st.outer.eps) & (pr.comp <= st.outer.eps))
                                  | (inn.tau_rel >= opt.damping_max)
                                  | (inn.it >= opt.max_inner) | inn.stalled)


def lm_step(ctx: Context, st: LoopState, pr: Proposal, al: ALData, inner_done) -> LoopState:
    """Try the proposed step: accepted where the gain ratio exceeds 1e-4 (or at the
    rounding floor, below), the damping updated by Nielsen's rule. The first iteration
    evaluates x0 and takes it (J0 is the cost there)."""
    opt, sz, it, inn, started = ctx.opt, ctx.sz, st.iterate, st.inner, st.progress.started
    d_ok = jnp.all(jnp.isfinite(pr.d))
    xt = jnp.where(started, it.x + jnp.where(d_ok, pr.d, 0.0), it.x)
    # skip the evaluation on outer-update iterations (a select under vmap)
    Ft, JFt = jax.lax.cond(inner_done, lambda: (it.F, it.JF), lambda: ctx.evaluate(xt))
    finite = jnp.all(jnp.isfinite(Ft)) & jnp.all(jnp.isfinite(JFt))
    J_start = jnp.sum(Ft[:sz.m] ** 2)
    inv_J0 = jnp.where(started, it.inv_J0,
                       1.0 / jnp.where(finite & (J_start > 1e-12), J_start, 1.0))
    phit = phi_value(Ft, al._replace(inv_J0=jnp.where(started, al.inv_J0, inv_J0)),
                     sz.m, sz.ne)
    gain, pred = gain_ratio(pr, phit)
    # At the rounding floor the gain ratio is noise: trust the model there (this is what
    # polishes stationarity below sqrt(machine eps)), unless phi rose.
    rnd = 1e-13 * (1.0 + jnp.abs(pr.phi))
    floor = d_ok & (pred <= rnd)
    floor_ok = floor & finite & (phit <= pr.phi + 10.0 * rnd)
    accept_step = d_ok & finite & (((pred > 0) & (gain > 1e-4)) | floor_ok)
    accept = jnp.where(started, accept_step, True)   # the first evaluation: x0
    # a step trusted at the floor counts as a good one: the damping must not climb on
    # rounding noise (a huge damping also spoils the QP's multiplier estimate)
    gain = jnp.where(floor_ok, 1.0, gain)
    tau_rel, nielsen = nielsen_update(inn.tau_rel, inn.nielsen, accept_step, gain)
    tau_rel = jnp.where(started, tau_rel, inn.tau_rel)
    nielsen = jnp.where(started, nielsen, inn.nielsen)
    tiny = jnp.max(jnp.abs(pr.d)) <= 1e-15 * (1.0 + jnp.max(jnp.abs(it.x)))

    n_nf = jnp.where(accept, 0, inn.n_nonfinite + jnp.where(finite, 0, 1))
    # non-finite at x0, or every damped trial step non-finite: stop, keep x finite
    nonfinite = jnp.where(started, (tau_rel >= opt.damping_max) & (n_nf > 0), ~finite)
    x = jnp.where(accept, xt, it.x)
    S, use_S = inn.S, inn.use_S
    if opt.hessian == "secant":
        S, use_S = _secant(ctx, st, pr, al, xt, Ft, JFt, inv_J0, accept_step, d_ok, finite,
                           pred, phit)
    F = jnp.where(accept, Ft, it.F)
    JF = jnp.where(accept, JFt, it.JF)
    n_inner = inn.it + started.astype(inn.it.dtype)
    stalled = started & accept & tiny
    # (not started after k > 0: the restoration's jump back to the start)
    best_x = jnp.where(started | (st.progress.k > 0), st.best.x, x)
    feas = jnp.where(started | (st.progress.k > 0), st.test.feas,
                     feasibility(Ft, x, ctx.A, ctx.b, sz))
    return st._replace(
        iterate=it._replace(x=x, F=F, JF=JF, inv_J0=inv_J0),
        inner=inn._replace(tau_rel=tau_rel, nielsen=nielsen, S=S, use_S=use_S, it=n_inner,
                           stalled=stalled, fresh=accept, n_nonfinite=n_nf),
        test=st.test._replace(feas=feas), best=st.best._replace(x=best_x),
        progress=st.progress._replace(started=jnp.asarray(True)),
        status=jnp.where(nonfinite, int(Status.NON_FINITE), st.status),
        done=st.done | nonfinite)


def _secant(ctx: Context, st: LoopState, pr: Proposal, al: ALData, xt, Ft, JFt, inv_J0,
            accept_step, d_ok, finite, pred, phit):
    """(S, use_S) after the trial step to xt: the secant update of an accepted step
    (not in restoration, whose model is Gauss-Newton), and the NL2SOL choice of model
    for the next step."""
    sz, it, inn, started = ctx.sz, st.iterate, st.inner, st.progress.started
    alt = al._replace(inv_J0=inv_J0)
    w = second_order_weights(Ft, alt, sz.m, sz.ne)
    y = al_gradient(Ft, JFt, alt, sz.m, sz.ne) - al_gradient(it.F, it.JF, alt, sz.m, sz.ne)
    S_new = secant_update(inn.S, xt - it.x, y, (JFt - it.JF).T @ w)
    S = jnp.where(started & accept_step & ~st.resto.active, S_new, inn.S)
    # next step with whichever model (GN or GN+S) predicted this one better
    q = 0.5 * pr.d @ (inn.S @ pr.d)
    pred_gn = jnp.where(inn.use_S, pred + q, pred)
    pred_aug = jnp.where(inn.use_S, pred, pred - q)
    actual = pr.phi - phit
    use_S = jnp.where(d_ok & finite & started & ~st.resto.active,
                      jnp.abs(actual - pred_aug) < jnp.abs(actual - pred_gn), inn.use_S)
    return S, use_S


def al_gradient(F, JF, al: ALData, m: int, ne: int):
    """(n,) gradient of phi (the AL) at F, JF."""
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
