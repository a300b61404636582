"""A primal-dual interior-point method (IPOPT's algorithm, simplified) as one flat
``lax.while_loop``: ``method="interior"``, and the first method of ``method="auto"``.

Scaled problem: f~ = 2 |r|^2 / J0 (J0 the cost at the projected start; the Solution's
cost_scale is J0 / 2), h = 0, and every inequality, nonlinear and affine, stacked as
c(x) = [g(x); A x - b] <= 0 with slacks s > 0, c + s = 0. The factor 2 is a choice
between local optima: the barrier's weight against the objective decides which one the
central path leads to, and c = 2 in f~ = c |r|^2 / J0 gave the lowest optima on
log-uniform weightings of the trot (the dependence on c is not monotone).

Newton step. For a barrier parameter mu the loop takes Newton steps on the perturbed KKT
conditions

    grad f~ + Jhᵀ y + Jcᵀ z = 0,    h = 0,    c + s = 0,    s z = mu

with the exact Hessian W of the Lagrangian (Gauss-Newton part plus the second order of
[r; h; g] weighted by [2 r / J0; y; z_g], :meth:`jrider.solver.nlp.NLP.derivatives`). s and
z are eliminated (Sigma = z / s), leaving (W + Jcᵀ Sigma Jc + delta I) dx + Jhᵀ dy = rhs,
Jh dx = -h, solved by a Cholesky and a Schur complement on the equalities. Near the end
the active rows' Sigma (~ z^2 / mu) would swamp W in K's float64 entries: the steps would
stop solving the Newton equations while x no longer moves (a stall short of the
optimum), and the inertia test would see curvature that is not there. K keeps at most
1e4 of each row's Sigma; the excess E of the largest rows enters through the SVD of
those rows scaled by sqrt(E), in whose basis it is diagonal (:class:`Stiff`,
:func:`_reduced`): the whole matrix is assembled, tested and factored in that basis
without the rounding. delta is
IPOPT's inertia correction (0 if K + rho JhᵀJh factors; otherwise grown x8 from
delta_last / 3 until it does). The inertia test is on the null space of the equalities,
as IPOPT's is: asking K itself to be positive definite adds corrections that the
equalities make unnecessary, and the solve diverges. The inequality multipliers z move
with the primal step length (min(alpha, alpha_z)), not by a separate full dual step:
they weight the constraint Hessians, and after tiny first steps a full dual step makes
them jump, the Hessian indefinite and the inertia correction huge.

Line search: IPOPT's filter line search on (theta, phi) = (|h|_1 + |c + s|_1,
f~ - mu sum(log s)). A trial is accepted if it lowers one of them enough and no earlier
iterate in the filter dominates it, or, near feasibility along a descent direction, if
it satisfies Armijo on phi. A rejected full step first gets IPOPT's second-order
correction. The fraction to the boundary keeps max(0.01, mu) of each s and z. mu falls
by IPOPT's monotone rule (x0.2, or to mu^1.5) whenever the barrier problem's error is
below 10 mu, and each fall empties the filter.

Termination: the scaled first-order residuals pass the augmented Lagrangian's strict
tests (stationarity, feasibility, |min(-c, z)| <= tol_complementarity), which is why mu
goes down to 1e-6 of the tolerances. Once mu can fall no further (:func:`_can_lower`:
the barrier problem's error stays above 10 mu, or mu is at its floor), complementarity
may pass instead as IPOPT's products, max((-c)+ z) <= tol_complementarity. A weakly
active constraint, whose value and multiplier both vanish at the solution (a limit
touched where the hull's coefficients of two pieces meet), keeps s and z both about
sqrt(mu), above the tolerance of the first form unless mu falls below its square; where
stationarity stalls near its tolerance, mu stops falling first. Where mu keeps falling
the first form decides, and the solution is that much more exact. The tests are made
with the iterate's multipliers and, at a feasible point where those fail, with
least-squares multipliers of the active set it points to (z > s, :func:`_certify`;
tested with |min(-c, z)|, which also asks them to be >= 0): near the end the barrier
system is too ill-conditioned (Sigma ~ z^2 / mu) for its own multipliers to meet the
stationarity test while x no longer moves.

Feasibility restoration (IPOPT's phase, in the augmented Lagrangian's form;
:func:`_restoration_step`). When the line search finds no acceptable step, the iterate
enters the filter and the loop minimises the violation alone, v = |h|^2/2 + |g+|^2/2, by
projected Levenberg-Marquardt steps (:mod:`jrider.solver.lm`, the affine limits kept by
their QP). It returns to the barrier problem, with slacks s = max(-c, mu/100), z = mu/s
and y = 0, once the violation |h|_1 + |c+|_1 is below 1/100 of theta where the phase
began and (that violation, the barrier objective) is acceptable to the filter. (IPOPT's
0.9 returns to a point only just acceptable, whose steps the fraction to the boundary cuts
short again; 1/1000 leaves the restored slacks too close to their bounds. Both tests are
on the violation itself: theta at the returned slacks counts mu/100 for every constraint
within mu/100 of active, a floor that a point with several active constraints never gets
under, nor, once it lies above the filter's entry for the failed iterate, out of the
filter's shadow.) Stopped above
``infeasible_violation`` at a stationary point of v, or not returned after _RESTO_CRAWL
steps (a crawl), the phase tries once more from the start; a second stationary stop is
the INFEASIBLE verdict at the lesser violation of the two (local infeasibility, as
IPOPT's). A stop between the tolerance and infeasible_violation is STALLED, not a
verdict. A try whose v falls by less than _RESTO_PROGRESS (0.1 %) of itself over
_RESTO_WINDOW (20) steps stops as at a stationary point: near a local minimum of v that
is flat or degenerate (the curvature of [h; g+] nearly singular, kinks of g+ switching)
Newton's method converges only linearly, by ~1e-8 of v per step, and a verdict would
otherwise take hundreds of steps; at that rate v cannot fall much in any number of
steps the loop has left.

The barrier steps of an infeasible problem crawl as well: the linearised constraints
are inconsistent with s > 0, and the fraction to the boundary cuts every step to ~1e-3.
IPOPT enters its restoration phase only when the line search fails; here, as soon as an
iterate that violates the constraints by more than ``infeasible_violation`` has lowered
theta by less than _SLOW_FALL (10 %) over _SLOW_WINDOW (10) iterations at one mu, the
iteration enters the restoration phase as if the line search had failed (its verdict,
or its return to the barrier problem, then comes in tens of steps rather than
hundreds).

Undecided ends. A loop that stops STALLED or at MAX_ITERATIONS within _POLISH_FROM of
feasible ends with the KKT-Newton polish (:mod:`jrider.solver.polish`) on the active set
of the least-squares certificate at its last point. In particular a line search that
fails at a feasible point, where fresh barrier multipliers would only repeat the
failure, stops the loop (STALLED) for the polish instead of cycling between barrier and
restoration steps. Traced callers (jrider.sweep, solve under jit or vmap) keep the polish
in their program (a lax.cond); the untraced solve runs the loop without it
(``interior_point(..., polish=False)``) and compiles and runs :func:`polish_end` only
where :func:`needs_polish`, with bit-identical results: the polish's compile is paid only
by the solves that need it. ``method="auto"`` calls the augmented Lagrangian only where
this method gives no verdict (neither CONVERGED nor INFEASIBLE).

The loop is :func:`init`, then :func:`step` while :func:`running`, then
:func:`postprocess`, over an :class:`IPState` and a :class:`Context`. Set ``_DEBUG =
True`` before the solve to print every iteration.
"""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.solver.common import Sizes, feasibility, max_step, sizes
from jrider.solver.lm import ALData, Proposal, gain_ratio, nielsen_update, phi_value, propose, second_order_weights
from jrider.solver.nlp import NLP
from jrider.solver.nnls import nnls
from jrider.solver.options import SolverOptions
from jrider.solver.polish import kkt_polish
from jrider.solver.qp import project_start
from jrider.solver.result import KKT, Solution, Status

