"""A primal-dual interior-point method (IPOPT's algorithm, simplified) as one flat
``lax.while_loop``: the fast path of :func:`jrider.solver.solve` (``method="interior"``).

Scaled problem, as the augmented Lagrangian sees it but for a factor 2 (see "Objective
scale" below): f~ = 2 |r|^2 / J0 (J0 the cost at the projected start; the Solution's
cost_scale is J0 / 2), h = 0, and every inequality, nonlinear and affine, stacked as
c(x) = [g(x); A x - b] <= 0 with slacks s > 0, c + s = 0. For a barrier parameter mu the
loop takes Newton steps on the perturbed KKT conditions

    grad f~ + Jhᵀ y + Jcᵀ z = 0,    h = 0,    c + s = 0,    s z = mu

with the exact Hessian W of the Lagrangian (Gauss-Newton part plus the second order of
[r; h; g] weighted by [2 r / J0; y; z_g], :meth:`jrider.solver.nlp.NLP.hessian`). s and z are
eliminated (Sigma = z / s), leaving (W + Jcᵀ Sigma Jc + delta I) dx + Jhᵀ dy = rhs,
Jh dx = -h, solved by a Cholesky and a Schur complement on the equalities. delta is
IPOPT's inertia correction (0 if K + rho JhᵀJh factors; otherwise grown x8 from
delta_last / 3 until it does). The step length comes from IPOPT's filter line search on
(theta, phi) = (|h|_1 + |c + s|_1, f~ - mu sum(log s)): a trial is accepted if it lowers
one of them enough and no earlier iterate in the filter dominates it, or, near
feasibility along a descent direction, if it satisfies Armijo on phi. A rejected full
step first gets IPOPT's second-order correction. The fraction to the boundary keeps
max(0.01, mu) of each s and z. mu falls by IPOPT's monotone rule (x0.2, or to mu^1.5)
whenever the barrier problem's error is below 10 mu, and each fall empties the filter.

It stops when the scaled first-order residuals pass the augmented Lagrangian's strict
tests (stationarity, feasibility, |min(-c, z)| <= tol_complementarity), which is why mu
goes down to 1e-6 of the tolerances: a weakly active constraint has s and z both about
sqrt(mu). The tests are made with the iterate's multipliers and, at a feasible point
where those fail, with least-squares multipliers of the active set it points to (z > s):
near the end the barrier system is too ill-conditioned (Sigma ~ z^2 / mu) for its own
multipliers to meet the stationarity test while x no longer moves (seventh session: 7
of 16 log-uniform weightings at n_p = 8 stalled there; with the least-squares
certificate 15 of 16 converge, in fewer iterations).

Feasibility restoration (IPOPT's phase, in the augmented Lagrangian's form). When the
line search finds no acceptable step, the iterate enters the filter and the loop switches
to minimising the violation alone, v = |h|^2/2 + |g+|^2/2, by the augmented Lagrangian's
Levenberg-Marquardt steps (the affine limits kept by its QP; exact curvature of v, but
Gauss-Newton for the first _RESTO_GN steps of the second try below). It
returns to the barrier problem as soon as a point, with slacks s = max(-c, mu/100),
z = mu/s and y = 0, lowers theta to 1/100 of where the phase began and is acceptable to the
filter. If it stops above ``infeasible_violation`` (1e-3, the augmented Lagrangian's
threshold) at a stationary point of v, it tries once more from the start; a second stop
is the INFEASIBLE verdict at the lesser violation of the two (local infeasibility, as
IPOPT's). So the method decides by itself,
and ``method="auto"`` calls the augmented Lagrangian only where it gives no verdict
(STALLED: the restoration stopped between the tolerance and infeasible_violation;
MAX_ITERATIONS).

Two ends that are not verdicts (ninth session). A first restoration try that has not
returned after 100 steps is a crawl and starts again from the start, as a stationary one
does. A loop that stops undecided (STALLED, MAX_ITERATIONS) within 1e-4 of feasible ends
with the KKT-Newton polish (:mod:`jrider.solver.polish`) on the active set of the
least-squares certificate at its last point; in particular a line search that fails at
a feasible point, where fresh barrier multipliers only repeat the failure, now stops the
loop instead of cycling between one barrier iteration and one restoration step until the
cap. On the first 300 of 1024 log-uniform weightings at n_p = 8 the interior point alone
decides 300 (CONVERGED, 18 296 iterations in all) instead of 294 (2 STALLED, 4
MAX_ITERATIONS). Traced callers (jrider.sweep, solve under jit/vmap) keep the polish in
their program (a lax.cond); the untraced solve runs the loop without it
(``interior_point(..., polish=False)``) and compiles and runs :func:`polish_end` only
where :func:`needs_polish`, with bit-identical results (n_p = 8 member 105: same
Solution, every leaf). Lowering + compile of the loop's program, side by side in one
process (tenth session, 2-core CPU, median of 2, a machine about 2x slower than the
ninth session's): n_p = 4, 64.2 s with the polish and 51.9 s without; the polish as its
own program 14.6 s, compiled only by solves that need it, not by the CLI's default
(INFEASIBLE).
The return test uses the violation |h|_1 + |c+|_1 itself: theta at the returned slacks
s = max(-c, mu/100) also counts mu/100 for every constraint within mu/100 of active, a
floor that a point with several active constraints never gets under.

Measured on the trot from a = 0 (2-core CPU, eighth session): n_p = 8, 65 Newton
iterations (no restoration), 6 barrier decreases, J = 976 905.05 (IPOPT from the same
start: 59 iterations, 996 381), 0.3 s warm, about 20 s compile. n_p = 12 (90
parameters): 101 iterations, then one restoration of 40 steps (before it existed, the
method stalled there), 179 iterations in all, J = 982 327.53, about 2-3 s (IPOPT: 116
iterations, 962 073, 4.8 s). Most of the first 101 are short steps: at mu = 0.1 the
fraction to the boundary cuts every step to 1e-5-1e-2 while theta, mostly the
equalities, hardly falls (IPOPT's own trace has such steps too). The
thesis default (n_p = 4): INFEASIBLE after 170 iterations, violation 0.53, about 0.2 s
(IPOPT: Infeasible_Problem_Detected at 1.04, 0.35 s).

Why 1/100 and not IPOPT's 0.9: at 0.9 the barrier problem resumed from a point only just
acceptable and its steps were cut short again for another hundred iterations (n_p = 12,
default weights and 5 log-uniform weightings: 5 of 6 converged in 1940 iterations; at 1/100,
6 of 6 in 1056; at 1/1000, the default weights hit the cap, the restored point's slacks
being too close to their bounds for the barrier problem). The n_p = 8 trot and its 16
log-uniform weightings take the same iterations either way.

Objective scale (tenth session). The weight of the barrier against the objective decides
which local optimum the central path leads to. IPOPT's gradient-based scaling makes its
objective 22-365x larger than |r|^2 / J0 on the n_p = 8 trot, and IPOPT from a = 0
reaches lower optima than this method did at |r|^2 / J0 (median +21 % on the first 32
log-uniform weightings); given |r|^2 / J0 itself (nlp_scaling_method none,
obj_scaling_factor 1/J0), IPOPT lands on the same higher optima (+22 % on 8 of them).
Factor c in f~ = c |r|^2 / J0, interior point alone from a = 0, log-uniform weightings
0-63 at n_p = 8 (objective against IPOPT's from the same start; iterations in all):

    c = 1: 33/64 no higher than IPOPT, mean +2.6 %, 31 more than 5 % higher, 4368 its
    c = 2: 52/64,                      mean -3.0 %, 11,                        4196 its
    c = 3: 46/64,                      mean -1.8 %, 15,                        5063 its
    c = 5: 42/64,                      mean -0.9 %, 17, 11 148 its (3 MAX_ITERATIONS, 1 STALLED)

and on weightings 64-127, held out (IPOPT solved 55 of them and reported
Infeasible_Problem_Detected on 9; this method converged on all 64 at either c):

    c = 1: 29/55 no higher than IPOPT, mean +2.2 %,  25 more than 5 % higher, 3748 its (64)
    c = 2: 39/55,                      mean -0.25 %, 15,                        3999 its (64)

The defaults keep their optima (n_p = 4 INFEASIBLE at 0.528, 170 iterations; n_p = 8 J =
976 905.05 in 50 iterations instead of 65; n_p = 12 J = 982 327.53 in 182 instead of
184). IPOPT's own scaling (c of 22-365) gave other, mostly higher, optima here and 2-3x
the iterations, and the dependence is not monotone (the ninth session: mu0 = 0.03 was
worse than both 0.1 and 0.01), so c = 2 is a measured choice, not a rule.

Two details that mattered on the trot. (1) The inequality multipliers z weight the
constraint Hessians, and they move with the primal step length (min(alpha, alpha_z)):
with IPOPT's separate full dual step they jumped after the tiny first steps from a = 0,
the Hessian turned indefinite and the inertia correction grew to 1e13. (2) The inertia
test is on the null space of the equalities (Cholesky of K + rho JhᵀJh), as IPOPT's is,
not on the whole space: asking K itself to be positive definite added corrections that
the 14 equalities make unnecessary, and the solve diverged.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.solver.inner import ALData, gain_ratio, max_step, nielsen_update, phi_value, propose, second_order_weights
from jrider.solver.nlp import NLP
from jrider.solver.options import SolverOptions
from jrider.solver.outer import feasibility, project_start, sizes
from jrider.solver.polish import kkt_polish
from jrider.solver.result import KKT, Solution, Status

_DEBUG = False
_FILTER = 64      # filter entries kept
_MU0 = 0.1        # first barrier parameter (IPOPT's)
_PUSH = 1e-2      # slacks start at least this far inside, relative (IPOPT's bound_push)
_RESTORED = 1e-2  # the restoration returns once theta is below this times its start
_RESTO_CRAWL = 100  # steps of a first restoration try before it starts again from the start
_RESTO_GN = 20    # Gauss-Newton steps of the second restoration try before exact curvature
_POLISH_FROM = 1e-4  # an undecided end this close to feasible is polished (kkt_polish)
_OBJECTIVE_SCALE = 2.0  # f~ = 2 |r|^2 / J0: the barrier's weight against the objective (module doc)


class IPState(NamedTuple):
    x: jax.Array        # (n,)
    s: jax.Array        # (nc,) slacks of c(x) + s = 0, > 0
    y: jax.Array        # (ne,) equality multipliers (scaled problem)
    z: jax.Array        # (nc,) inequality multipliers, > 0
    mu: jax.Array       # barrier parameter
    filt: jax.Array     # (K, 2) filter entries (theta, barrier objective); +inf: empty
    filt_k: jax.Array   # next filter slot (a ring: the oldest entry goes first)
    theta_lim: jax.Array  # (theta_min, theta_max) of the filter, from theta at the start
    delta: jax.Array    # last inertia correction (0 if none was needed)
    resto: jax.Array    # in the feasibility restoration phase
    theta_r: jax.Array  # theta where the restoration began
    tau_r: jax.Array    # relative LM damping of the restoration (-1: initial)
    resto_try: jax.Array  # 0: from where the line search failed; 1: from the start
    resto_it0: jax.Array  # iteration at which the current try began
    x_start: jax.Array  # (n,) the projected start
    best_x: jax.Array   # (n,) least-violation point of the restorations
    best_feas: jax.Array
    infeasible: jax.Array  # both restorations stopped at stationary points of the violation
    inv_J0: jax.Array
    it: jax.Array       # Newton iterations
    n_mu: jax.Array     # barrier decreases
    converged: jax.Array
    failed: jax.Array   # line search or factorisation failure, non-finite values
    finite: jax.Array   # the values at x are finite
    # first-order residuals at x (the strict tests), for the Solution
    stat: jax.Array
    feas: jax.Array
    comp: jax.Array


class LoopEnd(NamedTuple):
    """What the end-of-loop polish reads of the loop's last state."""
    x: jax.Array
    s: jax.Array
    y: jax.Array
    z: jax.Array
    inv_J0: jax.Array


