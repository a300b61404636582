"""The augmented-Lagrangian method as one flat ``lax.while_loop`` (ALGENCAN practice):
``method="augmented_lagrangian"``, and the fallback of ``method="auto"``.

Scaled problem: f~ = |r|^2 / J0 with J0 the cost at the (projected) start; h, g as the NLP
scales them. Every iteration of the loop either

* takes one inner step (:mod:`jrider.solver.inner`): a projected Levenberg-Marquardt step
  on the PHR augmented Lagrangian (one residual and Jacobian evaluation, one small QP), or
* when the inner problem is solved to tolerance eps_k (relative stationarity and affine
  complementarity), or its inner iteration cap is hit, or no descent is left: does the
  outer update instead (:func:`outer_update`):
    - first-order test of the original problem (stationarity, feasibility,
      complementarity; see SolverOptions) -> CONVERGED;
    - PHR multipliers lam+ = lam + rho h, mu+ = max(0, mu + rho g), clipped to a box;
    - penalty growth only for the constraints whose violation V = |h| or
      |max(g, -mu/rho)| did not fall by ``violation_decrease`` (and exceeds tolerance),
      capped at penalty_max;
    - inner tolerance eps_{k+1} = max(floor, decrease * eps_k); damping carried over;
    - least-violation bookkeeping, and the feasibility restoration that decides the
      INFEASIBLE verdict (below).

Feasibility restoration (IPOPT practice). A stall above ``infeasible_violation`` with the
penalties capped only shows a stationary point of the augmented Lagrangian, which a
feasible problem can have too. So the loop then minimises the violation alone,
1/2 |h|^2 + 1/2 |g+|^2 subject to A a <= b, with the same LM steps (the objective, the
multipliers and the penalties dropped from the step's data), first from the point where
it stalled and, if that fails, from the start: a region where the violation has a local
minimum can hold the first try while the violation minimised from the start reaches
zero. If either try reaches a violation <= infeasible_violation, the augmented
Lagrangian goes on from there (from the start's restored point afresh: multipliers 0,
initial penalties) and INFEASIBLE is never declared in that solve. If both end above it,
at stationary points of the violation (or lowering it by less than 1 % per round), the
verdict is INFEASIBLE: points where no first-order change of a lowers the violation,
IPOPT's "local infeasibility" (:func:`restoration_end`).

Rounds. The flat loop runs until its next outer update (a round: at most max_inner + 1
iterations), then the KKT-Newton acceleration (:mod:`jrider.solver.polish`) is tried at
that point; an accepted, certified point ends the solve. The solve is :func:`init`, then
:func:`round_step` while :func:`running`, then :func:`postprocess`; :func:`solve_rounds`
runs it in slices (the sweep's scheduler refills finished members' slots between them).

Why flat rather than nested loops: the problem functions are traced once (small graph,
short compile), and under ``vmap`` members do not wait for each other's inner loops (a
batched while_loop runs until all members are done; finished members are frozen by the
``done`` guard at the end of :func:`step`).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jrider.solver import inner as _inner
from jrider.solver.al_state import (
    Best,
    Carry,
    Context,
    Inner,
    Iterate,
    LoopState,
    Outer,
    Progress,
    Restoration,
    Test,
    context,
)
from jrider.solver.common import feasibility
from jrider.solver.nlp import NLP
from jrider.solver.options import SolverOptions
from jrider.solver.polish import kkt_polish
from jrider.solver.qp import project_start
from jrider.solver.result import KKT, Solution, Status

_DEBUG = False


def _where(c, new, old):
    """new where c, else old, leaf by leaf."""
    return jax.tree.map(lambda a, o: jnp.where(c, a, o), new, old)


def init(ctx: Context, x0) -> Carry:
    """The carry before the first round: x0 (n,) projected onto A a <= b, not evaluated
    yet (the first iteration does that)."""
    sz, opt = ctx.sz, ctx.opt
    x0, lin_ok = project_start(x0, ctx.A, ctx.b, sz, opt)
    dt = jnp.float64
    nF = sz.m + sz.ne + sz.ni
    z = lambda k: jnp.zeros((k,), dt)
    s = lambda v: jnp.asarray(v, dt)
    i0 = jnp.asarray(0)
    st0 = LoopState(
        iterate=Iterate(x=x0, F=z(nF), JF=jnp.zeros((nF, sz.n), dt), inv_J0=s(1.0)),
        outer=Outer(lam=z(sz.ne), mu=z(sz.ni), rho_e=jnp.full((sz.ne,), opt.penalty_init, dt),
                    rho_i=jnp.full((sz.ni,), opt.penalty_init, dt),
                    viol_e=jnp.full((sz.ne,), jnp.inf, dt),
                    viol_i=jnp.full((sz.ni,), jnp.inf, dt), eps=s(ctx.eps0)),
        inner=Inner(tau_rel=s(opt.damping_init), nielsen=s(2.0),
                    S=jnp.zeros((sz.n if opt.hessian == "secant" else 0,) * 2, dt),
                    use_S=jnp.asarray(False), it=i0, stalled=jnp.asarray(False),
                    fresh=jnp.asarray(True), x_nu=z(sz.nl), x_stat=s(jnp.inf),
                    x_comp=s(jnp.inf), n_nonfinite=i0),
        test=Test(nu=z(sz.nl), stat=s(jnp.inf), comp=s(jnp.inf), feas=s(jnp.inf)),
        best=Best(x=x0, F=z(nF), nu=z(sz.nl), lam=z(sz.ne), mu=z(sz.ni), feas=s(jnp.inf),
                  stat=s(jnp.inf), comp=s(jnp.inf), stall=i0),
        progress=Progress(k=i0, inner_total=i0, started=jnp.asarray(False)),
        status=jnp.where(lin_ok, int(Status.MAX_ITERATIONS), int(Status.INFEASIBLE)),
        done=~lin_ok, pause=jnp.asarray(False),
        resto=Restoration(active=jnp.asarray(False), restored=jnp.asarray(False),
                          feas=s(jnp.inf), phase=i0, x_start=x0))
    return Carry(st0, solution(ctx, st0))


def step(ctx: Context, st: LoopState) -> LoopState:
    """One iteration of the flat loop: an inner step, or (the inner problem solved) the
    outer update or the end of a restoration round. A finished solve stays as it is."""
    al = _inner.step_data(st, ctx.b)
    pr = _inner.proposal(ctx, st, al)
    st = st._replace(inner=st.inner._replace(x_nu=pr.nu, x_stat=pr.stat, x_comp=pr.comp))
    inner_done = _inner.solved(ctx, st, pr)
    # branches, not selects of the whole state (JF included) per iteration: a single
    # solve takes one; under vmap they are selects again
    new = jax.lax.cond(
        inner_done,
        lambda: jax.lax.cond(st.resto.active, lambda: restoration_end(ctx, st),
                             lambda: outer_update(ctx, st, pr)),
        lambda: _inner.lm_step(ctx, st, pr, al, inner_done))
    if _DEBUG:
        jax.debug.print("k {k} it {i} stat {s:.2e} comp {c:.2e} feas {f:.2e} J {J:.8e} "
                        "tau {t:.1e} restoring {r} phase {ph}",
                        k=new.progress.k, i=new.inner.it, s=pr.stat, c=pr.comp,
                        f=new.test.feas, J=jnp.sum(new.iterate.F[:ctx.sz.m] ** 2),
                        t=new.inner.tau_rel, r=new.resto.active, ph=new.resto.phase,
                        ordered=True)
    return _where(st.done, st, new)   # finished members stay frozen (vmap)


def _penalties(ctx: Context, st: LoopState, h, g):
    """(V_e, V_i, rho_e, rho_i): the violations and the penalties grown where the
    violation did not fall by ``violation_decrease``."""
    opt, o = ctx.opt, st.outer
    V_e = jnp.abs(h)
    V_i = jnp.abs(jnp.maximum(g, -o.mu / o.rho_i))
    grow_e = (V_e > opt.violation_decrease * o.viol_e) & (V_e > opt.tol_feasibility)
    grow_i = (V_i > opt.violation_decrease * o.viol_i) & (V_i > opt.tol_feasibility)
    cap = lambda r: jnp.minimum(r * opt.penalty_growth, opt.penalty_max)
    rho_e = jnp.where(grow_e, cap(o.rho_e), o.rho_e)
    rho_i = jnp.where(grow_i, cap(o.rho_i), o.rho_i)
    return V_e, V_i, rho_e, rho_i


def outer_update(ctx: Context, st: LoopState, pr) -> LoopState:
    """The outer update at x, the inner problem solved (module docstring); pr: the
    inner step's :class:`jrider.solver.lm.Proposal` there."""
    opt, sz, it, o, bs = ctx.opt, ctx.sz, st.iterate, st.outer, st.best
    h = it.F[sz.m:sz.m + sz.ne]
    g = it.F[sz.m + sz.ne:]
    lam_hat = o.lam + o.rho_e * h
    mu_hat = jnp.maximum(0.0, o.mu + o.rho_i * g)
    feas = feasibility(it.F, it.x, ctx.A, ctx.b, sz)
    comp = jnp.maximum(jnp.max(jnp.abs(jnp.minimum(-g, mu_hat)), initial=0.0), pr.comp)
    # pr.stat is the gradient of L_A = the scaled Lagrangian's at (lam_hat, mu_hat, nu)
    converged = ((feas <= opt.tol_feasibility) & (pr.stat <= opt.tol_stationarity)
                 & (comp <= opt.tol_complementarity))
    V_e, V_i, rho_e, rho_i = _penalties(ctx, st, h, g)

    better = feas < bs.feas
    keep = lambda new, old: jnp.where(better, new, old)
    stall = jnp.where(feas < 0.99 * bs.feas, 0, bs.stall + 1)
    capped = (jnp.all(jnp.where(V_e > opt.tol_feasibility, o.rho_e >= opt.penalty_max, True))
              & jnp.all(jnp.where(V_i > opt.tol_feasibility, o.rho_i >= opt.penalty_max, True)))
    # a violation stuck near tolerance is a precision limit, not infeasibility
    stuck = ((jnp.minimum(feas, bs.feas) > opt.infeasible_violation) & capped
             & (stall >= opt.infeasible_patience) & ~converged)
    # stuck: restore feasibility (the verdict is the restoration's), unless a restoration
    # has already found a point that is feasible enough
    restore = stuck & ~st.resto.restored & bool(opt.feasibility_restoration)
    infeasible = stuck & ~st.resto.restored & (not opt.feasibility_restoration)

    k = st.progress.k + 1
    status = jnp.where(converged, int(Status.CONVERGED),
                       jnp.where(infeasible, int(Status.INFEASIBLE), int(Status.MAX_ITERATIONS)))
    done = converged | infeasible | (k >= opt.max_outer)
    # on exit, the multipliers that passed the KKT test (PHR-updated, unclipped)
    lam = jnp.where(done, lam_hat, jnp.clip(lam_hat, -opt.multiplier_max, opt.multiplier_max))
    mu = jnp.where(done, mu_hat, jnp.clip(mu_hat, 0.0, opt.multiplier_max))
    return st._replace(
        outer=Outer(lam=lam, mu=mu, rho_e=rho_e, rho_i=rho_i, viol_e=V_e, viol_i=V_i,
                    eps=jnp.maximum(ctx.tol_floor, opt.inner_tol_decrease * o.eps)),
        inner=st.inner._replace(
            tau_rel=jnp.minimum(st.inner.tau_rel, opt.damping_init),
            nielsen=jnp.asarray(2.0, it.x.dtype), it=jnp.asarray(0),
            stalled=jnp.asarray(False), n_nonfinite=jnp.asarray(0), fresh=jnp.asarray(True)),
        test=Test(nu=pr.nu, stat=pr.stat, comp=comp, feas=feas),
        best=Best(x=keep(it.x, bs.x), F=keep(it.F, bs.F), nu=keep(pr.nu, bs.nu),
                  lam=keep(lam_hat, bs.lam), mu=keep(mu_hat, bs.mu),
                  feas=jnp.minimum(feas, bs.feas), stat=keep(pr.stat, bs.stat),
                  comp=keep(comp, bs.comp), stall=stall),
        progress=st.progress._replace(k=k, inner_total=st.progress.inner_total + st.inner.it),
        status=status, done=done, pause=jnp.asarray(True),
        resto=st.resto._replace(active=restore, feas=jnp.where(restore, feas, st.resto.feas),
                                phase=jnp.where(restore, 1, st.resto.phase)))