_DEBUG = False
_FILTER = 64      # filter entries kept
_MU0 = 0.1        # first barrier parameter (IPOPT's)
_SLOW_WINDOW = 10  # barrier iterations over which an infeasible iterate's theta must fall
_SLOW_FALL = 0.1  # by this fraction, or the restoration phase begins
_PUSH = 1e-2      # slacks start at least this far inside, relative (IPOPT's bound_push)
_RESTORED = 1e-2  # the restoration returns once the violation is below this times its start
_RESTO_CRAWL = 100  # steps of a first restoration try before it starts again from the start
_RESTO_GN = 20    # Gauss-Newton steps of the second restoration try before exact curvature
_RESTO_WINDOW = 20  # a restoration try that lowers v by less than _RESTO_PROGRESS of itself
_RESTO_PROGRESS = 1e-3  # over _RESTO_WINDOW steps stops as at a stationary point
_POLISH_FROM = 1e-4  # an undecided end this close to feasible is polished (kkt_polish)
_OBJECTIVE_SCALE = 2.0  # f~ = 2 |r|^2 / J0: the barrier's weight against the objective
_KAPPA_SIGMA = 1e10  # z stays within [1/kappa, kappa] of mu / s (IPOPT's kappa_sigma)
_CANDIDATE = 1e-2  # the polish's active set is chosen among the rows with z >= this * s
_RESTORED_Z_MAX = 1e3  # z = mu / s on the restoration's return, at most this
_SIGMA_SPLIT = 1e4  # Sigma = z / s beyond this enters in the stiff rows' SVD basis (_stiff_rows)


# ----------------------------------------------------------------- the problem ---

@dataclasses.dataclass(frozen=True, eq=False)
class Context:
    """The problem as the interior point's functions see it, fixed for one solve."""

    nlp: NLP
    p: Any                    # the NLP's parameter pytree
    opt: SolverOptions
    sz: Sizes
    A_np: np.ndarray | None   # (nl, n) static affine limits A a <= b, None if nl = 0
    A: jax.Array              # (nl, n), the same
    b: jax.Array              # (nl,)
    no_al: ALData             # the restoration's step data: the violation alone

    @property
    def nc(self) -> int:
        """Inequalities in c = [g; A x - b]."""
        return self.sz.ni + self.sz.nl

    @property
    def mu_min(self) -> float:
        return 1e-6 * min(self.opt.tol_complementarity, self.opt.tol_feasibility)

    def stack(self, a):
        """[r; h; g] (m+ne+ni,) at a."""
        return self.nlp.stack(a, self.p)

    def stack_rare(self, a):
        """[r; h; g] for evaluations outside the iteration's main path: each call site
        compiles on its own, and the compact form compiles in a fraction of the time."""
        return self.nlp.stack_compact(a, self.p)


def context(nlp: NLP, p, opt: SolverOptions) -> Context:
    """The interior point's :class:`Context` for ``nlp`` at params p."""
    dt = jnp.float64
    sz = sizes(nlp, p)
    A_np = None if sz.nl == 0 else np.asarray(nlp.linear_A, np.float64)
    A = jnp.zeros((0, sz.n), dt) if sz.nl == 0 else jnp.asarray(A_np)
    b = jnp.zeros((0,), dt) if sz.nl == 0 else jnp.ravel(jnp.asarray(nlp.linear_b(p), dt))
    no_al = ALData(jnp.zeros((sz.ne,), dt), jnp.zeros((sz.ni,), dt), jnp.ones((sz.ne,), dt),
                   jnp.ones((sz.ni,), dt), jnp.asarray(0.0, dt), b)
    return Context(nlp=nlp, p=p, opt=opt, sz=sz, A_np=A_np, A=A, b=b, no_al=no_al)


# ------------------------------------------------------------------- the state ---

class Iterate(NamedTuple):
    """The primal-dual point (multipliers of the scaled problem)."""

    x: jax.Array        # (n,)
    s: jax.Array        # (nc,) slacks of c(x) + s = 0, > 0
    y: jax.Array        # (ne,) equality multipliers
    z: jax.Array        # (nc,) inequality multipliers, > 0


class Barrier(NamedTuple):
    """The barrier problem and its filter line search."""

    mu: jax.Array       # barrier parameter
    filt: jax.Array     # (_FILTER, 2) filter entries (theta, barrier objective); +inf: empty
    filt_k: jax.Array   # next filter slot (a ring: the oldest entry goes first)
    theta_lim: jax.Array  # (2,) (theta_min, theta_max) of the filter, from theta at the start
    delta: jax.Array    # last inertia correction (0 if none was needed)
    theta_mark: jax.Array  # theta at the last multiple of _SLOW_WINDOW iterations at this
                           # mu and since the last restoration (+inf: none)


class Restoration(NamedTuple):
    """The feasibility restoration phase and its verdict."""

    active: jax.Array   # the loop is in the feasibility restoration phase
    theta_start: jax.Array  # theta where the phase began
    tau: jax.Array      # relative LM damping (-1: initial)
    attempt: jax.Array  # 0: from where the line search failed; 1: from the start
    it0: jax.Array      # iteration at which the current attempt began
    x_start: jax.Array  # (n,) the projected start
    v_mark: jax.Array   # v at the attempt's last multiple of _RESTO_WINDOW steps (+inf: none)
    best_x: jax.Array   # (n,) least-violation point of the restorations
    best_feas: jax.Array
    infeasible: jax.Array  # both attempts stopped at stationary points of the violation


class Bookkeeping(NamedTuple):
    """Scale, counters, flags and the strict tests' residuals."""

    inv_J0: jax.Array   # _OBJECTIVE_SCALE / J0
    it: jax.Array       # Newton and restoration iterations
    n_mu: jax.Array     # barrier decreases
    converged: jax.Array
    failed: jax.Array   # the loop stops undecided (or INFEASIBLE, NON_FINITE)
    finite: jax.Array   # the values at x are finite
    # first-order residuals at x (the strict tests), for the Solution
    stat: jax.Array
    feas: jax.Array
    comp: jax.Array


class IPState(NamedTuple):
    """The interior point's loop state."""

    iterate: Iterate
    barrier: Barrier
    resto: Restoration
    book: Bookkeeping


class LoopEnd(NamedTuple):
    """What the end-of-loop polish reads of the loop's last state."""

    iterate: Iterate
    inv_J0: jax.Array


class Residuals(NamedTuple):
    """The scaled problem's values and first-order residuals at an iterate."""

    r: jax.Array        # (m,)
    h: jax.Array        # (ne,)
    c: jax.Array        # (nc,) [g; A x - b]
    Jr: jax.Array       # (m, n)
    Jh: jax.Array       # (ne, n)
    Jc: jax.Array       # (nc, n)
    grad_f: jax.Array   # (n,) gradient of f~
    r_d: jax.Array      # (n,) gradient of the Lagrangian
    stat: jax.Array     # the strict tests
    feas: jax.Array
    comp: jax.Array     # max |min(-c, z)|
    comp_product: jax.Array   # max (-c)+ z, IPOPT's measure


# ------------------------------------------------------------------ measures ---

def _split(ctx: Context, F, x):
    """(r, h, c = [g; A x - b]) of F = [r; h; g] at x."""
    m, ne = ctx.sz.m, ctx.sz.ne
    r, h, g = F[:m], F[m:m + ne], F[m + ne:]
    c = jnp.concatenate([g, ctx.A @ x - ctx.b])
    return r, h, c


def _measures(ctx: Context, F, x, s, mu, inv_J0):
    """(theta, barrier objective): the filter's two measures at (x, s)."""
    r, h, c = _split(ctx, F, x)
    theta = jnp.sum(jnp.abs(h)) + jnp.sum(jnp.abs(c + s))
    return theta, inv_J0 * jnp.sum(r * r) - mu * jnp.sum(jnp.log(s))


def _dominated(filt, th, ph):
    """Whether an earlier iterate in the filter (K, 2) dominates (theta, phi)."""
    return jnp.any((th >= filt[:, 0]) & (ph >= filt[:, 1]))


def _dual_tests(grad_f, r_d, c, z):
    """(stationarity, complementarity) of the strict tests, for the multipliers z that
    give the Lagrangian's gradient r_d."""
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(grad_f), initial=0.0))
    stat = jnp.max(jnp.abs(r_d), initial=0.0) / scale
    return stat, jnp.max(jnp.abs(jnp.minimum(-c, z)), initial=0.0)