def needs_polish(status, max_violation, opt: SolverOptions):
    """Whether a loop's end is polished: undecided (STALLED, MAX_ITERATIONS) within
    _POLISH_FROM of feasible. Works on numpy and traced jax arrays."""
    undecided = (status == int(Status.STALLED)) | (status == int(Status.MAX_ITERATIONS))
    return undecided & (max_violation <= _POLISH_FROM) & (opt.kkt_newton_steps > 0)


def interior_point(nlp: NLP, x0, p, opt: SolverOptions, *, polish: bool = True):
    """The traced interior-point solve from x0 (projected onto A a <= b) at params p: a
    Solution. polish=False: (Solution, LoopEnd) without the end-of-loop polish, for a
    caller that decides on the host whether to run :func:`polish_end` (its compile is
    then paid only by the solves that need it)."""
    start, body, cond, finish, polish_fn = _machine(nlp, p, opt)
    sol, end = finish(jax.lax.while_loop(cond, body, start(x0)))
    if not polish:
        return sol, end
    return jax.lax.cond(needs_polish(sol.status, sol.max_violation, opt),
                        lambda: polish_fn(end, sol), lambda: sol)


def polish_end(nlp: NLP, end: LoopEnd, sol: Solution, p, opt: SolverOptions) -> Solution:
    """The end-of-loop polish of ``interior_point(..., polish=False)``'s result, for a
    Solution that :func:`needs_polish`; what ``interior_point`` does in its program."""
    return _machine(nlp, p, opt)[4](end, sol)