def restoration_end(ctx: Context, st: LoopState) -> LoopState:
    """The end of a restoration round (its inner solve is done). Violation <=
    infeasible_violation: back to the augmented Lagrangian (phase 1: with its multipliers
    and penalties; phase 2: afresh). Ended at a stationary point of the violation above
    it, or lowered it by less than 1 %: phase 1 goes on from the start (phase 2), phase 2
    gives INFEASIBLE. Otherwise another round."""
    opt, it, o, rs = ctx.opt, st.iterate, st.outer, st.resto
    dt = it.x.dtype
    feas = feasibility(it.F, it.x, ctx.A, ctx.b, ctx.sz)
    success = feas <= opt.infeasible_violation
    stationary = st.inner.it < opt.max_inner      # stopped by its tests, not by the cap
    fail = ~success & (stationary | (feas > 0.99 * rs.feas))
    to_start = fail & (rs.phase == 1)
    verdict = fail & (rs.phase == 2)
    afresh = success & (rs.phase == 2)
    k = st.progress.k + 1
    better = feas < st.best.feas
    keep = lambda new, old: jnp.where(better, new, old)
    status = jnp.where(verdict, int(Status.INFEASIBLE), int(Status.MAX_ITERATIONS))
    fresh = lambda v, like: jnp.where(afresh, jnp.full_like(like, v), like)
    # to_start: the next iteration evaluates x_start and takes it (started = False)
    x = jnp.where(to_start, rs.x_start, it.x)
    started = st.progress.started & ~to_start
    resto = Restoration(active=~success & ~verdict, restored=rs.restored | success,
                        feas=jnp.where(to_start, jnp.inf, feas),
                        phase=jnp.where(to_start, 2, rs.phase), x_start=rs.x_start)
    lam, mu = fresh(0.0, o.lam), fresh(0.0, o.mu)
    rho_e, rho_i = fresh(opt.penalty_init, o.rho_e), fresh(opt.penalty_init, o.rho_i)
    eps = jnp.where(afresh, jnp.asarray(ctx.eps0, dt), o.eps)
    S, use_S = fresh(0.0, st.inner.S), st.inner.use_S & ~afresh
    # the augmented Lagrangian restarts its violation and stall bookkeeping here
    viol_e = jnp.where(success, jnp.inf, o.viol_e)
    viol_i = jnp.where(success, jnp.inf, o.viol_i)
    # the least-violation point (its multipliers and KKT measures stay the augmented
    # Lagrangian's: the restoration's are those of the violation)
    best = st.best._replace(x=keep(it.x, st.best.x), F=keep(it.F, st.best.F),
                            feas=jnp.minimum(feas, st.best.feas), stall=jnp.asarray(0))
    return st._replace(
        iterate=it._replace(x=x),
        outer=Outer(lam=lam, mu=mu, rho_e=rho_e, rho_i=rho_i, viol_e=viol_e, viol_i=viol_i,
                    eps=eps),
        inner=st.inner._replace(
            tau_rel=jnp.asarray(opt.damping_init, dt), nielsen=jnp.asarray(2.0, dt), S=S,
            use_S=use_S, it=jnp.asarray(0), stalled=jnp.asarray(False),
            fresh=jnp.asarray(True), n_nonfinite=jnp.asarray(0)),
        test=st.test._replace(feas=feas), best=best,
        progress=Progress(k=k, inner_total=st.progress.inner_total + st.inner.it,
                          started=started),
        status=status, done=verdict | (k >= opt.max_outer), pause=jnp.asarray(True),
        resto=resto)