def _residuals(ctx: Context, F, JF, x, s, y, z, inv_J0) -> Residuals:
    """The :class:`Residuals` at (x, s, y, z), F and JF evaluated at x."""
    m, ne = ctx.sz.m, ctx.sz.ne
    r, h, c = _split(ctx, F, x)
    Jr, Jh = JF[:m], JF[m:m + ne]
    Jc = jnp.concatenate([JF[m + ne:], ctx.A])
    grad_f = 2.0 * inv_J0 * (Jr.T @ r)
    r_d = grad_f + Jh.T @ y + Jc.T @ z
    stat, comp = _dual_tests(grad_f, r_d, c, z)
    comp_product = jnp.max(jnp.maximum(-c, 0.0) * z, initial=0.0)
    feas = feasibility(F, x, ctx.A, ctx.b, ctx.sz)
    return Residuals(r=r, h=h, c=c, Jr=Jr, Jh=Jh, Jc=Jc, grad_f=grad_f, r_d=r_d, stat=stat,
                     feas=feas, comp=comp, comp_product=comp_product)


def _barrier_error(stat, h, c, s, z, mu):
    """The barrier problem's optimality error: max of stationarity, primal residuals
    and |s z - mu|."""
    prim = jnp.maximum(jnp.max(jnp.abs(h), initial=0.0),
                       jnp.max(jnp.abs(c + s), initial=0.0))
    return jnp.maximum(jnp.maximum(stat, prim), jnp.max(jnp.abs(s * z - mu), initial=0.0))


class Certificate(NamedTuple):
    """The strict tests with least-squares multipliers (:func:`_certify`)."""

    passed: jax.Array   # the strict tests hold with these multipliers
    y: jax.Array        # (ne,)
    z: jax.Array        # (nc,)
    stat: jax.Array
    comp: jax.Array


def _certify(ctx: Context, res: Residuals, s, z) -> Certificate:
    """The strict tests with least-squares multipliers on the active set the iterate
    points to (z > s; the min(nc, n) with the largest z / s), the others zero. Near the
    end s ~ mu / z makes the barrier system too ill-conditioned for its own multipliers
    to meet the stationarity test while x no longer moves; the active set's
    least-squares problem is well conditioned, and x is certified as it stands."""
    score = jnp.where(z > s, z / s, 0.0)
    top, idx = jax.lax.top_k(score, min(ctx.nc, ctx.sz.n))
    on = top > 0
    M = jnp.concatenate([res.Jh, res.Jc[idx] * on[:, None]]).T          # (n, ne + k)
    lam = jnp.linalg.lstsq(M, -res.grad_f)[0]
    return _certificate(ctx, res, lam, idx, on)


def _certify_degenerate(ctx: Context, res: Residuals, s, z) -> Certificate:
    """The strict tests with nonnegative least-squares multipliers (:func:`nnls`) on
    the rows the iterate points to more loosely (z >= _CANDIDATE s; the min(nc, 2 n)
    with the largest z / s), for the end-of-loop polish. At a degenerate active set
    (more active rows than independent directions) the least-squares multipliers of
    :func:`_certify` may be negative where valid ones exist, and a weakly active row
    (s and z both about sqrt(mu)) may be missing from z > s; the polish then starts
    from a wrong active set."""
    score = jnp.where(z >= _CANDIDATE * s, z / s, 0.0)
    top, idx = jax.lax.top_k(score, min(ctx.nc, 2 * ctx.sz.n))
    on = top > 0
    M = jnp.concatenate([res.Jh, res.Jc[idx] * on[:, None]]).T          # (n, ne + k)
    lam = nnls(M, -res.grad_f, n_free=ctx.sz.ne).u
    return _certificate(ctx, res, lam, idx, on)


def _certificate(ctx: Context, res: Residuals, lam, idx, on) -> Certificate:
    """The strict tests with multipliers lam = [y; z of the rows idx where on]."""
    ne, opt = ctx.sz.ne, ctx.opt
    y_ls = lam[:ne]
    z_ls = jnp.zeros((ctx.nc,), jnp.float64).at[idx].set(jnp.where(on, lam[ne:], 0.0))
    stat_ls, comp_ls = _dual_tests(res.grad_f, res.grad_f + res.Jh.T @ y_ls + res.Jc.T @ z_ls,
                                   res.c, z_ls)
    ok = ((stat_ls <= opt.tol_stationarity) & (comp_ls <= opt.tol_complementarity)
          & jnp.all(jnp.isfinite(lam)))
    if _DEBUG:
        jax.debug.print("certify: stat {a} comp {b} n_on {c} stat_ip {d} comp_ip {e} minz {f}",
                        a=stat_ls, b=comp_ls, c=jnp.sum(on), d=res.stat, e=res.comp,
                        f=jnp.min(lam[ne:]))
    return Certificate(passed=ok, y=y_ls, z=z_ls, stat=stat_ls, comp=comp_ls)


# -------------------------------------------------------------------- the loop ---

def init(ctx: Context, x0, warm=False) -> IPState:
    """The state at x0 (n,) projected onto A a <= b (inconsistent limits: the loop does
    not start, INFEASIBLE), slacks pushed into the interior and z centred (s z = mu0), or,
    warm (a traced bool), z = 1 (IPOPT's constant bound_mult_init_val)."""
    dt = jnp.float64
    x0, lin_ok = project_start(x0, ctx.A_np, ctx.b, ctx.sz, ctx.opt)
    F = ctx.stack_rare(x0)
    r, h, c = _split(ctx, F, x0)
    J = jnp.sum(r * r)
    inv_J0 = _OBJECTIVE_SCALE / jnp.where(J > 0, J, 1.0)
    s0 = jnp.maximum(-c, _PUSH * jnp.maximum(1.0, jnp.abs(c)))
    z0 = jnp.where(warm, 1.0, _MU0 / s0)
    inf = jnp.asarray(jnp.inf, dt)
    ok = jnp.all(jnp.isfinite(F))
    theta0 = jnp.sum(jnp.abs(h)) + jnp.sum(jnp.abs(c + s0))
    lim = jnp.stack([1e-4, 1e4]) * jnp.maximum(1.0, theta0)
    i0 = jnp.asarray(0)
    return IPState(
        iterate=Iterate(x=x0, s=s0, y=jnp.zeros((ctx.sz.ne,), dt), z=z0),
        barrier=Barrier(mu=jnp.asarray(_MU0, dt), filt=jnp.full((_FILTER, 2), jnp.inf, dt),
                        filt_k=i0, theta_lim=lim, delta=jnp.asarray(0.0, dt),
                        theta_mark=inf),
        resto=Restoration(active=jnp.asarray(False), theta_start=inf,
                          tau=jnp.asarray(-1.0, dt), attempt=i0, it0=i0, x_start=x0, v_mark=inf,
                          best_x=x0, best_feas=inf, infeasible=~lin_ok),
        book=Bookkeeping(inv_J0=inv_J0, it=i0, n_mu=i0, converged=jnp.asarray(False),
                         failed=~ok | ~lin_ok, finite=ok, stat=inf,
                         feas=jnp.where(lin_ok, inf, feasibility(F, x0, ctx.A, ctx.b, ctx.sz)),
                         comp=inf))


def running(ctx: Context, st: IPState):
    """Whether the loop goes on: neither converged nor stopped, under the cap."""
    return ~st.book.converged & ~st.book.failed & (st.book.it < ctx.opt.interior_max_iter)


def _hessian_weights(ctx: Context, st: IPState, gauss_newton, F):
    """(w, d) of nlp.derivatives: w weights the second order, of the Lagrangian or
    (restoring) of the violation; d the Gram part JFᵀ diag(d) JF, which the barrier
    iteration's matrix takes: 2/J0 on the residuals, z/s on the nonlinear inequalities
    (none for the restoration, which builds its own)."""
    m, ne, ni = ctx.sz.m, ctx.sz.ne, ctx.sz.ni
    it, inv_J0, resto = st.iterate, st.book.inv_J0, st.resto.active
    w = jnp.where(resto, second_order_weights(F, ctx.no_al, m, ne),
                  jnp.concatenate([2.0 * inv_J0 * F[:m], it.y, it.z[:ni]]))
    w = jnp.where(gauss_newton, 0.0, w)
    d = jnp.concatenate([jnp.full((m,), 2.0 * inv_J0), jnp.zeros((ne,), jnp.float64),
                         _stiff_rows(ctx, it.s, it.z).sigma_K[:ni]])
    return jax.lax.stop_gradient(w), jnp.where(resto, 0.0, d)