def _machine(nlp: NLP, p, opt: SolverOptions):
    """(start(x0) -> IPState, body, cond, finish(IPState) -> (Solution, LoopEnd),
    polish(LoopEnd, Solution) -> Solution)."""
    dt = jnp.float64
    sz = sizes(nlp, p)
    n, m, ne, ni, nl = sz
    nc = ni + nl
    A_np = None if nl == 0 else np.asarray(nlp.linear_A, np.float64)
    A = jnp.zeros((0, n), dt) if nl == 0 else jnp.asarray(A_np)
    b = jnp.zeros((0,), dt) if nl == 0 else jnp.ravel(jnp.asarray(nlp.linear_b(p), dt))
    F_fn = lambda a: nlp.stack(a, p)
    # evaluations outside the iteration's main path: the compact form (each call site is
    # compiled separately; the compact form compiles in a fraction of the time)
    F_rare = lambda a: nlp.stack_compact(a, p)
    tol_s, tol_f, tol_c = opt.tol_stationarity, opt.tol_feasibility, opt.tol_complementarity
    mu_min = 1e-6 * min(tol_c, tol_f)
    kappa_sigma = 1e10

    def split(F, x):
        r, h, g = F[:m], F[m:m + ne], F[m + ne:]
        c = jnp.concatenate([g, A @ x - b])
        return r, h, c

    def measures(F, x, s, mu, inv_J0):
        """(theta, barrier objective): the filter's two measures at (x, s)."""
        r, h, c = split(F, x)
        theta = jnp.sum(jnp.abs(h)) + jnp.sum(jnp.abs(c + s))
        return theta, inv_J0 * jnp.sum(r * r) - mu * jnp.sum(jnp.log(s))

    def dominated(filt, th, ph):
        """Whether an earlier iterate in the filter (K, 2) dominates (theta, phi)."""
        return jnp.any((th >= filt[:, 0]) & (ph >= filt[:, 1]))

    def dual_tests(grad_f, r_d, c, z):
        """(stationarity, complementarity) of the strict tests, for the multipliers z
        that give the Lagrangian's gradient r_d."""
        scale = jnp.maximum(1.0, jnp.max(jnp.abs(grad_f), initial=0.0))
        stat = jnp.max(jnp.abs(r_d), initial=0.0) / scale
        return stat, jnp.max(jnp.abs(jnp.minimum(-c, z)), initial=0.0)

    def residuals(F, JF, x, s, y, z, inv_J0):
        r, h, c = split(F, x)
        Jr, Jh = JF[:m], JF[m:m + ne]
        Jc = jnp.concatenate([JF[m + ne:], A])
        grad_f = 2.0 * inv_J0 * (Jr.T @ r)
        r_d = grad_f + Jh.T @ y + Jc.T @ z
        stat, comp = dual_tests(grad_f, r_d, c, z)
        feas = feasibility(F, x, A, b, sz)
        return r, h, c, Jr, Jh, Jc, grad_f, r_d, stat, feas, comp

    def barrier_error(stat, h, c, s, z, mu):
        prim = jnp.maximum(jnp.max(jnp.abs(h), initial=0.0),
                           jnp.max(jnp.abs(c + s), initial=0.0))
        return jnp.maximum(jnp.maximum(stat, prim), jnp.max(jnp.abs(s * z - mu), initial=0.0))

    def start(x0):
        x0, lin_ok = project_start(x0, A_np, b, sz, opt)     # False: A a <= b inconsistent
        F = F_rare(x0)
        r, h, c = split(F, x0)
        J = jnp.sum(r * r)
        inv_J0 = _OBJECTIVE_SCALE / jnp.where(J > 0, J, 1.0)
        # slacks pushed into the interior as IPOPT does (bound_push 1e-2)
        s0 = jnp.maximum(-c, _PUSH * jnp.maximum(1.0, jnp.abs(c)))
        z0 = _MU0 / s0          # centred: s z = mu0
        inf = jnp.asarray(jnp.inf, dt)
        ok = jnp.all(jnp.isfinite(F))
        theta0 = jnp.sum(jnp.abs(h)) + jnp.sum(jnp.abs(c + s0))
        lim = jnp.stack([1e-4, 1e4]) * jnp.maximum(1.0, theta0)
        return IPState(x0, s0, jnp.zeros((ne,), dt), z0, jnp.asarray(_MU0, dt),
                       jnp.full((_FILTER, 2), jnp.inf, dt), jnp.asarray(0), lim,
                       jnp.asarray(0.0, dt), jnp.asarray(False), inf, jnp.asarray(-1.0, dt),
                       jnp.asarray(0), jnp.asarray(0), x0, x0, inf, ~lin_ok, inv_J0,
                       jnp.asarray(0), jnp.asarray(0), jnp.asarray(False), ~ok | ~lin_ok, ok, inf,
                       jnp.where(lin_ok, inf, feasibility(F, x0, A, b, sz)), inf)

    def factor(K, delta_last, w_scale):
        """(Cholesky of K + delta I, delta, ok): IPOPT's inertia-correction schedule. A
        factor with a squared pivot below 1e-10 w_scale (the Hessian's largest diagonal
        entry, at least 1) counts as failed: a numerically singular K gives no usable
        step. (Not relative to K's own diagonal, whose barrier terms z/s grow without bound
        as mu -> 0 while the null-space curvature stays that of the Hessian.)"""
        eye = jnp.eye(n, dtype=dt)
        big = jnp.maximum(jnp.max(jnp.abs(jnp.diag(K))), 1e-300)

        def chol(d):
            L = jnp.linalg.cholesky(K + d * eye)
            ok = jnp.all(jnp.isfinite(L)) & (jnp.min(jnp.diag(L)) ** 2 > 1e-10 * w_scale)
            return L, ok

        L0, ok0 = chol(0.0)
        d_first = jnp.where(delta_last > 0, jnp.maximum(1e-20, delta_last / 3.0),
                            1e-4 * jnp.minimum(big, 1.0))
        grow = jnp.where(delta_last > 0, 8.0, 100.0)

        def cond(c):
            return ~c[2] & (c[1] < 1e40 * big)

        def body(c):
            _, d, _ = c
            d = d * grow
            L, ok = chol(d)
            return L, d, ok

        def search():
            L1, ok1 = chol(d_first)
            return jax.lax.while_loop(cond, body, (L1, d_first, ok1))

        return jax.lax.cond(ok0, lambda: (L0, jnp.asarray(0.0, dt), ok0), search)

    def step(st: IPState, F, res, H):
        """One Newton iteration from st.x, where F, the residuals ``res`` and H = W +
        Jgᵀ Sigma_g Jg are (W the Lagrangian's Hessian, Gauss-Newton part included;
        Sigma_g = z / s of the nonlinear inequalities g)."""
        x, s, y, z, mu = st.x, st.s, st.y, st.z, st.mu
        r, h, c, Jr, Jh, Jc, grad_f, r_d, stat, feas, comp = res
        # barrier decreases (several in one iteration if the error allows)
        n_mu = st.n_mu
        for _ in range(4):
            dec = (barrier_error(stat, h, c, s, z, mu) <= 10.0 * mu) & (mu > mu_min)
            mu = jnp.where(dec, jnp.maximum(mu_min, jnp.minimum(0.2 * mu, mu ** 1.5)), mu)
            n_mu = n_mu + dec
        tau = jnp.maximum(0.99, 1.0 - mu)
        H = 0.5 * (H + H.T)
        Sigma = z / s
        # W + Jcᵀ Sigma Jc: the g rows' part came with H (from nlp.derivatives), the
        # affine rows' is added here
        K = H + A.T @ (Sigma[ni:, None] * A)
        diag_W = jnp.diag(H) - jnp.sum(Sigma[:ni, None] * Jc[:ni] ** 2, axis=0)
        if ne:
            # K + rho JhᵀJh is positive definite iff K is on the null space of Jh (for rho
            # large enough): the inertia IPOPT asks for, tested by one Cholesky; the
            # Newton step is the same (rhs shifted by -rho Jhᵀ h, as Jh dx = -h)
            JhJh = Jh.T @ Jh
            rho = 1e2 * jnp.maximum(jnp.max(jnp.abs(jnp.diag(K))), 1.0) / jnp.maximum(
                jnp.max(jnp.diag(JhJh)), 1e-300)
            K = K + rho * JhJh
        w_scale = jnp.maximum(jnp.max(jnp.abs(diag_W)), 1.0)
        L, delta, fac_ok = factor(K, st.delta, w_scale)
        r_p = c + s
        r_c = mu - s * z

        def system(L):
            """(L, K^-1 Jhᵀ, Schur complement on the equalities) for a factor L of K."""
            if not ne:
                return L, jnp.zeros((n, 0), dt), jnp.zeros((0, 0), dt)
            KiJ = jax.scipy.linalg.cho_solve((L, True), Jh.T)          # (n, ne)
            return L, KiJ, Jh @ KiJ + 1e-12 * jnp.eye(ne, dtype=dt)

        def direction(sysm, r_p, h):
            """(dx, dy, ds, dz) of the Newton system for primal residuals (r_p, h)."""
            L, KiJ, Mschur = sysm
            solve_K = lambda v: jax.scipy.linalg.cho_solve((L, True), v)
            rhs = -r_d - Jc.T @ ((r_c + z * r_p) / s)
            if ne:
                u = solve_K(rhs - rho * (Jh.T @ h))
                dy = jnp.linalg.solve(Mschur, Jh @ u + h)
                dx = u - KiJ @ dy
            else:
                dy = jnp.zeros((0,), dt)
                dx = solve_K(rhs)
            ds = -r_p - Jc @ dx
            return dx, dy, ds, (r_c - z * ds) / s

        sysm = system(L)
        dx, dy, ds, dz = direction(sysm, r_p, h)
        a_max = max_step(s, ds, tau)
        a_z = max_step(z, dz, tau)
        # filter line search (Waechter & Biegler 2006): a trial is acceptable if it lowers
        # the violation theta or the barrier objective enough and is not dominated by an
        # earlier iterate; near feasibility with a descent direction, Armijo on the
        # barrier objective instead ("f-type" steps, which do not enter the filter)
        filt = jnp.where(n_mu > st.n_mu, jnp.inf, st.filt)       # new mu: empty filter
        theta0, phib0 = measures(F, x, s, mu, st.inv_J0)
        dphi = grad_f @ dx - mu * jnp.sum(ds / s)
        theta_min, theta_max = st.theta_lim[0], st.theta_lim[1]
        switching = (dphi < 0)

        def acceptable(alpha, th, ph):
            f_type = switching & (alpha * (-dphi) ** 2.3 > theta0 ** 1.1) & (theta0 <= theta_min)
            armijo = ph <= phib0 + 1e-4 * alpha * dphi
            suff = (th <= (1.0 - 1e-5) * theta0) | (ph <= phib0 - 1e-8 * theta0)
            ok = (jnp.where(f_type, armijo, suff) & ~dominated(filt, th, ph) & (th <= theta_max)
                  & jnp.isfinite(th) & jnp.isfinite(ph))
            return ok, f_type

        def trial(alpha):
            xt, stt = x + alpha * dx, s + alpha * ds
            Ft = F_fn(xt)
            th, ph = measures(Ft, xt, stt, mu, st.inv_J0)
            return Ft, xt, stt, th, ph

        F1, xt, stt, th1, ph1 = trial(a_max)
        full, ftype1 = acceptable(a_max, th1, ph1)

        def soc():
            """IPOPT's second-order correction of a rejected full step: the same system,
            the constraint residuals replaced by their values at the trial point (the
            curvature a linearisation misses, the Maratos effect)."""
            _, h1, c1 = split(F1, xt)
            dx2, dy2, ds2, dz2 = direction(sysm, a_max * r_p + (c1 + stt), a_max * h + h1)
            a2 = max_step(s, ds2, tau)
            x2, s2 = x + a2 * dx2, s + a2 * ds2
            th2, ph2 = measures(F_fn(x2), x2, s2, mu, st.inv_J0)
            ok2, ft2 = acceptable(a_max, th2, ph2)
            return ok2, ft2, x2, s2, y + a2 * dy2, z + max_step(z, dz2, tau) * dz2

        no_soc = lambda: (jnp.asarray(False), jnp.asarray(False), x, s, y, z)
        soc_ok, ftype2, x_soc, s_soc, y_soc, z_soc = jax.lax.cond(
            full | (th1 < theta0), no_soc, soc)

        def ls_cond(c):
            alpha, ok, _ = c
            return ~ok & (alpha > 1e-12)

        def ls_body(c):
            alpha = 0.5 * c[0]
            _, _, _, th, ph = trial(alpha)
            return (alpha,) + acceptable(alpha, th, ph)

        alpha, ok, f_type = jax.lax.while_loop(
            ls_cond, ls_body, (a_max, full | soc_ok, jnp.where(soc_ok, ftype2, ftype1)))
        # theta-type steps enter the filter
        filt = jnp.where(f_type, filt, filt.at[st.filt_k].set(
            jnp.stack([(1.0 - 1e-5) * theta0, phib0 - 1e-8 * theta0])))
        filt_k = jnp.where(f_type, st.filt_k, (st.filt_k + 1) % filt.shape[0])
        ls_ok = ok & fac_ok
        if _DEBUG:
            jax.debug.print("mu {m} |dx| {a} amax {b} az {c} theta {d} th1 {e} phib {f} ph1 {g} "
                            "dphi {h} soc {i} ftype {j} alpha {k} ok {l}",
                            m=mu, a=jnp.max(jnp.abs(dx)), b=a_max, c=a_z, d=theta0, e=th1, f=phib0,
                            g=ph1, h=dphi, i=soc_ok, j=f_type, k=alpha, l=ls_ok)
        x_n = jnp.where(soc_ok, x_soc, x + alpha * dx)
        s_n = jnp.where(soc_ok, s_soc, s + alpha * ds)
        z_n = jnp.where(soc_ok, z_soc, z + jnp.minimum(alpha, a_z) * dz)
        z_n = jnp.clip(z_n, mu / (kappa_sigma * s_n), kappa_sigma * mu / s_n)
        # y is free (no fraction to the boundary): opt.interior_dual_step "full" moves it
        # by the whole Newton step, IPOPT's alpha_for_y=full (more robust from random
        # starts, other optima from a = 0: SolverOptions)
        alpha_y = 1.0 if opt.interior_dual_step == "full" else alpha
        y_n = jnp.where(soc_ok, y_soc, y + alpha_y * dy)
        new = st._replace(x=x_n, s=s_n, y=y_n, z=z_n, mu=mu, filt=filt, filt_k=filt_k,
                          delta=delta,
                          it=st.it + 1, n_mu=n_mu, stat=stat, feas=feas, comp=comp)
        # no acceptable step: the restoration phase, from here, with this iterate in the
        # filter (IPOPT's), at the barrier parameter of this iteration
        fail_filt = st.filt.at[st.filt_k].set(jnp.stack([theta0, phib0]))
        enter = st._replace(mu=mu, n_mu=n_mu, resto=jnp.asarray(True), theta_r=theta0,
                            tau_r=jnp.asarray(-1.0, dt), filt=fail_filt,
                            filt_k=(st.filt_k + 1) % filt.shape[0],
                            stat=stat, feas=feas, comp=comp, it=st.it + 1,
                            resto_it0=st.it + 1)
        return jax.tree.map(lambda a, o: jnp.where(ls_ok, a, o), new, enter)

    k_act = min(nc, n)

    def certify(res, s, z):
        """(passed, y, z, stat, comp): the strict tests with least-squares multipliers on
        the active set the iterate points to (z > s; the k_act = min(nc, n) with the
        largest z / s), the others zero. Near the end s ~ mu / z makes the barrier
        system too ill-conditioned for its own multipliers to meet the stationarity test
        (they stall at ~1e-7 on the trot while x no longer moves); the active set's
        least-squares problem is well conditioned, and x is certified as it stands."""
        r, h, c, Jr, Jh, Jc, grad_f, r_d, stat, feas, comp = res
        score = jnp.where(z > s, z / s, 0.0)
        top, idx = jax.lax.top_k(score, k_act)
        on = top > 0
        M = jnp.concatenate([Jh, Jc[idx] * on[:, None]]).T          # (n, ne + k_act)
        lam = jnp.linalg.lstsq(M, -grad_f)[0]
        y_ls = lam[:ne]
        z_ls = jnp.zeros((nc,), dt).at[idx].set(jnp.where(on, lam[ne:], 0.0))
        stat_ls, comp_ls = dual_tests(grad_f, grad_f + Jh.T @ y_ls + Jc.T @ z_ls, c, z_ls)
        ok = (stat_ls <= tol_s) & (comp_ls <= tol_c) & jnp.all(jnp.isfinite(lam))
        if _DEBUG:
            jax.debug.print("certify: stat {a} comp {b} n_on {c} stat_ip {d} comp_ip {e} minz {f}",
                            a=stat_ls, b=comp_ls, c=jnp.sum(on), d=stat, e=comp, f=jnp.min(lam[ne:]))
        return ok, y_ls, z_ls, stat_ls, comp_ls

    no_al = ALData(jnp.zeros((ne,), dt), jnp.zeros((ni,), dt), jnp.ones((ne,), dt),
                   jnp.ones((ni,), dt), jnp.asarray(0.0, dt), b)

    def restore(st: IPState, F, JF, finite, S):
        """One step of the feasibility restoration: the augmented Lagrangian's
        Levenberg-Marquardt step (:func:`jrider.solver.inner.propose`: Newton on the first
        try; on the second, Gauss-Newton for _RESTO_GN steps, then Newton) on the
        violation alone, v = |h|^2/2 +
        |g+|^2/2 (no objective, no multipliers, unit penalties), the affine limits kept by
        its QP; its damping grown until v falls. The phase returns
        to the barrier problem when the point, with slacks s = max(-c, mu/100), has
        theta <= _RESTORED theta_r (theta where it began) and is acceptable to the filter.
        Stopped above ``infeasible_violation`` at a stationary point of v (or where no
        step lowers v by more than rounding), it tries once more from the start, as the
        augmented Lagrangian does; if that also stops, the verdict is INFEASIBLE at the
        least-violation point of the two (local infeasibility)."""
        x, mu = st.x, st.mu
        lin_viol = lambda x: jnp.max(A @ x - b, initial=0.0)
        # From where the line search failed: Newton on v (S: its exact curvature's
        # second-order part, made positive definite by propose), which at an infeasible
        # point, where [h; g+] stays large, converges where Gauss-Newton crawls. From the
        # start: Gauss-Newton, as the augmented Lagrangian's restoration. Newton from a = 0
        # ends at the same local minimum of v (0.027) for every weighting of the n_p = 8
        # trot, Gauss-Newton at v = 0: with Newton in both tries, 5 of the first 300 of
        # 1024 log-uniform weightings were declared INFEASIBLE (the seventh session's
        # augmented Lagrangian converged all 1024); with this, none. But Gauss-Newton
        # converges only linearly to a stationary point of v > 0, and a verdict needs
        # one: on the thesis default (n_p = 4) the second try took 136 steps to stop.
        # So it takes Newton's steps after its first _RESTO_GN, away from a = 0 (twelfth
        # session): 29 steps there, 154 -> 47 iterations in all, the same verdict and
        # violation on 64 of 64 log-uniform weightings (9 856 -> 3 008 iterations); at
        # n_p = 8, 1024 of 1024 weightings end as before, and with every restoration
        # forced into the second try after one step (_RESTO_CRAWL = 1), 254 of 256 end
        # as before and none is INFEASIBLE (one MAX_ITERATIONS instead of STALLED, one
        # converged 2 % lower).
        curvature = lambda x, F: S          # zero for Gauss-Newton steps (see body)
        prop = lambda tau: propose(x, F, JF, tau, no_al, A=A_np, m=m, ne=ne,
                                   qp_max_iter=opt.qp_max_iter, qp_tol=opt.qp_tol,
                                   ni=ni, kinks_in_qp=True, ineq_pairs=nlp.inequality_pairs,
                                   curvature=curvature)

        def attempt(tau):
            pr = prop(tau)
            xt = x + jnp.where(jnp.isfinite(pr.d), pr.d, 0.0)
            Ft = F_rare(xt)
            vt = phi_value(Ft, no_al, m, ne)
            gain, pred = gain_ratio(pr, vt)
            ok = jnp.all(jnp.isfinite(pr.d)) & jnp.isfinite(vt) & (
                ((pred > 0) & (gain > 1e-4))
                # a step onto the affine limits (the barrier iterates need not keep them)
                # is taken even where it raises v: the phase works inside them
                | ((lin_viol(x) > tol_f) & (lin_viol(xt) <= tol_f)))
            return pr, xt, Ft, vt, gain, ok

        def lm_cond(cr):
            return ~cr[-1] & (cr[0] < 1e16)

        def lm_body(cr):
            tau, nielsen = nielsen_update(cr[0], cr[1], False, 0.0)
            return (tau, nielsen) + attempt(tau)

        tau0 = jnp.where(st.tau_r > 0, st.tau_r, opt.damping_init)
        tau, nielsen, pr, xt, Ft, vt, gain, ok = jax.lax.while_loop(
            lm_cond, lm_body, (tau0, jnp.asarray(2.0, dt)) + attempt(tau0))
        tau_n, _ = nielsen_update(tau, nielsen, True, gain)
        v = pr.phi
        x_n = jnp.where(ok, xt, x)
        F_n = jnp.where(ok, Ft, F)
        _, h_n, c_n = split(F_n, x_n)
        s_n = jnp.maximum(-c_n, 1e-2 * mu)
        th, ph = measures(F_n, x_n, s_n, mu, st.inv_J0)
        # the violation itself, for the return test: theta at s_n also counts c + s_n =
        # mu/100 for every constraint within mu/100 of active, a floor that a point with
        # several active constraints never gets under (n_p = 8 weighting 38: theta 2.7e-3
        # at |h| ~ 5e-8, against 6.5e-4 to return; the phase then stalled)
        th_v = jnp.sum(jnp.abs(h_n)) + jnp.sum(jnp.maximum(c_n, 0.0))
        feas_n = feasibility(F_n, x_n, A, b, sz)
        # stationary: no step lowers v by more than rounding, or v's projected gradient
        # (the QP's affine multipliers included) vanishes
        stationary = finite & ((~ok) | (v - vt <= 1e-12 * v) | (pr.stat <= tol_s))
        stuck = stationary & (feas_n > opt.infeasible_violation)
        # stopped at or below infeasible_violation but above the tolerance: a precision
        # limit (v ~ 1e-16 is rounding) or a shallow local minimum of v, not a verdict (as
        # in the augmented Lagrangian): STALLED, and "auto" asks the augmented Lagrangian
        undecided = stationary & (feas_n <= opt.infeasible_violation) & (feas_n > tol_f)
        # Entered at a feasible point, where the line search failed because the barrier
        # problem's own multipliers no longer give a usable step (x nearly stationary):
        # returning with fresh multipliers only repeated the failure (n_p = 8, 3 of the
        # first 300 log-uniform weightings: one barrier iteration and one restoration
        # step in turn until the cap). It ends the loop as STALLED, and the KKT-Newton
        # polish (interior_point) tries to certify the point. Entered infeasible and
        # feasible now, it returns to the barrier problem, acceptable or not.
        feasible_here = stationary & (feas_n <= tol_f)
        done_feasible = feasible_here & (st.feas <= tol_f)
        back = finite & ~done_feasible & (
            (ok & (th_v <= _RESTORED * st.theta_r) & ~dominated(st.filt, th, ph)) | feasible_here)
        better = feas_n < st.best_feas
        best_x = jnp.where(better, x_n, st.best_x)
        best_feas = jnp.minimum(feas_n, st.best_feas)
        # A first try that has not returned after _RESTO_CRAWL steps crawls (damping ~1e8,
        # v falling by 1e-11 of itself per step: n_p = 8 weightings 38 and 202, 250-380
        # steps): it goes on from the start, as a stationary one would. Not the second
        # try: a verdict needs a stationary point.
        crawl = (st.resto_try == 0) & (st.it + 1 - st.resto_it0 >= _RESTO_CRAWL)
        again = (stuck | crawl) & (st.resto_try == 0) & ~back
        verdict = stuck & (st.resto_try == 1)
        if _DEBUG:
            jax.debug.print("resto {t}: v {a} vt {b} tau {c} gain {d} th {e} theta_r {f} back {g} "
                            "stuck {h} stat {i}", t=st.resto_try, a=v, b=vt, c=tau, d=gain, e=th,
                            f=st.theta_r, g=back, h=stuck, i=pr.stat)
        out = st._replace(x=jnp.where(again, st.x_start, jnp.where(verdict, best_x, x_n)),
                          tau_r=jnp.where(again, -1.0, tau_n), it=st.it + 1,
                          resto_it0=jnp.where(again, st.it + 1, st.resto_it0),
                          resto_try=st.resto_try + again, best_x=best_x, best_feas=best_feas,
                          infeasible=verdict,
                          failed=verdict | undecided | done_feasible | ~finite,
                          finite=finite,
                          feas=jnp.where(verdict, best_feas, jnp.where(done_feasible, feas_n, st.feas)))
        returned = out._replace(s=s_n, z=jnp.clip(mu / s_n, 0.0, 1e3), y=jnp.zeros_like(st.y),
                                resto=jnp.asarray(False), resto_try=jnp.asarray(0),
                                delta=jnp.asarray(0.0, dt))
        return jax.tree.map(lambda a, o: jnp.where(back, a, o), returned, out)

    def body(st: IPState) -> IPState:
        # (the second restoration try's first _RESTO_GN steps are Gauss-Newton: no
        # second-order part)
        gauss_newton = st.resto & (st.resto_try == 1) & (st.it - st.resto_it0 < _RESTO_GN)

        def weights(F):
            """(w, d) of nlp.derivatives: w weights the second order, of the Lagrangian or
            (restoring) of the violation; d the Gram part JFᵀ diag(d) JF, which the
            barrier iteration's matrix takes: 2/J0 on the residuals, z/s on the
            nonlinear inequalities (none for the restoration, which builds its own)."""
            w = jnp.where(st.resto, second_order_weights(F, no_al, m, ne),
                          jnp.concatenate([2.0 * st.inv_J0 * F[:m], st.y, st.z[:ni]]))
            w = jnp.where(gauss_newton, 0.0, w)
            d = jnp.concatenate([jnp.full((m,), 2.0 * st.inv_J0), jnp.zeros((ne,), dt),
                                 st.z[:ni] / st.s[:ni]])
            return jax.lax.stop_gradient(w), jnp.where(st.resto, 0.0, d)

        # one call site for both phases (each call site compiles on its own)
        F, JF, H = nlp.derivatives(st.x, p, weights)
        finite = jnp.all(jnp.isfinite(F)) & jnp.all(jnp.isfinite(JF))
        return jax.lax.cond(st.resto, lambda: restore(st, F, JF, finite, H),
                            lambda: optimise(st, F, JF, finite, H))

    def optimise(st: IPState, F, JF, finite, H) -> IPState:
        res = residuals(F, JF, st.x, st.s, st.y, st.z, st.inv_J0)
        stat, feas, comp = res[-3:]
        conv = (stat <= tol_s) & (feas <= tol_f) & (comp <= tol_c)
        here = st._replace(stat=stat, feas=feas, comp=comp, converged=conv & finite,
                           failed=~finite, finite=finite)
        if nc:
            fail = lambda: (jnp.asarray(False), st.y, st.z, stat, comp)
            ok_ls, y_ls, z_ls, stat_ls, comp_ls = jax.lax.cond(
                ~conv & finite & (feas <= tol_f), lambda: certify(res, st.s, st.z), fail)
            here = jax.tree.map(
                lambda a, o: jnp.where(ok_ls, a, o),
                here._replace(y=y_ls, z=jnp.maximum(z_ls, 0.0), stat=stat_ls, comp=comp_ls,
                              converged=jnp.asarray(True)), here)
            conv = conv | ok_ls
        return jax.lax.cond(conv | ~finite, lambda: here, lambda: step(here, F, res, H))

    def cond(st: IPState):
        return ~st.converged & ~st.failed & (st.it < opt.interior_max_iter)

    def finish(st: IPState) -> Solution:
        F = F_rare(st.x)
        r, h, c = split(F, st.x)
        J0 = 1.0 / st.inv_J0
        # strict first-order test at the final point (the loop's last residuals are at st.x
        # when it stopped on its test; after the cap they are one step behind)
        sol = Solution(
            params=st.x, objective=jnp.sum(r * r), residual=r,
            multipliers_eq=J0 * st.y, multipliers_ineq=J0 * st.z[:ni],
            multipliers_linear=J0 * st.z[ni:],
            max_violation=jnp.maximum(st.feas, 0.0), kkt=KKT(st.stat, st.feas, st.comp),
            active_ineq=(c[:ni] >= -opt.active_tol) | (st.z[:ni] > st.s[:ni]),
            active_linear=(c[ni:] >= -opt.active_tol) | (st.z[ni:] > st.s[ni:]),
            cost_scale=J0, outer_iterations=st.n_mu, inner_iterations=st.it,
            status=jnp.where(st.converged, int(Status.CONVERGED),
                             jnp.where(~st.finite, int(Status.NON_FINITE),
                             jnp.where(st.infeasible, int(Status.INFEASIBLE),
                                       jnp.where(st.failed, int(Status.STALLED),
                                                 int(Status.MAX_ITERATIONS))))))
        return sol, LoopEnd(st.x, st.s, st.y, st.z, st.inv_J0)

    def polish(st: LoopEnd, sol: Solution) -> Solution:
        """The KKT-Newton polish (:func:`jrider.solver.polish.kkt_polish`) of a loop that
        stopped undecided (STALLED, MAX_ITERATIONS) at a nearly feasible point, on the
        active set and with the multipliers of the least-squares certificate there:
        CONVERGED if Newton's method meets the strict tests, the solution unchanged
        otherwise (then "auto" asks the augmented Lagrangian)."""
        F, JF = nlp.stack_and_jacobian_compact(st.x, p)
        res = residuals(F, JF, st.x, st.s, st.y, st.z, st.inv_J0)
        _, y_ls, z_ls, _, _ = certify(res, st.s, st.z)
        J0 = sol.cost_scale
        on = z_ls != 0
        cand = sol._replace(multipliers_eq=J0 * y_ls, multipliers_ineq=J0 * z_ls[:ni],
                            multipliers_linear=J0 * z_ls[ni:], active_ineq=on[:ni],
                            active_linear=on[ni:])
        return kkt_polish(nlp, cand, p, opt)

    return start, body, cond, finish, polish