def solution(ctx: Context, st: LoopState) -> Solution:
    """The Solution of a loop state: the least-violation point on INFEASIBLE; unscaled
    multipliers."""
    sz, opt, it = ctx.sz, ctx.opt, st.iterate
    use_best = (st.status == int(Status.INFEASIBLE)) & jnp.isfinite(st.best.feas)
    pick = lambda bb, cc: jnp.where(use_best, bb, cc)
    F = pick(st.best.F, it.F)
    x = pick(st.best.x, it.x)
    lam, mu = pick(st.best.lam, st.outer.lam), pick(st.best.mu, st.outer.mu)
    nu = pick(st.best.nu, st.test.nu)
    stat, comp = pick(st.best.stat, st.test.stat), pick(st.best.comp, st.test.comp)
    J0 = 1.0 / it.inv_J0
    r, g = F[:sz.m], F[sz.m + sz.ne:]
    feas = feasibility(F, x, ctx.A, ctx.b, sz)
    if sz.nl:
        active_lin = ((ctx.b - jnp.asarray(ctx.A) @ x) <= opt.active_tol) | (nu > opt.active_tol)
    else:
        active_lin = jnp.zeros((0,), bool)
    active_in = (g >= -opt.active_tol) | (mu > opt.active_tol)
    return Solution(
        params=x, objective=jnp.sum(r * r), residual=r,
        multipliers_eq=J0 * lam, multipliers_ineq=J0 * mu, multipliers_linear=J0 * nu,
        max_violation=feas, kkt=KKT(stat, feas, comp),
        active_ineq=active_in, active_linear=active_lin, cost_scale=J0,
        outer_iterations=st.progress.k,
        inner_iterations=st.progress.inner_total + st.inner.it, status=st.status)