def step(ctx: Context, st: IPState) -> IPState:
    """One iteration: a barrier Newton step, or a restoration step. The derivatives are
    evaluated at one call site for both phases (each call site compiles on its own)."""
    rs = st.resto
    # the second restoration attempt's first _RESTO_GN steps are Gauss-Newton
    gauss_newton = rs.active & (rs.attempt == 1) & (st.book.it - rs.it0 < _RESTO_GN)
    F, JF, H = ctx.nlp.derivatives(st.iterate.x, ctx.p,
                                   lambda F: _hessian_weights(ctx, st, gauss_newton, F))
    finite = jnp.all(jnp.isfinite(F)) & jnp.all(jnp.isfinite(JF))
    return jax.lax.cond(rs.active, lambda: _restoration_step(ctx, st, F, JF, finite, H),
                        lambda: _barrier_step(ctx, st, F, JF, finite, H))


def _status(st: IPState):
    b = st.book
    return jnp.where(b.converged, int(Status.CONVERGED),
                     jnp.where(~b.finite, int(Status.NON_FINITE),
                     jnp.where(st.resto.infeasible, int(Status.INFEASIBLE),
                               jnp.where(b.failed, int(Status.STALLED),
                                         int(Status.MAX_ITERATIONS)))))


def postprocess(ctx: Context, st: IPState) -> tuple[Solution, LoopEnd]:
    """(Solution, LoopEnd) of the loop's last state. The first-order residuals are the
    loop's last: at x when it stopped on its test, one step behind after the cap."""
    ni, opt, it, bk = ctx.sz.ni, ctx.opt, st.iterate, st.book
    F = ctx.stack_rare(it.x)
    r, h, c = _split(ctx, F, it.x)
    J0 = 1.0 / bk.inv_J0
    sol = Solution(
        params=it.x, objective=jnp.sum(r * r), residual=r,
        multipliers_eq=J0 * it.y, multipliers_ineq=J0 * it.z[:ni],
        multipliers_linear=J0 * it.z[ni:],
        max_violation=jnp.maximum(bk.feas, 0.0), kkt=KKT(bk.stat, bk.feas, bk.comp),
        active_ineq=(c[:ni] >= -opt.active_tol) | (it.z[:ni] > it.s[:ni]),
        active_linear=(c[ni:] >= -opt.active_tol) | (it.z[ni:] > it.s[ni:]),
        cost_scale=J0, outer_iterations=bk.n_mu, inner_iterations=bk.it, status=_status(st))
    return sol, LoopEnd(iterate=it, inv_J0=bk.inv_J0)


# ------------------------------------------------------- the barrier iteration ---

def _barrier_step(ctx: Context, st: IPState, F, JF, finite, H) -> IPState:
    """The strict tests at the iterate, with its multipliers and, at a feasible point,
    with the least-squares certificate's (preferred where both pass), and unless they
    pass, one Newton step."""
    opt, it, mu = ctx.opt, st.iterate, st.barrier.mu
    res = _residuals(ctx, F, JF, it.x, it.s, it.y, it.z, st.book.inv_J0)
    # the products count only once mu can fall no further (the module's docstring)
    stuck = ~_can_lower(ctx, res, it.s, it.z, mu)
    stat, feas = res.stat, res.feas
    comp = jnp.where(stuck, jnp.minimum(res.comp, res.comp_product), res.comp)
    conv = ((stat <= opt.tol_stationarity) & (feas <= opt.tol_feasibility)
            & (comp <= opt.tol_complementarity))
    here = st._replace(book=st.book._replace(
        stat=stat, feas=feas, comp=comp, converged=conv & finite, failed=~finite,
        finite=finite))
    if ctx.nc:
        fail = lambda: Certificate(passed=jnp.asarray(False), y=it.y, z=it.z, stat=stat,
                                   comp=comp)
        # also where the iterate's multipliers pass: the certificate's, where they pass
        # too, are those of the active set alone (the iterate's carry O(mu / s) on the
        # inactive rows, which vary with the path), so the optimum's multipliers are a
        # smooth function of the parameters, as its derivatives assume
        cert = jax.lax.cond(finite & (feas <= opt.tol_feasibility),
                            lambda: _certify(ctx, res, it.s, it.z), fail)
        certified = here._replace(
            iterate=here.iterate._replace(y=cert.y, z=jnp.maximum(cert.z, 0.0)),
            book=here.book._replace(stat=cert.stat, comp=cert.comp,
                                    converged=jnp.asarray(True)))
        here = jax.tree.map(lambda a, o: jnp.where(cert.passed, a, o), certified, here)
        conv = conv | cert.passed
    return jax.lax.cond(conv | ~finite, lambda: here,
                        lambda: _newton_step(ctx, here, F, res, H))


def _can_lower(ctx: Context, res: Residuals, s, z, mu):
    """Whether IPOPT's monotone rule lowers mu here: the barrier problem's error is
    below 10 mu, and mu is above its floor."""
    return (_barrier_error(res.stat, res.h, res.c, s, z, mu) <= 10.0 * mu) & (mu > ctx.mu_min)


def _lower_barrier(ctx: Context, mu, n_mu, res: Residuals, s, z):
    """(mu, n_mu): IPOPT's monotone rule, several decreases in one iteration if the
    barrier problem's error allows."""
    for _ in range(4):
        dec = _can_lower(ctx, res, s, z, mu)
        mu = jnp.where(dec, jnp.maximum(ctx.mu_min, jnp.minimum(0.2 * mu, mu ** 1.5)), mu)
        n_mu = n_mu + dec
    return mu, n_mu


class Stiff(NamedTuple):
    """The inequality rows whose barrier weight Sigma = z / s is too large for K.

    Near the end the active rows' Sigma grows like z^2 / mu: assembled into
    K = W + Jcᵀ Sigma Jc it swamps W in float64 (a Sigma of 1e10 on rows of norm 500
    leaves K's entries an absolute error of about 0.3, W's own size), and the computed
    steps stop solving the Newton equations, and the inertia test sees curvature that is
    not there. K keeps at most _SIGMA_SPLIT of each row's Sigma; the excess E of the (at
    most n) largest enters through the SVD of their rows scaled by sqrt(E),
    sqrt(E) Jc_A = U S Vh: in the basis Vh it is diag(S^2, 0), so the whole matrix
    Vh K Vhᵀ + diag(S^2) is assembled without the rounding (:func:`_reduced`)."""

    idx: jax.Array      # (k,) the rows considered (the k = min(nc, n) largest Sigma)
    on: jax.Array       # (k,) whose Sigma exceeds _SIGMA_SPLIT: split
    sigma_K: jax.Array  # (nc,) Sigma with the split rows capped at _SIGMA_SPLIT
    excess: jax.Array   # (k,) Sigma - _SIGMA_SPLIT where on, 0 elsewhere


def _stiff_rows(ctx: Context, s, z) -> Stiff:
    sigma = z / s
    if min(ctx.nc, ctx.sz.n) == 0:
        none = jnp.zeros((0,), jnp.float64)
        return Stiff(idx=jnp.zeros((0,), jnp.int32), on=none > 0, sigma_K=sigma, excess=none)
    top, idx = jax.lax.top_k(sigma, min(ctx.nc, ctx.sz.n))
    on = top > _SIGMA_SPLIT
    sigma_K = sigma.at[idx].set(jnp.where(on, _SIGMA_SPLIT, top))
    return Stiff(idx=idx, on=on, sigma_K=sigma_K, excess=jnp.where(on, top - _SIGMA_SPLIT, 0.0))


class Reduced(NamedTuple):
    """The reduced barrier matrix in the stiff rows' basis (:class:`Stiff`)."""

    T: jax.Array        # (n, n) Vh (K + rho JhᵀJh) Vhᵀ + diag(S^2, 0), K with Sigma_K
    Vh: jax.Array       # (n, n) orthogonal: x = Vhᵀ xi
    U: jax.Array        # (k, k) and S (k,): sqrt(E) Jc_A = U diag(S) Vh[:k]
    S: jax.Array
    rho: Any            # the shift rho of the equalities (None without equalities)
    w_scale: jax.Array  # max(1, max |diag W|)


