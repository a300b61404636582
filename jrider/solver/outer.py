"""The augmented-Lagrangian method as ONE flat ``lax.while_loop`` (ALGENCAN practice).

Scaled problem: f~ = |r|^2 / J0 with J0 the cost at the (projected) start; h, g as the NLP
scales them. The loop is a small state machine over a named state (LoopState); every
iteration either

* takes one inner step: a projected Levenberg-Marquardt step on the PHR augmented
  Lagrangian (jrider.solver.inner: one residual+Jacobian evaluation, one small QP), or
* when the inner problem is solved to tolerance eps_k (relative stationarity and affine
  complementarity), or its inner iteration cap is hit, or no descent is left: does the
  outer update instead:
    - first-order test of the original problem (stationarity, feasibility,
      complementarity; see SolverOptions) -> CONVERGED;
    - PHR multipliers lam+ = lam + rho h, mu+ = max(0, mu + rho g), clipped to a box;
    - penalty x growth only for the constraints whose violation V = |h| or
      |max(g, -mu/rho)| did not fall by ``violation_decrease`` (and exceeds tolerance),
      capped at penalty_max;
    - inner tolerance eps_{k+1} = max(floor, decrease * eps_k); damping carried over;
    - least-violation bookkeeping, and the feasibility restoration that decides the
      INFEASIBLE verdict (below).

Feasibility restoration (IPOPT practice). When the augmented Lagrangian stalls at a
violation above ``infeasible_violation`` with its penalties capped, that only shows a
stationary point of the augmented Lagrangian: a feasible problem can have one too (the
90-parameter trot reached one at violation 3.6e-2 after a rounding-level change of its
Jacobian, where IPOPT finds feasible points). So the loop then switches to minimising the
violation alone, 1/2 |h|^2 + 1/2 |g+|^2 subject to A a <= b, with the same LM steps (the
objective, the multipliers and the penalties dropped from the step's data), first from
the point where it stalled, and if that fails, from the start. If either reaches a
violation <= infeasible_violation, the augmented Lagrangian goes on from there (from the
start's restored point afresh: multipliers 0, initial penalties) and INFEASIBLE is never
declared in that solve (a point that feasible exists). If both end above it, at
stationary points of the violation (or lowering it by less than 1 % per round), the
verdict is INFEASIBLE: points where no first-order change of a lowers the violation,
IPOPT's "local infeasibility". Why the second try: on one of 16 log-uniform weightings of
the n_p = 8 trot the augmented Lagrangian stalls at violation 2.2e-3 in a region where the
violation itself has a local minimum, while the violation minimised from a = 0 reaches
4e-10, and the solve from there converges (J = 224 229; IPOPT from a = 0: 247 273).

Why flat rather than nested loops: the problem functions are traced once (small graph,
short compile), and under ``vmap`` members do not wait for each other's inner loops
(a batched while_loop runs until all members are done; finished members are frozen by
the ``done`` guard at the end of the body).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.solver.inner import (
    ALData,
    al_gradient,
    gain_ratio,
    nielsen_update,
    phi_value,
    propose,
    secant_update,
    second_order_weights,
    solve_qp,
)
from jrider.solver.nlp import NLP
from jrider.solver.options import SolverOptions
from jrider.solver.polish import kkt_polish
from jrider.solver.result import KKT, Solution, Status

_DEBUG = False


class Sizes(NamedTuple):
    n: int
    m: int
    ne: int
    ni: int
    nl: int


class LoopState(NamedTuple):
    # current iterate (finite, inside the affine limits) and raw values there
    x: jax.Array
    F: jax.Array          # (m+ne+ni,) [r; h; g]
    JF: jax.Array         # (m+ne+ni, n)
    inv_J0: jax.Array     # 1 / cost scale
    # augmented-Lagrangian data
    lam: jax.Array
    mu: jax.Array
    rho_e: jax.Array
    rho_i: jax.Array
    viol_e: jax.Array     # per-constraint violation at the previous outer update
    viol_i: jax.Array
    eps: jax.Array        # inner tolerance
    # inner (LM) data
    tau_rel: jax.Array
    nielsen: jax.Array
    S: jax.Array          # (n, n) secant curvature (hessian="secant"), else unused
    use_S: jax.Array      # NL2SOL switch: the model with S predicted the last step better
    inner_it: jax.Array
    stalled: jax.Array    # last accepted step did not move x, or predicted no decrease
    fresh: jax.Array      # x or the AL data changed since the last proposal
    x_nu: jax.Array       # best (stat, comp) multiplier estimate at the current x
    x_stat: jax.Array
    x_comp: jax.Array
    n_nonfinite: jax.Array
    # last outer test
    nu: jax.Array
    stat: jax.Array
    comp: jax.Array
    feas: jax.Array
    # least-violation iterate (returned on INFEASIBLE)
    best_x: jax.Array
    best_F: jax.Array
    best_nu: jax.Array
    best_lam: jax.Array
    best_mu: jax.Array
    best_feas: jax.Array
    best_stat: jax.Array
    best_comp: jax.Array
    stall: jax.Array      # outer updates without a 1% fall of best_feas
    # counters and verdict
    k: jax.Array
    inner_total: jax.Array
    started: jax.Array    # x0 has been evaluated (the first iteration does that)
    status: jax.Array
    done: jax.Array
    pause: jax.Array      # an outer update just happened: end of a round (see solve_impl)
    # feasibility restoration (module docstring)
    restoring: jax.Array  # the steps minimise the violation alone
    restored: jax.Array   # a restoration reached violation <= infeasible_violation
    rest_feas: jax.Array  # violation at the start of the current restoration round
    rest_phase: jax.Array # 1: from where the AL stalled, 2: from the start
    x_start: jax.Array    # the (projected) start


def sizes(nlp: NLP, p) -> Sizes:
    a = jax.ShapeDtypeStruct((nlp.n_params,), jnp.float64)
    size = lambda fn: 0 if fn is None else int(np.prod(jax.eval_shape(fn, a, p).shape))
    nl = 0 if nlp.linear_A is None else int(np.shape(nlp.linear_A)[0])
    return Sizes(nlp.n_params, size(nlp.residual), size(nlp.equality),
                 size(nlp.inequality), nl)


def project_start(x0, A, b, sz: Sizes, opt: SolverOptions):
    """(x0 with non-finite entries 0, projected onto A a <= b; whether it satisfies them
    to tol_feasibility). The projection is Euclidean (a QP), so that a solver can keep
    the affine limits exactly from the start. A: (nl, n) numpy or None."""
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


def feasibility(F, x, A, b, sz: Sizes):
    """max(|h|, g+, (A x - b)+), 0 without constraints."""
    h, g = F[sz.m:sz.m + sz.ne], F[sz.m + sz.ne:]
    parts = [jnp.abs(h), jnp.maximum(g, 0.0), jnp.zeros(1, x.dtype)]
    if sz.nl:
        parts.append(jnp.maximum(jnp.asarray(A) @ x - b, 0.0))
    return jnp.max(jnp.concatenate(parts))


def _where(c, new, old):
    return jax.tree.map(lambda a, o: jnp.where(c, a, o), new, old)


def _step_data(st: LoopState, b) -> ALData:
    """The data of the inner steps: the augmented Lagrangian's, or in restoration the
    violation alone (no objective, no multipliers, unit penalties: phi = |h|^2/2 +
    |g+|^2/2)."""
    r = st.restoring
    return ALData(jnp.where(r, 0.0, st.lam), jnp.where(r, 0.0, st.mu),
                  jnp.where(r, 1.0, st.rho_e), jnp.where(r, 1.0, st.rho_i),
                  jnp.where(r, 0.0, st.inv_J0), b)


class Carry(NamedTuple):
    """A solve in progress (a pytree, so it jits and vmaps): the loop state and the
    Solution that state gives (updated at the end of every round)."""

    state: LoopState
    solution: Solution


def _machine(nlp: NLP, p, opt: SolverOptions):
    """(start(x0) -> Carry, round_body(Carry) -> Carry): the solver on ``nlp`` at ``p``."""
    sz = sizes(nlp, p)
    dt = jnp.float64
    A = None if sz.nl == 0 else np.asarray(nlp.linear_A, dtype=np.float64)
    b = jnp.zeros((0,), dt) if sz.nl == 0 else jnp.ravel(jnp.asarray(nlp.linear_b(p), dt))
    evaluate = lambda a: nlp.stack_and_jacobian(a, p)

    def _curvature(al):
        """Second-order part of the AL Hessian at PHR multipliers (None: Gauss-Newton)."""
        exact = opt.hessian == "exact"
        if opt.hessian in ("gauss_newton", "secant") or (not exact and sz.ne + sz.ni == 0):
            return None

        def S(x, F):
            r, h, g = F[:sz.m], F[sz.m:sz.m + sz.ne], F[sz.m + sz.ne:]
            w_r = 2.0 * al.inv_J0 * r if exact else jnp.zeros_like(r)
            w = jnp.concatenate([w_r, al.lam + al.rho_e * h,
                                 jnp.maximum(0.0, al.mu + al.rho_i * g)])
            return nlp.hessian(x, p, jax.lax.stop_gradient(w))
        return S

    tol_floor = min(opt.tol_stationarity, opt.tol_complementarity)
    eps0 = opt.inner_tol_init if (sz.ne + sz.ni) else tol_floor

    def start(x0) -> Carry:
        """The carry before the first round: x0 projected onto A a <= b."""
        x0, lin_ok = project_start(x0, A, b, sz, opt)

        nF = sz.m + sz.ne + sz.ni
        z = lambda k: jnp.zeros((k,), dt)
        s = lambda v: jnp.asarray(v, dt)
        i0 = jnp.asarray(0)
        st0 = LoopState(
            x=x0, F=z(nF), JF=jnp.zeros((nF, sz.n), dt), inv_J0=s(1.0),
            lam=z(sz.ne), mu=z(sz.ni), rho_e=jnp.full((sz.ne,), opt.penalty_init, dt),
            rho_i=jnp.full((sz.ni,), opt.penalty_init, dt),
            viol_e=jnp.full((sz.ne,), jnp.inf, dt), viol_i=jnp.full((sz.ni,), jnp.inf, dt),
            eps=s(eps0), tau_rel=s(opt.damping_init), nielsen=s(2.0),
            S=jnp.zeros((sz.n if opt.hessian == "secant" else 0,) * 2, dt),
            use_S=jnp.asarray(False), inner_it=i0,
            stalled=jnp.asarray(False), fresh=jnp.asarray(True), x_nu=z(sz.nl),
            x_stat=s(jnp.inf), x_comp=s(jnp.inf), n_nonfinite=i0,
            nu=z(sz.nl), stat=s(jnp.inf), comp=s(jnp.inf), feas=s(jnp.inf),
            best_x=x0, best_F=z(nF), best_nu=z(sz.nl), best_lam=z(sz.ne), best_mu=z(sz.ni),
            best_feas=s(jnp.inf), best_stat=s(jnp.inf), best_comp=s(jnp.inf), stall=i0,
            k=i0, inner_total=i0, started=jnp.asarray(False),
            status=jnp.where(lin_ok, int(Status.MAX_ITERATIONS), int(Status.INFEASIBLE)),
            done=~lin_ok, pause=jnp.asarray(False), restoring=jnp.asarray(False),
            restored=jnp.asarray(False), rest_feas=s(jnp.inf), rest_phase=i0, x_start=x0)
        return Carry(st0, _solution(st0, sz, A, b, opt))

    def body(st: LoopState) -> LoopState:
        al = _step_data(st, b)
        pr = propose(st.x, st.F, st.JF, st.tau_rel, al, A=A, m=sz.m, ne=sz.ne,
                     qp_max_iter=opt.qp_max_iter, qp_tol=opt.qp_tol,
                     # the secant estimate is the AL's curvature: Gauss-Newton in restoration
                     curvature=((lambda x, F: jnp.where(st.use_S & ~st.restoring, st.S, 0.0))
                                if opt.hessian == "secant" else _curvature(al)),
                     marquardt=opt.damping == "marquardt", kink=opt.kink_margin,
                     ni=sz.ni, kinks_in_qp=opt.inequality_model == "piecewise",
                     ineq_pairs=nlp.inequality_pairs)
        # x is unchanged across rejected steps: keep the best affine-multiplier estimate
        # seen at x (a heavily damped QP gives a poor one), so the test does not drift.
        better = st.fresh | (jnp.maximum(pr.stat, pr.comp) < jnp.maximum(st.x_stat, st.x_comp))
        pr = pr._replace(nu=jnp.where(better, pr.nu, st.x_nu),
                         stat=jnp.where(better, pr.stat, st.x_stat),
                         comp=jnp.where(better, pr.comp, st.x_comp))
        st = st._replace(x_nu=pr.nu, x_stat=pr.stat, x_comp=pr.comp)
        inner_done = st.started & (((pr.stat <= st.eps) & (pr.comp <= st.eps))
                                   | (st.tau_rel >= opt.damping_max)
                                   | (st.inner_it >= opt.max_inner) | st.stalled)
        # branches, not selects of the whole state (JF included) per iteration: a single
        # solve takes one; under vmap they are selects again
        new = jax.lax.cond(
            inner_done,
            lambda: jax.lax.cond(st.restoring,
                                 lambda: _restoration_end(st, sz, A, b, opt, eps0),
                                 lambda: _outer_branch(st, pr, sz, A, b, opt, tol_floor)),
            lambda: _lm_branch(st, pr, al, inner_done))
        if _DEBUG:
            jax.debug.print("k {k} it {i} stat {s:.2e} comp {c:.2e} feas {f:.2e} J {J:.8e} "
                            "tau {t:.1e} restoring {r} phase {ph}",
                            k=new.k, i=new.inner_it, s=pr.stat, c=pr.comp, f=new.feas,
                            J=jnp.sum(new.F[:sz.m] ** 2), t=new.tau_rel, r=new.restoring,
                            ph=new.rest_phase, ordered=True)
        return _where(st.done, st, new)   # finished members stay frozen (vmap)

    def _lm_branch(st, pr, al, inner_done):
        d_ok = jnp.all(jnp.isfinite(pr.d))
        xt = jnp.where(st.started, st.x + jnp.where(d_ok, pr.d, 0.0), st.x)
        # skip the evaluation on outer-update iterations (a select under vmap)
        Ft, JFt = jax.lax.cond(inner_done, lambda: (st.F, st.JF), lambda: evaluate(xt))
        finite = jnp.all(jnp.isfinite(Ft)) & jnp.all(jnp.isfinite(JFt))
        J_start = jnp.sum(Ft[:sz.m] ** 2)
        inv_J0 = jnp.where(st.started, st.inv_J0,
                           1.0 / jnp.where(finite & (J_start > 1e-12), J_start, 1.0))
        phit = phi_value(Ft, al._replace(inv_J0=jnp.where(st.started, al.inv_J0, inv_J0)),
                         sz.m, sz.ne)
        gain, pred = gain_ratio(pr, phit)
        # At the rounding floor the gain ratio is noise: trust the GN model there (this
        # is what polishes stationarity below sqrt(machine eps)), unless phi rose.
        rnd = 1e-13 * (1.0 + jnp.abs(pr.phi))
        floor = d_ok & (pred <= rnd)
        floor_ok = floor & finite & (phit <= pr.phi + 10.0 * rnd)
        accept_step = d_ok & finite & (((pred > 0) & (gain > 1e-4)) | floor_ok)
        accept = jnp.where(st.started, accept_step, True)   # the first evaluation: x0
        # a step trusted at the floor counts as a good one: the damping must not climb on
        # rounding noise (a huge damping also spoils the QP's multiplier estimate)
        gain = jnp.where(floor_ok, 1.0, gain)
        tau_rel, nielsen = nielsen_update(st.tau_rel, st.nielsen, accept_step, gain)
        tau_rel = jnp.where(st.started, tau_rel, st.tau_rel)
        nielsen = jnp.where(st.started, nielsen, st.nielsen)
        tiny = jnp.max(jnp.abs(pr.d)) <= 1e-15 * (1.0 + jnp.max(jnp.abs(st.x)))

        n_nf = jnp.where(accept, 0, st.n_nonfinite + jnp.where(finite, 0, 1))
        # non-finite at x0, or every damped trial step non-finite: stop, keep x finite
        nonfinite = jnp.where(st.started, (tau_rel >= opt.damping_max) & (n_nf > 0), ~finite)
        x = jnp.where(accept, xt, st.x)
        S = st.S
        if opt.hessian == "secant":
            alt = al._replace(inv_J0=inv_J0)
            w = second_order_weights(Ft, alt, sz.m, sz.ne)
            y = al_gradient(Ft, JFt, alt, sz.m, sz.ne) - al_gradient(st.F, st.JF, alt, sz.m, sz.ne)
            S_new = secant_update(st.S, xt - st.x, y, (JFt - st.JF).T @ w)
            S = jnp.where(st.started & accept_step & ~st.restoring, S_new, st.S)
            # NL2SOL: next step with whichever model (GN or GN+S) predicted this one better
            q = 0.5 * pr.d @ (st.S @ pr.d)
            pred_gn = jnp.where(st.use_S, pred + q, pred)
            pred_aug = jnp.where(st.use_S, pred, pred - q)
            actual = pr.phi - phit
            use_S = jnp.where(d_ok & finite & st.started & ~st.restoring,
                              jnp.abs(actual - pred_aug) < jnp.abs(actual - pred_gn), st.use_S)
        else:
            use_S = st.use_S
        return st._replace(S=S, use_S=use_S,
            x=x, F=jnp.where(accept, Ft, st.F), JF=jnp.where(accept, JFt, st.JF),
            inv_J0=inv_J0, tau_rel=tau_rel, nielsen=nielsen,
            inner_it=st.inner_it + st.started.astype(st.inner_it.dtype),
            stalled=st.started & accept & tiny, n_nonfinite=n_nf,
            fresh=accept,
            # (not started after k > 0: the restoration's jump back to the start)
            best_x=jnp.where(st.started | (st.k > 0), st.best_x, x),
            feas=jnp.where(st.started | (st.k > 0), st.feas, feasibility(Ft, x, A, b, sz)),
            started=jnp.asarray(True),
            status=jnp.where(nonfinite, int(Status.NON_FINITE), st.status),
            done=st.done | nonfinite)

    # Rounds: the flat loop runs until its next outer update, then the KKT-Newton
    # acceleration is tried at that point (ALGENCAN practice); an accepted, certified
    # point ends the solve. Under vmap the members meet once a round (a round is at
    # most max_inner + 1 iterations) and the acceleration runs for all of them.
    def round_body(carry: Carry) -> Carry:
        st_in, sol_in = carry
        st = jax.lax.while_loop(lambda s: ~s.done & ~s.pause, body,
                                st_in._replace(pause=jnp.asarray(False)))
        sol = _solution(st, sz, A, b, opt)
        if opt.kkt_newton_steps > 0:
            sol = kkt_polish(nlp, sol, p, opt)
            won = (sol.status == int(Status.CONVERGED)) & (st.status != int(Status.CONVERGED))
            st = st._replace(status=jnp.where(won, int(Status.CONVERGED), st.status),
                             done=st.done | won)
        return _where(st_in.done, carry, Carry(st, sol))

    return start, round_body


def solve_impl(nlp: NLP, x0, p, opt: SolverOptions) -> Solution:
    """The traced solver (see jrider.solver.solve): rounds until done."""
    start, round_body = _machine(nlp, p, opt)
    return jax.lax.while_loop(lambda c: ~c.state.done, round_body, start(x0)).solution


def solve_start(nlp: NLP, x0, p, opt: SolverOptions) -> Carry:
    """A solve that has not run yet (x0 projected): for :func:`solve_rounds`."""
    return _machine(nlp, p, opt)[0](x0)


def solve_rounds(nlp: NLP, carry: Carry, p, opt: SolverOptions, rounds) -> Carry:
    """Run ``carry`` on for at most ``rounds`` more rounds (a round: inner steps up to the
    next outer update, then the KKT-Newton acceleration), fewer if it finishes; a
    finished carry is returned unchanged. ``solve_impl`` = start, then rounds until
    ``carry.state.done``: the same iterates, so a solve can be run in slices (the sweep's
    scheduler refills the slots of finished members between slices)."""
    round_body = _machine(nlp, p, opt)[1]
    k, carry = jax.lax.while_loop(lambda c: (c[0] < rounds) & ~c[1].state.done,
                                  lambda c: (c[0] + 1, round_body(c[1])),
                                  (jnp.asarray(0), carry))
    return carry


def _outer_branch(st: LoopState, pr, sz: Sizes, A, b, opt: SolverOptions, tol_floor):
    """The outer update at st.x (the inner problem is solved, see module docstring)."""
    h = st.F[sz.m:sz.m + sz.ne]
    g = st.F[sz.m + sz.ne:]
    lam_hat = st.lam + st.rho_e * h
    mu_hat = jnp.maximum(0.0, st.mu + st.rho_i * g)
    feas = feasibility(st.F, st.x, A, b, sz)
    comp = jnp.maximum(jnp.max(jnp.abs(jnp.minimum(-g, mu_hat)), initial=0.0), pr.comp)
    # pr.stat is the gradient of L_A = the scaled Lagrangian's at (lam_hat, mu_hat, nu)
    converged = ((feas <= opt.tol_feasibility) & (pr.stat <= opt.tol_stationarity)
                 & (comp <= opt.tol_complementarity))

    V_e = jnp.abs(h)
    V_i = jnp.abs(jnp.maximum(g, -st.mu / st.rho_i))
    grow_e = (V_e > opt.violation_decrease * st.viol_e) & (V_e > opt.tol_feasibility)
    grow_i = (V_i > opt.violation_decrease * st.viol_i) & (V_i > opt.tol_feasibility)
    cap = lambda r: jnp.minimum(r * opt.penalty_growth, opt.penalty_max)
    rho_e = jnp.where(grow_e, cap(st.rho_e), st.rho_e)
    rho_i = jnp.where(grow_i, cap(st.rho_i), st.rho_i)

    better = feas < st.best_feas
    keep = lambda new, old: jnp.where(better, new, old)
    stall = jnp.where(feas < 0.99 * st.best_feas, 0, st.stall + 1)
    capped = (jnp.all(jnp.where(V_e > opt.tol_feasibility, st.rho_e >= opt.penalty_max, True))
              & jnp.all(jnp.where(V_i > opt.tol_feasibility, st.rho_i >= opt.penalty_max, True)))
    # a violation stuck near tolerance is a precision limit, not infeasibility
    stuck = ((jnp.minimum(feas, st.best_feas) > opt.infeasible_violation) & capped
             & (stall >= opt.infeasible_patience) & ~converged)
    # stuck: restore feasibility (the verdict is the restoration's, _restoration_end),
    # unless a restoration has already found a point that is feasible enough
    restore = stuck & ~st.restored & bool(opt.feasibility_restoration)
    infeasible = stuck & ~st.restored & (not opt.feasibility_restoration)

    k = st.k + 1
    status = jnp.where(converged, int(Status.CONVERGED),
                       jnp.where(infeasible, int(Status.INFEASIBLE), int(Status.MAX_ITERATIONS)))
    done = converged | infeasible | (k >= opt.max_outer)
    # On exit report the multipliers that passed the KKT test (PHR-updated, unclipped).
    lam = jnp.where(done, lam_hat, jnp.clip(lam_hat, -opt.multiplier_max, opt.multiplier_max))
    mu = jnp.where(done, mu_hat, jnp.clip(mu_hat, 0.0, opt.multiplier_max))
    return st._replace(
        lam=lam, mu=mu, rho_e=rho_e, rho_i=rho_i, viol_e=V_e, viol_i=V_i,
        eps=jnp.maximum(tol_floor, opt.inner_tol_decrease * st.eps),
        tau_rel=jnp.minimum(st.tau_rel, opt.damping_init), nielsen=jnp.asarray(2.0, st.x.dtype),
        inner_it=jnp.asarray(0), stalled=jnp.asarray(False), n_nonfinite=jnp.asarray(0),
        fresh=jnp.asarray(True),
        nu=pr.nu, stat=pr.stat, comp=comp, feas=feas,
        best_x=keep(st.x, st.best_x), best_F=keep(st.F, st.best_F),
        best_nu=keep(pr.nu, st.best_nu), best_lam=keep(lam_hat, st.best_lam),
        best_mu=keep(mu_hat, st.best_mu), best_feas=jnp.minimum(feas, st.best_feas),
        best_stat=keep(pr.stat, st.best_stat), best_comp=keep(comp, st.best_comp),
        stall=stall, k=k, inner_total=st.inner_total + st.inner_it, status=status,
        done=done, pause=jnp.asarray(True), restoring=restore,
        rest_feas=jnp.where(restore, feas, st.rest_feas),
        rest_phase=jnp.where(restore, 1, st.rest_phase))


def _restoration_end(st: LoopState, sz: Sizes, A, b, opt: SolverOptions, eps0):
    """End of a restoration round (its inner solve is done). Violation <= infeasible_violation:
    back to the augmented Lagrangian (phase 1: with its multipliers and penalties; phase 2:
    afresh). Ended at a stationary point of the violation above it, or lowered it by less
    than 1 %: phase 1 goes on from the start (phase 2), phase 2 gives INFEASIBLE.
    Otherwise another round."""
    dt = st.x.dtype
    feas = feasibility(st.F, st.x, A, b, sz)
    success = feas <= opt.infeasible_violation
    stationary = st.inner_it < opt.max_inner      # stopped by its tests, not by the cap
    fail = ~success & (stationary | (feas > 0.99 * st.rest_feas))
    to_start = fail & (st.rest_phase == 1)
    verdict = fail & (st.rest_phase == 2)
    afresh = success & (st.rest_phase == 2)
    k = st.k + 1
    better = feas < st.best_feas
    keep = lambda new, old: jnp.where(better, new, old)
    status = jnp.where(verdict, int(Status.INFEASIBLE), int(Status.MAX_ITERATIONS))
    fresh = lambda v, like: jnp.where(afresh, jnp.full_like(like, v), like)
    return st._replace(
        # to_start: the next iteration evaluates x_start and takes it (started = False)
        x=jnp.where(to_start, st.x_start, st.x), started=st.started & ~to_start,
        restoring=~success & ~verdict, restored=st.restored | success,
        rest_feas=jnp.where(to_start, jnp.inf, feas),
        rest_phase=jnp.where(to_start, 2, st.rest_phase),
        lam=fresh(0.0, st.lam), mu=fresh(0.0, st.mu),
        rho_e=fresh(opt.penalty_init, st.rho_e), rho_i=fresh(opt.penalty_init, st.rho_i),
        eps=jnp.where(afresh, jnp.asarray(eps0, dt), st.eps),
        S=fresh(0.0, st.S), use_S=st.use_S & ~afresh,
        # the augmented Lagrangian restarts its violation and stall bookkeeping here
        viol_e=jnp.where(success, jnp.inf, st.viol_e),
        viol_i=jnp.where(success, jnp.inf, st.viol_i), stall=jnp.asarray(0),
        tau_rel=jnp.asarray(opt.damping_init, dt), nielsen=jnp.asarray(2.0, dt),
        inner_it=jnp.asarray(0), stalled=jnp.asarray(False), n_nonfinite=jnp.asarray(0),
        fresh=jnp.asarray(True), feas=feas,
        # the least-violation point (its multipliers and KKT measures stay the
        # augmented Lagrangian's: restoration's are those of the violation)
        best_x=keep(st.x, st.best_x), best_F=keep(st.F, st.best_F),
        best_feas=jnp.minimum(feas, st.best_feas),
        k=k, inner_total=st.inner_total + st.inner_it, status=status,
        done=verdict | (k >= opt.max_outer), pause=jnp.asarray(True))


def _solution(st: LoopState, sz: Sizes, A, b, opt: SolverOptions) -> Solution:
    """Assemble the Solution (least-violation point on INFEASIBLE; unscaled multipliers)."""
    use_best = (st.status == int(Status.INFEASIBLE)) & jnp.isfinite(st.best_feas)
    pick = lambda bb, cc: jnp.where(use_best, bb, cc)
    F = pick(st.best_F, st.F)
    x = pick(st.best_x, st.x)
    lam, mu, nu = pick(st.best_lam, st.lam), pick(st.best_mu, st.mu), pick(st.best_nu, st.nu)
    stat, comp = pick(st.best_stat, st.stat), pick(st.best_comp, st.comp)
    J0 = 1.0 / st.inv_J0
    r, g = F[:sz.m], F[sz.m + sz.ne:]
    feas = feasibility(F, x, A, b, sz)
    if sz.nl:
        active_lin = ((b - jnp.asarray(A) @ x) <= opt.active_tol) | (nu > opt.active_tol)
    else:
        active_lin = jnp.zeros((0,), bool)
    active_in = (g >= -opt.active_tol) | (mu > opt.active_tol)
    return Solution(
        params=x, objective=jnp.sum(r * r), residual=r,
        multipliers_eq=J0 * lam, multipliers_ineq=J0 * mu, multipliers_linear=J0 * nu,
        max_violation=feas, kkt=KKT(stat, feas, comp),
        active_ineq=active_in, active_linear=active_lin, cost_scale=J0,
        outer_iterations=st.k, inner_iterations=st.inner_total + st.inner_it,
        status=st.status)