def round_step(ctx: Context, carry: Carry) -> Carry:
    """One round: the flat loop up to its next outer update, then the KKT-Newton
    acceleration at that point (ALGENCAN practice). Under vmap the members meet once a
    round and the acceleration runs for all of them. A finished carry is unchanged."""
    st_in, sol_in = carry
    st = jax.lax.while_loop(lambda s: ~s.done & ~s.pause, lambda s: step(ctx, s),
                            st_in._replace(pause=jnp.asarray(False)))
    sol = solution(ctx, st)
    if ctx.opt.kkt_newton_steps > 0:
        sol = kkt_polish(ctx.nlp, sol, ctx.p, ctx.opt)
        won = (sol.status == int(Status.CONVERGED)) & (st.status != int(Status.CONVERGED))
        st = st._replace(status=jnp.where(won, int(Status.CONVERGED), st.status),
                         done=st.done | won)
    return _where(st_in.done, carry, Carry(st, sol))


def running(carry: Carry):
    """Whether the solve goes on: not done."""
    return ~carry.state.done


def postprocess(carry: Carry) -> Solution:
    """The Solution of a finished carry (assembled at the end of every round)."""
    return carry.solution


def solve_impl(nlp: NLP, x0, p, opt: SolverOptions) -> Solution:
    """The traced solver (see jrider.solver.solve): rounds until done."""
    ctx = context(nlp, p, opt)
    return postprocess(jax.lax.while_loop(running, lambda c: round_step(ctx, c), init(ctx, x0)))


def solve_start(nlp: NLP, x0, p, opt: SolverOptions) -> Carry:
    """A solve that has not run yet (x0 projected): for :func:`solve_rounds`."""
    return init(context(nlp, p, opt), x0)


class _Rounds(NamedTuple):
    k: jax.Array
    carry: Carry


def solve_rounds(nlp: NLP, carry: Carry, p, opt: SolverOptions, rounds) -> Carry:
    """Run ``carry`` on for at most ``rounds`` more rounds (a round: inner steps up to the
    next outer update, then the KKT-Newton acceleration), fewer if it finishes; a
    finished carry is returned unchanged. ``solve_impl`` = start, then rounds until
    ``carry.state.done``: the same iterates, so a solve can be run in slices."""
    ctx = context(nlp, p, opt)
    out = jax.lax.while_loop(lambda c: (c.k < rounds) & running(c.carry),
                             lambda c: _Rounds(c.k + 1, round_step(ctx, c.carry)),
                             _Rounds(jnp.asarray(0), carry))
    return out.carry