def _reduced(ctx: Context, res: Residuals, H, stiff: Stiff) -> Reduced:
    """K = W + Jcᵀ Sigma Jc (+ rho JhᵀJh) as :class:`Reduced`, where H = W +
    Jgᵀ Sigma_K,g Jg came from nlp.derivatives (the affine rows' part is added here)."""
    ne, ni, n, A = ctx.sz.ne, ctx.sz.ni, ctx.sz.n, ctx.A
    H = 0.5 * (H + H.T)
    Sigma = stiff.sigma_K
    K = H + A.T @ (Sigma[ni:, None] * A)
    diag_W = jnp.diag(H) - jnp.sum(Sigma[:ni, None] * res.Jc[:ni] ** 2, axis=0)
    rho = None
    if ne:
        # K + rho JhᵀJh is positive definite iff K is on the null space of Jh (for rho
        # large enough): the inertia IPOPT asks for, tested by one Cholesky; the
        # Newton step is the same (rhs shifted by -rho Jhᵀ h, as Jh dx = -h)
        JhJh = res.Jh.T @ res.Jh
        rho = 1e2 * jnp.maximum(jnp.max(jnp.abs(jnp.diag(K))), 1.0) / jnp.maximum(
            jnp.max(jnp.diag(JhJh)), 1e-300)
        K = K + rho * JhJh
    k = stiff.idx.shape[0]
    Bt = jnp.sqrt(stiff.excess)[:, None] * res.Jc[stiff.idx]              # (k, n)
    U, S, Vh = jnp.linalg.svd(Bt, full_matrices=True)
    T = Vh @ K @ Vh.T
    T = 0.5 * (T + T.T) + jnp.diag(jnp.zeros((n,), jnp.float64).at[:k].set(S * S))
    return Reduced(T=T, Vh=Vh, U=U, S=S, rho=rho,
                   w_scale=jnp.maximum(jnp.max(jnp.abs(diag_W)), 1.0))


class Factor(NamedTuple):
    """An inertia-corrected Cholesky factor."""

    L: jax.Array        # (n, n) Cholesky factor of K + delta I
    delta: jax.Array    # the inertia correction
    ok: jax.Array       # the factor is usable


def _factor(ctx: Context, K, delta_last, w_scale) -> Factor:
    """The Cholesky factor of K + delta I by IPOPT's inertia-correction schedule. A
    factor with a squared pivot below 1e-10 w_scale (the Hessian's largest diagonal
    entry, at least 1) counts as failed: a numerically singular K gives no usable step.
    (Not relative to K's own diagonal, whose barrier terms z/s grow without bound as
    mu -> 0 while the null-space curvature stays that of the Hessian.)"""
    dt = jnp.float64
    eye = jnp.eye(ctx.sz.n, dtype=dt)
    big = jnp.maximum(jnp.max(jnp.abs(jnp.diag(K))), 1e-300)

    def chol(d):
        L = jnp.linalg.cholesky(K + d * eye)
        ok = jnp.all(jnp.isfinite(L)) & (jnp.min(jnp.diag(L)) ** 2 > 1e-10 * w_scale)
        return L, ok

    L0, ok0 = chol(0.0)
    d_first = jnp.where(delta_last > 0, jnp.maximum(1e-20, delta_last / 3.0),
                        1e-4 * jnp.minimum(big, 1.0))
    grow = jnp.where(delta_last > 0, 8.0, 100.0)

    def body(c: Factor) -> Factor:
        d = c.delta * grow
        L, ok = chol(d)
        return Factor(L, d, ok)

    def search():
        L1, ok1 = chol(d_first)
        return jax.lax.while_loop(lambda c: ~c.ok & (c.delta < 1e40 * big), body,
                                  Factor(L1, d_first, ok1))

    return jax.lax.cond(ok0, lambda: Factor(L0, jnp.asarray(0.0, dt), ok0), search)


class NewtonSystem(NamedTuple):
    """The factored barrier Newton system at an iterate, in the basis of :class:`Reduced`."""

    L: jax.Array        # (n, n) Cholesky factor of T + delta I
    red: Reduced
    JhV: jax.Array      # (ne, n) Jh Vhᵀ
    TiJ: jax.Array      # (n, ne) (T + delta I)^-1 (Jh Vhᵀ)ᵀ
    schur: jax.Array    # (ne, ne) JhV TiJ + 1e-12 of its largest diagonal entry
    Jh: jax.Array
    Jc: jax.Array
    r_d: jax.Array      # (n,) gradient of the Lagrangian
    r_c: jax.Array      # (nc,) mu - s z
    s: jax.Array
    z: jax.Array
    stiff: Stiff


class Direction(NamedTuple):
    """A Newton direction of the primal-dual point."""

    dx: jax.Array
    dy: jax.Array
    ds: jax.Array
    dz: jax.Array


def _system(ctx: Context, L, red: Reduced, res: Residuals, r_c, s, z,
            stiff: Stiff) -> NewtonSystem:
    """The Schur complement on the equalities, for a factor L of red.T (+ delta I)."""
    ne, dt = ctx.sz.ne, jnp.float64
    JhV = res.Jh @ red.Vh.T
    TiJ = jax.scipy.linalg.cho_solve((L, True), JhV.T)                   # (n, ne)
    S = JhV @ TiJ
    # regularised relative to its size: K's shift rho JhᵀJh makes the block about
    # 1 / rho, which an absolute 1e-12 would swamp (dy then ~ 0, y stuck)
    # (1e-12 itself where the block vanishes: Jh = 0 at the iterate)
    big = jnp.max(jnp.abs(jnp.diag(S)), initial=0.0)
    schur = S + 1e-12 * jnp.where(big > 0, big, 1.0) * jnp.eye(ne, dtype=dt)
    return NewtonSystem(L=L, red=red, JhV=JhV, TiJ=TiJ, schur=schur, Jh=res.Jh, Jc=res.Jc,
                        r_d=res.r_d, r_c=r_c, s=s, z=z, stiff=stiff)


def _direction(ctx: Context, sy: NewtonSystem, r_p, h) -> Direction:
    """The Newton direction for primal residuals (r_p = c + s (nc,), h (ne,)). The stiff
    rows' term E r_p of the right-hand side (which grows like 1 / s) enters in the basis
    Vh, where it lies in the first k coordinates exactly."""
    ne, k, st, red = ctx.sz.ne, sy.stiff.idx.shape[0], sy.stiff, sy.red
    rhs = -sy.r_d - sy.Jc.T @ (sy.r_c / sy.s + st.sigma_K * r_p)
    if ne:
        rhs = rhs - red.rho * (sy.Jh.T @ h)
    stiff_rhs = red.S * (red.U.T @ (jnp.sqrt(st.excess) * r_p[st.idx]))
    rhs_V = (red.Vh @ rhs).at[:k].add(-stiff_rhs)
    u = jax.scipy.linalg.cho_solve((sy.L, True), rhs_V)
    if ne:
        dy = jnp.linalg.solve(sy.schur, sy.JhV @ u + h)
        xi = u - sy.TiJ @ dy
    else:
        dy, xi = jnp.zeros((0,), jnp.float64), u
    dx = red.Vh.T @ xi
    ds = -r_p - sy.Jc @ dx
    return Direction(dx=dx, dy=dy, ds=ds, dz=(sy.r_c - sy.z * ds) / sy.s)


def _newton_step(ctx: Context, st: IPState, F, res: Residuals, H) -> IPState:
    """One Newton iteration from the iterate, where F, the residuals and H = W +
    Jgᵀ Sigma_g Jg are evaluated (W the Lagrangian's Hessian, Gauss-Newton part
    included; Sigma_g = z / s of the nonlinear inequalities g)."""
    it, bar = st.iterate, st.barrier
    s, z = it.s, it.z
    mu, n_mu = _lower_barrier(ctx, bar.mu, st.book.n_mu, res, s, z)
    tau = jnp.maximum(0.99, 1.0 - mu)        # the fraction to the boundary keeps max(0.01, mu)
    stiff = _stiff_rows(ctx, s, z)
    red = _reduced(ctx, res, H, stiff)
    fac = _factor(ctx, red.T, bar.delta, red.w_scale)
    r_p = res.c + s
    r_c = mu - s * z
    sy = _system(ctx, fac.L, red, res, r_c, s, z, stiff)
    d = _direction(ctx, sy, r_p, res.h)
    a_max = max_step(s, d.ds, tau)
    a_z = max_step(z, d.dz, tau)
    ls = _search_data(ctx, st, F, res, d, mu, n_mu)
    found = _line_search(ctx, ls, sy, it, r_p, res.h, tau, a_max)
    return _take_step(ctx, st, ls, found, d, a_z, fac, res)


# ------------------------------------------------------------- the line search ---

class LineSearch(NamedTuple):
    """What the filter line search along a direction compares against."""

    x: jax.Array
    s: jax.Array
    d: Direction
    mu: jax.Array       # the barrier parameter of this iteration
    n_mu: jax.Array
    inv_J0: jax.Array
    filt: jax.Array     # the filter (emptied if mu fell)
    theta0: jax.Array   # the measures at the iterate
    phib0: jax.Array
    dphi: jax.Array     # directional derivative of the barrier objective
    theta_min: jax.Array
    theta_max: jax.Array
    switching: jax.Array  # a descent direction of the barrier objective


class Correction(NamedTuple):
    """The second-order correction's point, and whether the filter accepts it."""

    ok: jax.Array
    f_type: jax.Array
    x: jax.Array
    s: jax.Array
    y: jax.Array
    z: jax.Array


class Search(NamedTuple):
    """The backtracking's state."""

    alpha: jax.Array
    ok: jax.Array       # acceptable
    f_type: jax.Array   # accepted by Armijo on the barrier objective (not entering the filter)


class Found(NamedTuple):
    search: Search      # the backtracking's end
    soc: Correction
    theta1: jax.Array   # the measures of the full step, for the debug print
    phi1: jax.Array


def _search_data(ctx: Context, st: IPState, F, res: Residuals, d: Direction, mu,
                 n_mu) -> LineSearch:
    """The filter line search (Waechter & Biegler 2006): a trial is acceptable if it
    lowers the violation theta or the barrier objective enough and is not dominated by
    an earlier iterate; near feasibility with a descent direction, Armijo on the
    barrier objective instead ("f-type" steps, which do not enter the filter)."""
    it, bar = st.iterate, st.barrier
    filt = jnp.where(n_mu > st.book.n_mu, jnp.inf, bar.filt)       # new mu: empty filter
    theta0, phib0 = _measures(ctx, F, it.x, it.s, mu, st.book.inv_J0)
    dphi = res.grad_f @ d.dx - mu * jnp.sum(d.ds / it.s)
    theta_min, theta_max = bar.theta_lim[0], bar.theta_lim[1]
    return LineSearch(x=it.x, s=it.s, d=d, mu=mu, n_mu=n_mu, inv_J0=st.book.inv_J0,
                      filt=filt, theta0=theta0, phib0=phib0, dphi=dphi, theta_min=theta_min,
                      theta_max=theta_max, switching=(dphi < 0))


def _acceptable(ls: LineSearch, alpha, th, ph):
    """(acceptable, f-type) of a trial with measures (th, ph) at step length alpha."""
    f_type = ls.switching & (alpha * (-ls.dphi) ** 2.3 > ls.theta0 ** 1.1) & (ls.theta0 <= ls.theta_min)
    armijo = ph <= ls.phib0 + 1e-4 * alpha * ls.dphi
    suff = (th <= (1.0 - 1e-5) * ls.theta0) | (ph <= ls.phib0 - 1e-8 * ls.theta0)
    ok = (jnp.where(f_type, armijo, suff) & ~_dominated(ls.filt, th, ph) & (th <= ls.theta_max)
          & jnp.isfinite(th) & jnp.isfinite(ph))
    return ok, f_type


class Trial(NamedTuple):
    """A trial point of the line search and its measures."""

    F: jax.Array
    x: jax.Array
    s: jax.Array
    theta: jax.Array
    phi: jax.Array


def _trial(ctx: Context, ls: LineSearch, alpha) -> Trial:
    xt, stt = ls.x + alpha * ls.d.dx, ls.s + alpha * ls.d.ds
    Ft = ctx.stack(xt)
    th, ph = _measures(ctx, Ft, xt, stt, ls.mu, ls.inv_J0)
    return Trial(F=Ft, x=xt, s=stt, theta=th, phi=ph)


def _second_order_correction(ctx: Context, ls: LineSearch, sy: NewtonSystem, it: Iterate,
                             trial: Trial, r_p, h, tau, a_max) -> Correction:
    """IPOPT's second-order correction of a rejected full step: the same system, the
    constraint residuals replaced by their values at the trial point (the curvature a
    linearisation misses, the Maratos effect)."""
    _, h1, c1 = _split(ctx, trial.F, trial.x)
    d2 = _direction(ctx, sy, a_max * r_p + (c1 + trial.s), a_max * h + h1)
    a2 = max_step(it.s, d2.ds, tau)
    x2, s2 = it.x + a2 * d2.dx, it.s + a2 * d2.ds
    th2, ph2 = _measures(ctx, ctx.stack(x2), x2, s2, ls.mu, ls.inv_J0)
    ok2, ft2 = _acceptable(ls, a_max, th2, ph2)
    return Correction(ok=ok2, f_type=ft2, x=x2, s=s2, y=it.y + a2 * d2.dy,
                      z=it.z + max_step(it.z, d2.dz, tau) * d2.dz)


def _line_search(ctx: Context, ls: LineSearch, sy: NewtonSystem, it: Iterate, r_p, h, tau,
                 a_max) -> Found:
    """The full step to the boundary, its second-order correction if rejected, then
    halving down to 1e-12."""
    full_step = _trial(ctx, ls, a_max)
    full, ftype1 = _acceptable(ls, a_max, full_step.theta, full_step.phi)
    no_soc = lambda: Correction(ok=jnp.asarray(False), f_type=jnp.asarray(False), x=it.x,
                                s=it.s, y=it.y, z=it.z)
    soc = jax.lax.cond(full | (full_step.theta < ls.theta0), no_soc,
                       lambda: _second_order_correction(ctx, ls, sy, it, full_step, r_p, h,
                                                        tau, a_max))

    def halve(c: Search) -> Search:
        alpha = 0.5 * c.alpha
        tr = _trial(ctx, ls, alpha)
        return Search(alpha, *_acceptable(ls, alpha, tr.theta, tr.phi))

    search = jax.lax.while_loop(lambda c: ~c.ok & (c.alpha > 1e-12), halve,
                                Search(a_max, full | soc.ok, jnp.where(soc.ok, soc.f_type, ftype1)))
    return Found(search=search, soc=soc, theta1=full_step.theta, phi1=full_step.phi)


def _take_step(ctx: Context, st: IPState, ls: LineSearch, found: Found, d: Direction, a_z,
               fac: Factor, res: Residuals) -> IPState:
    """The accepted step (theta-type steps enter the filter); without one, the
    restoration phase, from here, with this iterate in the filter (IPOPT's), at the
    barrier parameter of this iteration."""
    it, bar, mu = st.iterate, st.barrier, ls.mu
    (alpha, ok, f_type), soc = found.search, found.soc
    filt = jnp.where(f_type, ls.filt, ls.filt.at[bar.filt_k].set(
        jnp.stack([(1.0 - 1e-5) * ls.theta0, ls.phib0 - 1e-8 * ls.theta0])))
    filt_k = jnp.where(f_type, bar.filt_k, (bar.filt_k + 1) % filt.shape[0])
    # clearly infeasible and theta not falling by _SLOW_FALL over _SLOW_WINDOW iterations
    # at one mu: the barrier steps crawl (the linearised constraints are inconsistent
    # with s > 0), and the restoration decides sooner
    at_mark = (st.book.it + 1) % _SLOW_WINDOW == 0
    mark = jnp.where(ls.n_mu > st.book.n_mu, jnp.inf, bar.theta_mark)
    slow = at_mark & (ls.theta0 > (1.0 - _SLOW_FALL) * mark) & (res.feas > ctx.opt.infeasible_violation)
    mark = jnp.where(at_mark, ls.theta0, mark)
    ls_ok = ok & fac.ok & ~slow
    if _DEBUG:
        jax.debug.print("mu {m} |dx| {a} az {c} theta {d} th1 {e} phib {f} ph1 {g} "
                        "dphi {h} soc {i} ftype {j} alpha {k} ok {l} delta {dl} stat {st}",
                        m=mu, a=jnp.max(jnp.abs(d.dx)), c=a_z, d=ls.theta0, e=found.theta1,
                        f=ls.phib0, g=found.phi1, h=ls.dphi, i=soc.ok, j=f_type, k=alpha,
                        l=ls_ok, dl=fac.delta, st=res.stat)
    x_n = jnp.where(soc.ok, soc.x, it.x + alpha * d.dx)
    s_n = jnp.where(soc.ok, soc.s, it.s + alpha * d.ds)
    z_n = jnp.where(soc.ok, soc.z, it.z + jnp.minimum(alpha, a_z) * d.dz)
    z_n = jnp.clip(z_n, mu / (_KAPPA_SIGMA * s_n), _KAPPA_SIGMA * mu / s_n)
    # y is free (no fraction to the boundary): opt.interior_dual_step "full" moves it
    # by the whole Newton step, IPOPT's alpha_for_y=full (SolverOptions)
    alpha_y = 1.0 if ctx.opt.interior_dual_step == "full" else alpha
    y_n = jnp.where(soc.ok, soc.y, it.y + alpha_y * d.dy)
    book = st.book._replace(n_mu=ls.n_mu, stat=res.stat, feas=res.feas, comp=res.comp)
    new = st._replace(iterate=Iterate(x=x_n, s=s_n, y=y_n, z=z_n),
                      barrier=bar._replace(mu=mu, filt=filt, filt_k=filt_k, delta=fac.delta,
                                           theta_mark=mark),
                      book=book._replace(it=st.book.it + 1))
    fail_filt = bar.filt.at[bar.filt_k].set(jnp.stack([ls.theta0, ls.phib0]))
    fail_k = (bar.filt_k + 1) % filt.shape[0]
    n_it, it0 = st.book.it + 1, st.book.it + 1
    enter = st._replace(
        barrier=bar._replace(mu=mu, filt=fail_filt, filt_k=fail_k),
        resto=st.resto._replace(active=jnp.asarray(True), theta_start=ls.theta0,
                                tau=jnp.asarray(-1.0, jnp.float64), it0=it0,
                                v_mark=jnp.asarray(jnp.inf, jnp.float64)),
        book=book._replace(it=n_it))
    return jax.tree.map(lambda a, o: jnp.where(ls_ok, a, o), new, enter)


# ---------------------------------------------------- the feasibility restoration ---

class LMTrial(NamedTuple):
    """A restoration step tried at damping tau."""

    tau: jax.Array
    nielsen: jax.Array
    pr: Proposal
    xt: jax.Array       # (n,) the trial point
    Ft: jax.Array       # [r; h; g] there
    vt: jax.Array       # the violation v there
    gain: jax.Array
    ok: jax.Array       # accepted


def _restoration_attempt(ctx: Context, x, F, JF, S, tau, nielsen) -> LMTrial:
    """The LM step at damping tau on v (no objective, no multipliers, unit penalties),
    the affine limits kept by its QP; S: the second-order part of v's curvature (zero
    for Gauss-Newton steps)."""
    sz, opt = ctx.sz, ctx.opt
    pr = propose(x, F, JF, tau, ctx.no_al, A=ctx.A_np, m=sz.m, ne=sz.ne,
                 qp_max_iter=opt.qp_max_iter, qp_tol=opt.qp_tol,
                 ni=sz.ni, kinks_in_qp=True, ineq_pairs=ctx.nlp.inequality_pairs,
                 curvature=lambda x, F: S)
    xt = x + jnp.where(jnp.isfinite(pr.d), pr.d, 0.0)
    Ft = ctx.stack_rare(xt)
    vt = phi_value(Ft, ctx.no_al, sz.m, sz.ne)
    gain, pred = gain_ratio(pr, vt)
    lin_viol = lambda x: jnp.max(ctx.A @ x - ctx.b, initial=0.0)
    ok = jnp.all(jnp.isfinite(pr.d)) & jnp.isfinite(vt) & (
        ((pred > 0) & (gain > 1e-4))
        # a step onto the affine limits (the barrier iterates need not keep them) is
        # taken even where it raises v: the phase works inside them
        | ((lin_viol(x) > opt.tol_feasibility) & (lin_viol(xt) <= opt.tol_feasibility)))
    return LMTrial(tau=tau, nielsen=nielsen, pr=pr, xt=xt, Ft=Ft, vt=vt, gain=gain, ok=ok)


def _restoration_lm(ctx: Context, st: IPState, F, JF, S) -> LMTrial:
    """The accepted restoration step, its damping grown from the last one by Nielsen's
    rule until v falls (or the damping reaches 1e16)."""
    x = st.iterate.x

    def grow(tr: LMTrial) -> LMTrial:
        tau, nielsen = nielsen_update(tr.tau, tr.nielsen, False, 0.0)
        return _restoration_attempt(ctx, x, F, JF, S, tau, nielsen)

    tau0 = jnp.where(st.resto.tau > 0, st.resto.tau, ctx.opt.damping_init)
    return jax.lax.while_loop(lambda tr: ~tr.ok & (tr.tau < 1e16), grow,
                              _restoration_attempt(ctx, x, F, JF, S, tau0,
                                                   jnp.asarray(2.0, jnp.float64)))


def _restoration_step(ctx: Context, st: IPState, F, JF, finite, S) -> IPState:
    """One step of the feasibility restoration on v = |h|^2/2 + |g+|^2/2 (module
    docstring). S: the second-order part of v's curvature, made positive definite by
    :func:`jrider.solver.lm.propose` (zero for the second attempt's first _RESTO_GN
    steps). Newton from where the line search failed: at an infeasible point, where
    [h; g+] stays large, it converges where Gauss-Newton crawls. Gauss-Newton first
    from the start: from a = 0 Newton ends at a local minimum of v where Gauss-Newton
    reaches v = 0; Newton after that, since Gauss-Newton converges only linearly to a
    stationary point of v > 0, and a verdict needs one."""
    opt, mu, rs, bk = ctx.opt, st.barrier.mu, st.resto, st.book
    tr = _restoration_lm(ctx, st, F, JF, S)
    tau_n, _ = nielsen_update(tr.tau, tr.nielsen, True, tr.gain)
    v = tr.pr.phi
    x_n = jnp.where(tr.ok, tr.xt, st.iterate.x)
    F_n = jnp.where(tr.ok, tr.Ft, F)
    _, h_n, c_n = _split(ctx, F_n, x_n)
    s_n = jnp.maximum(-c_n, 1e-2 * mu)
    th, ph = _measures(ctx, F_n, x_n, s_n, mu, bk.inv_J0)
    # the violation itself, for the return test (module docstring)
    th_v = jnp.sum(jnp.abs(h_n)) + jnp.sum(jnp.maximum(c_n, 0.0))
    feas_n = feasibility(F_n, x_n, ctx.A, ctx.b, ctx.sz)
    # stationary: no step lowers v by more than rounding, or v's projected gradient
    # (the QP's affine multipliers included) vanishes
    # (or, as good as stationary for a verdict, v falls by less than _RESTO_PROGRESS of
    # itself over _RESTO_WINDOW steps: module docstring)
    k = bk.it + 1 - rs.it0
    at_mark = k % _RESTO_WINDOW == 0
    v_now = jnp.where(tr.ok, tr.vt, v)
    slow = at_mark & (rs.v_mark - v_now <= _RESTO_PROGRESS * v_now)
    stationary = finite & ((~tr.ok) | (v - tr.vt <= 1e-12 * v) | (tr.pr.stat <= opt.tol_stationarity)
                           | slow)
    stuck = stationary & (feas_n > opt.infeasible_violation)
    # stopped at or below infeasible_violation but above the tolerance: a precision
    # limit or a shallow local minimum of v, not a verdict: STALLED
    undecided = stationary & (feas_n <= opt.infeasible_violation) & (feas_n > opt.tol_feasibility)
    # Entered at a feasible point, where the line search failed because the barrier
    # problem's own multipliers no longer give a usable step (x nearly stationary),
    # fresh multipliers would only repeat the failure: the loop ends STALLED, and the
    # polish tries to certify the point. Entered infeasible and feasible now, it returns
    # to the barrier problem, acceptable or not.
    feasible_here = stationary & (feas_n <= opt.tol_feasibility)
    done_feasible = feasible_here & (bk.feas <= opt.tol_feasibility)
    back = finite & ~done_feasible & (
        (tr.ok & (th_v <= _RESTORED * rs.theta_start) & ~_dominated(st.barrier.filt, th_v, ph))
        | feasible_here)
    better = feas_n < rs.best_feas
    best_x = jnp.where(better, x_n, rs.best_x)
    best_feas = jnp.minimum(feas_n, rs.best_feas)
    # a first attempt that has not returned after _RESTO_CRAWL steps crawls (damping
    # ~1e8, v falling by ~1e-11 of itself per step): it goes on from the start, as a
    # stationary one would. Not the second attempt: a verdict needs a stationary point.
    crawl = (rs.attempt == 0) & (bk.it + 1 - rs.it0 >= _RESTO_CRAWL)
    again = (stuck | crawl) & (rs.attempt == 0) & ~back
    verdict = stuck & (rs.attempt == 1)
    if _DEBUG:
        jax.debug.print("resto {t}: v {a} vt {b} tau {c} gain {d} th {e} theta_r {f} back {g} "
                        "stuck {h} stat {i}", t=rs.attempt, a=v, b=tr.vt, c=tr.tau, d=tr.gain,
                        e=th, f=rs.theta_start, g=back, h=stuck, i=tr.pr.stat)
    x = jnp.where(again, rs.x_start, jnp.where(verdict, best_x, x_n))
    tau = jnp.where(again, -1.0, tau_n)
    n_it = bk.it + 1
    it0 = jnp.where(again, bk.it + 1, rs.it0)
    attempt = rs.attempt + again
    failed = verdict | undecided | done_feasible | ~finite
    feas = jnp.where(verdict, best_feas, jnp.where(done_feasible, feas_n, bk.feas))
    out = st._replace(
        iterate=st.iterate._replace(x=x),
        resto=rs._replace(tau=tau, attempt=attempt, it0=it0, best_x=best_x,
                          v_mark=jnp.where(again, jnp.inf, jnp.where(at_mark, v_now, rs.v_mark)),
                          best_feas=best_feas, infeasible=verdict),
        book=bk._replace(it=n_it, failed=failed, finite=finite, feas=feas))
    returned = out._replace(
        iterate=out.iterate._replace(s=s_n, z=jnp.clip(mu / s_n, 0.0, _RESTORED_Z_MAX),
                                     y=jnp.zeros_like(st.iterate.y)),
        barrier=out.barrier._replace(delta=jnp.asarray(0.0, jnp.float64),
                                     theta_mark=jnp.asarray(jnp.inf, jnp.float64)),
        resto=out.resto._replace(active=jnp.asarray(False), attempt=jnp.asarray(0)))
    return jax.tree.map(lambda a, o: jnp.where(back, a, o), returned, out)


# -------------------------------------------------------------------- the ends ---

def needs_polish(status, max_violation, opt: SolverOptions):
    """Whether a loop's end is polished: undecided (STALLED, MAX_ITERATIONS) within
    _POLISH_FROM of feasible. Works on numpy and traced jax arrays."""
    undecided = (status == int(Status.STALLED)) | (status == int(Status.MAX_ITERATIONS))
    return undecided & (max_violation <= _POLISH_FROM) & (opt.kkt_newton_steps > 0)


def _polish(ctx: Context, end: LoopEnd, sol: Solution) -> Solution:
    """The KKT-Newton polish (:func:`jrider.solver.polish.kkt_polish`) of a loop that
    stopped undecided at a nearly feasible point, on the active set and with the
    multipliers of the least-squares certificate there: CONVERGED if Newton's method
    meets the strict tests, the solution unchanged otherwise (then "auto" asks the
    augmented Lagrangian)."""
    ni, it = ctx.sz.ni, end.iterate
    F, JF = ctx.nlp.stack_and_jacobian_compact(it.x, ctx.p)
    res = _residuals(ctx, F, JF, it.x, it.s, it.y, it.z, end.inv_J0)
    cert = _certify_degenerate(ctx, res, it.s, it.z)
    J0 = sol.cost_scale
    on = cert.z != 0
    cand = sol._replace(multipliers_eq=J0 * cert.y, multipliers_ineq=J0 * cert.z[:ni],
                        multipliers_linear=J0 * cert.z[ni:], active_ineq=on[:ni],
                        active_linear=on[ni:])
    return kkt_polish(ctx.nlp, cand, ctx.p, ctx.opt)


class _Attempts(NamedTuple):
    """The loop over the warm attempt and the cold one that follows it where it gave no
    verdict: the current attempt's state, whether it started warm, the cold start, and
    the iterations and barrier decreases of the attempt before."""

    state: IPState
    warm: jax.Array
    cold: IPState
    it_before: jax.Array
    n_mu_before: jax.Array


def _warm_cap(opt: SolverOptions) -> int:
    """The iterations a warm attempt may take before the cold one replaces it: a warm
    start that is not done by then has not helped, and the cap bounds what it costs."""
    return max(1, opt.interior_max_iter // 5)


def _undecided(ctx: Context, st: IPState, cap):
    """The loop has stopped, or reached cap, without a verdict (neither CONVERGED nor
    INFEASIBLE)."""
    stopped = ~running(ctx, st) | (st.book.it >= cap)
    return stopped & ~st.book.converged & ~st.resto.infeasible


def _attempts(ctx: Context, x0, warm) -> _Attempts:
    """The loop from x0, warm (z = 1) or not, and from a warm attempt that ends without a
    verdict, or none within :func:`_warm_cap` iterations, once more from x0 cold: one
    while_loop, whose step is traced once."""
    st0 = init(ctx, x0, warm)
    cold = st0._replace(iterate=st0.iterate._replace(z=_MU0 / st0.iterate.s))
    zero = jnp.asarray(0)

    cap = _warm_cap(ctx.opt)

    def again(c: _Attempts):
        return c.warm & _undecided(ctx, c.state, cap)

    def body(c: _Attempts) -> _Attempts:
        restart = again(c)
        nxt = jax.lax.cond(restart, lambda: c.cold, lambda: step(ctx, c.state))
        return c._replace(state=nxt, warm=c.warm & ~restart,
                          it_before=jnp.where(restart, c.state.book.it, c.it_before),
                          n_mu_before=jnp.where(restart, c.state.book.n_mu, c.n_mu_before))

    return jax.lax.while_loop(lambda c: running(ctx, c.state) | again(c), body,
                              _Attempts(st0, jnp.asarray(warm, bool), cold, zero, zero))


def interior_point(nlp: NLP, x0, p, opt: SolverOptions, *, warm=False, polish: bool = True):
    """The traced interior-point solve from x0 (n,) (projected onto A a <= b) at params
    p: a Solution. warm (a bool, traced or not): x0 is the solution of a nearby problem;
    the multipliers start at 1 instead of on the central path, and an attempt that ends
    without a verdict is followed by a cold one from x0 (the counts are both attempts').
    polish=False: (Solution, LoopEnd) without the end-of-loop polish, for a caller that
    decides on the host whether to run :func:`polish_end` (its compile is then paid only
    by the solves that need it)."""
    ctx = context(nlp, p, opt)
    out = _attempts(ctx, x0, warm)
    sol, end = postprocess(ctx, out.state)
    sol = sol._replace(inner_iterations=sol.inner_iterations + out.it_before,
                       outer_iterations=sol.outer_iterations + out.n_mu_before)
    if not polish:
        return sol, end
    return jax.lax.cond(needs_polish(sol.status, sol.max_violation, opt),
                        lambda: _polish(ctx, end, sol), lambda: sol)


def polish_end(nlp: NLP, end: LoopEnd, sol: Solution, p, opt: SolverOptions) -> Solution:
    """The end-of-loop polish of ``interior_point(..., polish=False)``'s result, for a
    Solution that :func:`needs_polish`; what ``interior_point`` does in its program."""
    return _polish(context(nlp, p, opt), end, sol)
