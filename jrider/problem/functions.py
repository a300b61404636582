"""The problem's functions of (a, p): cost, equalities, inequalities, and [r; h; g].

Every function here is pure: its first arguments are static data built once per problem
structure (times, angle maps, rows kept: :class:`Layout`, :class:`AngleLimits`,
:class:`EqualityRows`), the last two the parameters a (n,) and the traced
:class:`~jrider.problem.core.ProblemParams` p. ``functools.partial`` binds the static
data to give the (a, p) callables of :class:`jrider.solver.nlp.NLP`.

Row layouts:
    r (13 n_q,):  [sqrt(w_i) T_i; sqrt(w_11) M_horse; sqrt(w_12) F_x; sqrt(w_12) F_y],
                  output-major, each row times sqrt(quadrature weight): J = |r|^2;
                  with Layout.smoothing, then sqrt(smoothing) theta''_j (10 n_q rows,
                  joint-major, times sqrt(quadrature weight)): affine in a.
    h (n_eq,):    the drift conditions (:mod:`jrider.problem.conditions`: seat x, then
                  stirrup x and y as imposed) at the grid times after t0, minus their t0
                  values, divided by EQUALITY_SCALE, condition-major.
    g:            [T/T_max - 1; u - c; -T/T_max - 1; -u - c]: the torque limits (if
                  constrained) joint-major over the grid then the path times (10 (n_g +
                  K) rows a half), and the band rows u (Layout.n_band rows a half, bounds
                  c: :func:`band_bounds`): the drifts at the K path times, then the band
                  conditions (rein, gaze) at the grid and the path times; two-sided
                  limits in +- halves.

The path times (K,) are traced (``ProblemParams.path_times``, K = Layout.path_slots
static): a refinement round that moves or adds times within the K slots recompiles
nothing. With K = 0 every function is the grid-only problem's.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics.dynamics import rnea_rows_compact
from jrider.problem import conditions as _cd
from jrider.problem.conditions import Conditions
from jrider.problem.parameterisation import AffineMap, PiecewisePolynomial, boundary_values
from jrider.problem.quadrature import piecewise_rule
from jrider.problem.trajectory import dynamics_at

EQUALITY_SCALE = _cd.POSITION_SCALE   # m: the equalities are divided by 1 cm
#: a grid time within this of t0 [s] is t0 (its equality rows would be identically 0)
_T0_TOL = 1e-12
#: design-matrix rows and equality rows below this are zero
_ZERO_TOL = 1e-13
_LIVE_TOL = 1e-12


class Sampling(NamedTuple):
    """Static times (T,) [s] and the angle maps there (one AffineMap per order)."""

    times: np.ndarray
    maps: tuple


class Layout(NamedTuple):
    """Where a problem's functions evaluate the trajectory.

    quadrature:   the Gauss points of the cost (n_q,), orders 0, 1, 2;
    sqrt_weights: the square roots of their weights (n_q,) [s^0.5];
    grid:         the limits' grid (n_g,), orders 0, 1, 2;
    equality:     t0 then the grid times after t0 (T_eq,), angles only;
    all:          the quadrature then the grid (n_q + n_g,), orders 0, 1, 2: one pass of
                  the inverse dynamics for [r; h; g] (then the K path times, traced);
    torque_constraints: whether g holds the torque limits;
    spec:         the angles' PiecewisePolynomial (for the traced path times' maps);
    path_slots:   K, the number of path times (static; 0: none);
    conditions:   the riding conditions imposed (:class:`Conditions`);
    band_grid:    the indices of the grid times where the band conditions hold (None:
                  all; :func:`band_grid` drops a time whose rows repeat another's);
    smoothing:    whether r ends with the joint accelerations' rows (the cost's
                  smoothing term, weighted by ProblemParams.smoothing).
    """

    quadrature: Sampling
    sqrt_weights: np.ndarray
    grid: Sampling
    equality: Sampling
    all: Sampling
    torque_constraints: bool
    spec: PiecewisePolynomial = None
    path_slots: int = 0
    conditions: Conditions = Conditions.thesis()
    band_grid: np.ndarray = None
    smoothing: bool = False

    @property
    def n_residual(self) -> int:
        """Rows of r: 13 outputs, then 10 accelerations with smoothing, at each Gauss point."""
        return (23 if self.smoothing else 13) * self.n_quadrature

    @property
    def band_times(self) -> np.ndarray:
        """The grid times where the band conditions hold."""
        return self.grid.times if self.band_grid is None else self.grid.times[self.band_grid]

    @property
    def n_quadrature(self) -> int:
        return int(self.quadrature.times.size)

    @property
    def n_torque_times(self) -> int:
        """Times whose torque limits g holds: grid and path times (0 if unconstrained)."""
        return (self.grid.times.size + self.path_slots) if self.torque_constraints else 0

    @property
    def n_band(self) -> int:
        """Band rows u: the drifts at the path times, the bands at the grid and path times."""
        c = self.conditions
        return len(c.drifts) * self.path_slots + len(c.bands) * (self.band_times.size + self.path_slots)

    @property
    def has_inequality(self) -> bool:
        return self.torque_constraints or self.n_band > 0


class AngleLimits(NamedTuple):
    """The joint-angle limits on the grid as affine rows, A a <= b(p): theta(t_g) = G a +
    H b is affine in a. Only the rows of G that are nonzero are kept (the others are
    angles fixed by the boundary conditions, constants that check_params checks).

    A: (2 n_rows, n) [G; -G]; H: (n_rows, 60) their H; joint: (n_rows,) the joint of each."""

    A: np.ndarray
    H: np.ndarray
    joint: np.ndarray


class EqualityRows(NamedTuple):
    """The rows of h that the problem keeps: live (n_eq,) indices of the n_all rows.
    Rows that vanish identically (e.g. at tf of a periodic trot, where the posture and
    the saddle repeat) carry no information and break the constraint qualification."""

    live: np.ndarray
    n_all: int


class OutputRows(NamedTuple):
    """r (13 n_q,) and g (20 n_g,) or (0,) from the inverse dynamics over Layout.all."""

    residual: jax.Array
    torque_limits: jax.Array


# ------------------------------------------------------------------ static data
def layout(spec: PiecewisePolynomial, grid: np.ndarray, n_gauss: int, torque_constraints: bool,
           path_slots: int = 0, conditions: Conditions = Conditions.thesis(),
           smoothing: bool = False) -> Layout:
    """The Layout of a problem with angles ``spec``, limits on the times ``grid`` (n_g,),
    n_gauss Gauss points per piece, ``path_slots`` traced path times, ``conditions``, and
    the smoothing term's rows if ``smoothing``."""
    tq, wq = piecewise_rule(spec.knots, n_gauss)
    t_eq = np.concatenate([[spec.t0], grid[grid > spec.t0 + _T0_TOL]])
    t_all = np.concatenate([tq, grid])
    return Layout(quadrature=Sampling(tq, spec.design_matrices(tq)), sqrt_weights=np.sqrt(wq),
                  grid=Sampling(grid, spec.design_matrices(grid)),
                  equality=Sampling(t_eq, spec.design_matrices(t_eq, orders=(0,))),
                  all=Sampling(t_all, spec.design_matrices(t_all)),
                  torque_constraints=bool(torque_constraints), spec=spec,
                  path_slots=int(path_slots), conditions=conditions, smoothing=bool(smoothing))


def all_sampling(lay: Layout, p) -> Sampling:
    """Layout.all, then the path times p.path_times (K,) with their traced maps."""
    if lay.path_slots == 0:
        return lay.all
    t = jnp.asarray(p.path_times, jnp.float64)
    maps = lay.spec.traced_design_matrices(t)
    joined = tuple(AffineMap(jnp.concatenate([m.G, q.G]), jnp.concatenate([m.H, q.H]))
                   for m, q in zip(lay.all.maps, maps))
    return Sampling(jnp.concatenate([jnp.asarray(lay.all.times), t]), joined)


def angle_limits(angles: AffineMap) -> AngleLimits:
    """The AngleLimits of the angle map on the grid (or of the Bernstein coefficients).
    Rows that repeat another (to 1e-10 of the largest entry) are kept once: the hull's
    coefficients at a knot, shared by the pieces on either side, are one condition, and a
    copy of an active row makes the active gradients dependent (no unique multipliers;
    the interior point then stalls short of its tests)."""
    G, H = angles
    keep = np.flatnonzero(np.abs(G).sum(axis=1) > _ZERO_TOL)
    scale = max(float(np.abs(G).max(initial=0.0)), float(np.abs(H).max(initial=0.0)), 1.0)
    _, first = np.unique(np.round(np.hstack([G[keep], H[keep]]) / scale, 10), axis=0,
                         return_index=True)
    keep = keep[np.sort(first)]
    Gk = G[keep]
    return AngleLimits(A=np.vstack([Gk, -Gk]), H=H[keep], joint=keep % 10)


def _probe(fn, n_params: int, params):
    """(values (2, m), Jacobians (2, m, n)) of rows fn(a, p) at two random points
    (a ~ N(0, 0.01), seeds 0 and 1) at the parameters ``params``: what tells which rows
    of a problem vanish or repeat whatever a is."""
    points = [jnp.asarray(np.random.default_rng(s).normal(size=n_params) * 0.1) for s in (0, 1)]
    value_and_jac = jax.jit(lambda x, p: (fn(x, p), jax.jacfwd(fn)(x, p)))
    vals, jacs = (np.stack(v) for v in zip(*[jax.device_get(value_and_jac(x, params)) for x in points]))
    return vals, jacs


def equality_rows(lay: Layout, n_params: int, params) -> EqualityRows:
    """The live rows of h: those nonzero, or with a nonzero Jacobian, at one of two
    random points (:func:`_probe`) at the parameters ``params``."""
    vals, jacs = _probe(lambda x, p: equality(lay, x, p), n_params, params)
    live = np.flatnonzero((np.abs(vals).max(0) > _LIVE_TOL) | (np.abs(jacs).max(axis=(0, 2)) > _LIVE_TOL))
    return EqualityRows(live, int(vals.shape[1]))


# ------------------------------------------------------------------ the cost
def weighted_rows(lay: Layout, torques, horse_force, horse_moment, p):
    """r (13 n_q,) from torques (10, n_q), horse_force (2, n_q), horse_moment (n_q,) at
    the Gauss points."""
    sw = jnp.sqrt(p.weights)
    rt = torques * sw[:10, None]
    rm = horse_moment[None, :] * sw[10]
    rf = horse_force * sw[11]
    return (jnp.concatenate([rt, rm, rf], axis=0) * lay.sqrt_weights).reshape(-1)


def acceleration_map(lay: Layout):
    """(G (10 n_q, n), H (10 n_q, 60)): theta'' at the Gauss points, joint-major, times
    sqrt(quadrature weight), as an affine map of (a, b)."""
    nq = lay.n_quadrature
    G, H = lay.quadrature.maps[2]
    w = lay.sqrt_weights[None, :, None]
    G = (np.asarray(G).reshape(nq, 10, -1).transpose(1, 0, 2) * w).reshape(10 * nq, -1)
    H = (np.asarray(H).reshape(nq, 10, -1).transpose(1, 0, 2) * w).reshape(10 * nq, -1)
    return G, H


def smoothing_rows(lay: Layout, a, p):
    """(10 n_q,) the smoothing term's rows: |.|^2 = smoothing sum_j int theta''_j^2 dt;
    (0,) without Layout.smoothing."""
    if not lay.smoothing:
        return jnp.zeros((0,))
    G, H = acceleration_map(lay)
    b = boundary_values(p.posture, p.rate, p.acceleration)
    return jnp.sqrt(p.smoothing) * (jnp.asarray(G) @ a + jnp.asarray(H) @ b.reshape(-1))


def residual(lay: Layout, a, p):
    """r(a) (Layout.n_residual,) with J = |r|^2."""
    b = boundary_values(p.posture, p.rate, p.acceleration)
    out = dynamics_at(lay.quadrature.maps, lay.quadrature.times, a, b, p).result
    return jnp.concatenate([weighted_rows(lay, out.torques, out.horse_force, out.horse_moment, p),
                            smoothing_rows(lay, a, p)])


def terms(lay: Layout, a, p):
    """The 12 weighted integrals whose sum is J less the smoothing term (12,): the
    torques', the horse moment's, and the two force components' together."""
    r = residual(lay, a, p)[:13 * lay.n_quadrature].reshape(13, lay.n_quadrature)
    r2 = jnp.sum(r * r, axis=1)
    return jnp.concatenate([r2[:11], r2[11:13].sum(keepdims=True)])


def smoothing_term(lay: Layout, a, p):
    """The smoothing term of J: smoothing sum_j int theta''_j^2 dt (0 without it)."""
    r = smoothing_rows(lay, a, p)
    return jnp.sum(r * r)


def objective(lay: Layout, a, p):
    """J(a) = |r|^2."""
    r = residual(lay, a, p)
    return jnp.sum(r * r)


# ------------------------------------------------------------------ constraints
def equality_of(lay: Layout, th, p):
    """All the equality rows (n_all,) from the angles th (T_eq, 10) at Layout.equality."""
    ang = p.saddle.state(jnp.asarray(lay.equality.times)).angle
    q = _cd.drift_quantities(lay.conditions, p.model, ang, th)
    return (q[1:] - q[0]).T.reshape(-1) / EQUALITY_SCALE


def equality(lay: Layout, a, p):
    """All the equality rows (n_all,) at a."""
    b = boundary_values(p.posture, p.rate, p.acceleration)
    return equality_of(lay, lay.equality.maps[0](a, b), p)


def live_equality(lay: Layout, rows: EqualityRows, a, p):
    """h(a) (n_eq,): the live equality rows."""
    h = equality(lay, a, p)
    return h[rows.live] if rows.live.size < rows.n_all else h


def masked_torques(lay: Layout, torques, p):
    """The torques (10, n_g + K) at the grid and path times, those of the void path
    slots zeroed (path_mask)."""
    if lay.path_slots == 0:
        return torques
    n_g = lay.grid.times.size
    return jnp.concatenate([torques[:, :n_g], torques[:, n_g:] * path_mask(lay, p)], axis=1)


def torque_rows(torques, p):
    """[T/T_max - 1; -T/T_max - 1] (20 T,) from the torques (10, T)."""
    T = torques / p.torque_limits[:, None]
    return jnp.concatenate([(T - 1.0).reshape(-1), (-T - 1.0).reshape(-1)])


def path_mask(lay: Layout, p):
    """(K,) 1.0 at the path slots in use, 0.0 at those holding t0: their rows are then
    the constants -1 and -band (void, with zero gradients, rather than copies of t0's
    rows, which would make the active constraints' gradients dependent)."""
    return (jnp.asarray(p.path_times) > lay.spec.t0 + _T0_TOL).astype(jnp.float64)


class BandSampling(NamedTuple):
    """The band rows' times: t0, the K path times, then the band grid times (T_b,)."""

    saddle_angle: jax.Array      # (T_b,) [rad]
    angles: jax.Array            # (T_b, n_j) [rad], affine in a


def band_sampling(lay: Layout, a, p) -> BandSampling:
    """The saddle and joint angles at the band rows' times (the grid times only where
    Layout.conditions has bands)."""
    b = boundary_values(p.posture, p.rate, p.acceleration)
    t = jnp.concatenate([jnp.full((1,), lay.spec.t0), jnp.asarray(p.path_times, jnp.float64)])
    th = lay.spec.traced_design_matrices(t, (0,))[0](a, b)
    ang = p.saddle.state(t).angle
    if lay.conditions.bands:
        tg = jnp.asarray(lay.band_times)
        th = jnp.concatenate([th, band_grid_map(lay)(a, b)])
        ang = jnp.concatenate([ang, p.saddle.state(tg).angle])
    return BandSampling(ang, th)


def band_grid_map(lay: Layout) -> AffineMap:
    """The angles' AffineMap at the band grid times (Layout.band_times)."""
    G, H = lay.grid.maps[0]
    if lay.band_grid is not None:
        n_j = lay.spec.n_joints
        rows = (lay.band_grid[:, None] * n_j + np.arange(n_j)).reshape(-1)
        G, H = G[rows], H[rows]
    return AffineMap(G, H)


def band_quantities(lay: Layout, saddle_angle, th, p):
    """(T_b, n_drift + n_band) at each time, from that time's angles alone: the drift
    quantities then the band excursions (conditions.drift_quantities, band_quantities)."""
    cond = lay.conditions
    return jnp.concatenate([_cd.drift_quantities(cond, p.model, saddle_angle, th),
                            _cd.band_quantities(cond, p.model, saddle_angle, th, p)], axis=-1)


def band_rows_of(lay: Layout, Q, p):
    """u (Layout.n_band,) from the quantities Q (T_b, n_drift + n_band) of
    :func:`band_quantities` at :func:`band_sampling`'s times; affine in Q."""
    cond, m, K = lay.conditions, path_mask(lay, p), lay.path_slots
    n_d = len(cond.drifts)
    q = Q[:K + 1, :n_d]
    parts = [((q[1:] - q[0]) * m[:, None]).T.reshape(-1) / EQUALITY_SCALE]
    if cond.bands:
        vg, vp = Q[K + 1:, n_d:], Q[1:K + 1, n_d:] * m[:, None]
        parts.append((jnp.concatenate([vg, vp]) / _cd.band_scales(cond)).T.reshape(-1))
    return jnp.concatenate(parts)


def band_rows(lay: Layout, a, p):
    """u (Layout.n_band,), condition-major: the drift conditions at the path times minus
    their t0 values, divided by EQUALITY_SCALE (as h: the rows' gradients then have the
    equalities' size, not 1/band times it), then the band conditions' excursions at the
    grid then the path times, divided by their scales (conditions.band_scales). The void
    path slots' rows are 0. |u| <= band_bounds(lay, p) holds the conditions."""
    s = band_sampling(lay, a, p)
    return band_rows_of(lay, band_quantities(lay, s.saddle_angle, s.angles, p), p)


def band_bounds(lay: Layout, p):
    """The bounds c (Layout.n_band,) on |u| of :func:`band_rows`: position_band /
    EQUALITY_SCALE for the drifts, each band's half-width over its scale."""
    cond = lay.conditions
    drift = jnp.full((len(cond.drifts) * lay.path_slots,), p.position_band / EQUALITY_SCALE)
    if not cond.bands:
        return drift
    width = _cd.band_widths(cond, p) / _cd.band_scales(cond)
    return jnp.concatenate([drift, jnp.repeat(width, lay.band_times.size + lay.path_slots)])


def band_grid(lay: Layout, n_params: int, params) -> np.ndarray:
    """The grid times (indices) where the band conditions are imposed: every grid time
    but those whose band rows equal an earlier time's, in value and gradient, at two
    random points (:func:`_probe`), as tf's do t0's in a periodic trot (a repeated row
    makes the active constraints' gradients dependent)."""
    n_g, nb = lay.grid.times.size, len(lay.conditions.bands)
    if not nb or n_g == 0:
        return np.arange(n_g)
    full = lay._replace(path_slots=0, band_grid=None, conditions=dataclasses.replace(
        lay.conditions, seat=False, stirrup="off"))
    vals, jacs = _probe(lambda x, p: band_rows(full, x, p), n_params,
                        params.replace(path_times=jnp.zeros((0,), jnp.float64)))
    # one row per grid time: its bands' values and gradients at both points
    sig = np.concatenate([vals.reshape(2, nb, n_g, 1), jacs.reshape(2, nb, n_g, -1)], axis=3)
    sig = sig.transpose(2, 0, 1, 3).reshape(n_g, -1)
    sig = np.round(sig / max(1.0, float(np.abs(sig).max())), 10)
    _, first = np.unique(sig, axis=0, return_index=True)
    return np.sort(first)


def join_inequality(torque_pairs, band, offset=0.0):
    """g = [T+; u - c; T-; -u - c] from the torque rows' pairs [T+; T-] (2 n_t, ...) and
    the band rows u (n_band, ...), c = offset (n_band,) or 0: one +- pair layout over
    both (NLP.inequality_pairs). offset 0 joins Jacobians the same way."""
    if band is None or band.shape[0] == 0:
        return torque_pairs
    n_t = torque_pairs.shape[0] // 2
    return jnp.concatenate([torque_pairs[:n_t], band - offset, torque_pairs[n_t:], -band - offset])


def n_inequality(lay: Layout) -> int:
    """The rows of g: a +- pair for each torque row (10 per torque time) and band row."""
    return 2 * (10 * lay.n_torque_times + lay.n_band)


def split_inequality(lay: Layout, g):
    """(torque part (2 n_t, ...), band part (2 n_band, ...)) of rows, weights or Jacobians
    laid out as g (the inverse of join_inequality, each part in +- halves)."""
    n_t, n_b = 10 * lay.n_torque_times, lay.n_band
    if n_b == 0:
        return g, g[:0]
    half = n_t + n_b
    tq = jnp.concatenate([g[:n_t], g[half:half + n_t]])
    bd = jnp.concatenate([g[n_t:half], g[half + n_t:]])
    return tq, bd


def _inequality_keys(lay: Layout) -> list:
    """One key per row of g, (sign, kind, index, time); time ("g", i) a grid or band time,
    ("p", k) a path slot: the same row of two layouts that differ only in their slots
    has the same key."""
    path = [("p", k) for k in range(lay.path_slots)]
    torque = [("T", j, t) for j in range(10) for t in [("g", i) for i in range(lay.grid.times.size)] + path
              ] if lay.torque_constraints else []
    c = lay.conditions
    band = ([("D", d, t) for d in range(len(c.drifts)) for t in path]
            + [("B", b, t) for b in range(len(c.bands))
               for t in [("g", i) for i in range(lay.band_times.size)] + path])
    signed = lambda sign, keys: [(sign,) + k for k in keys]
    return signed("+", torque) + signed("+", band) + signed("-", torque) + signed("-", band)


def inequality_row_map(lay: Layout, wider: Layout) -> np.ndarray:
    """(n_g,) the index of each of ``lay``'s inequality rows in ``wider``'s, a layout of
    the same problem with at least as many path slots (slot k stays slot k): the rows of
    the slots ``lay`` lacks are those of void slots, constant and inactive."""
    same = lambda L: (L.torque_constraints, L.conditions, L.grid.times.size, L.band_times.size)
    if same(wider) != same(lay) or wider.path_slots < lay.path_slots:
        raise ValueError(f"inequality_row_map: the layouts differ in more than their path slots "
                         f"({lay.path_slots} -> {wider.path_slots})")
    at = {k: i for i, k in enumerate(_inequality_keys(wider))}
    return np.asarray([at[k] for k in _inequality_keys(lay)], dtype=np.int64)


def torque_inequality(lay: Layout, a, p):
    """The nonlinear inequalities g(a), feasible when <= 0: the torque limits on the grid
    and the path times (if constrained), and the band rows."""
    b = boundary_values(p.posture, p.rate, p.acceleration)
    band = band_rows(lay, a, p) if lay.n_band else None
    if not lay.torque_constraints:
        return join_inequality(jnp.zeros((0,)), band, band_bounds(lay, p))
    if lay.path_slots == 0:
        T = dynamics_at(lay.grid.maps, lay.grid.times, a, b, p).result.torques
        return join_inequality(torque_rows(T, p), band, band_bounds(lay, p))
    s = all_sampling(lay, p)
    nq = lay.n_quadrature
    maps = tuple(type(m)(m.G[10 * nq:], m.H[10 * nq:]) for m in s.maps)
    out = dynamics_at(maps, s.times[nq:], a, b, p).result
    return join_inequality(torque_rows(masked_torques(lay, out.torques, p), p), band, band_bounds(lay, p))


def linear_b(lim: AngleLimits, p):
    """b(p) (2 n_rows,) of the angle limits A a <= b(p): [max - H b; H b - min]."""
    b = boundary_values(p.posture, p.rate, p.acceleration).reshape(-1)
    hb = lim.H @ b
    lo, hi = p.angle_limits[lim.joint, 0], p.angle_limits[lim.joint, 1]
    return jnp.concatenate([hi - hb, hb - lo])


def inequality_all(lay: Layout, lim: AngleLimits, a, p):
    """Every inequality, feasible when <= 0: the angle limits [rad], then the torque
    limits divided by their limit (if constrained)."""
    lin = lim.A @ a - linear_b(lim, p)
    if lay.has_inequality:
        return jnp.concatenate([lin, torque_inequality(lay, a, p)])
    return lin


# ------------------------------------------------------------------ [r; h; g]
def output_rows(lay: Layout, torques, horse_force, horse_moment, p) -> OutputRows:
    """r and g from the inverse dynamics over Layout.all: torques (10, T), horse_force
    (2, T), horse_moment (T,). Affine in them; the one place that lays the rows out."""
    nq = lay.n_quadrature
    res = weighted_rows(lay, torques[:, :nq], horse_force[:, :nq], horse_moment[:nq], p)
    tl = torque_rows(masked_torques(lay, torques[:, nq:], p), p) if lay.torque_constraints else res[:0]
    return OutputRows(res, tl)


def stacked(lay: Layout, rows: EqualityRows, a, p):
    """[r; h; g] (n_residual + n_eq + 20 n_g,), from one pass of the compact inverse dynamics
    (whole link arrays: it traces to few operations) over the quadrature and grid times."""
    b = boundary_values(p.posture, p.rate, p.acceleration)
    s = all_sampling(lay, p)
    out = dynamics_at(s.maps, s.times, a, b, p, rnea_rows_compact).result
    res, tl = output_rows(lay, out.torques, out.horse_force, out.horse_moment, p)
    g = join_inequality(tl, band_rows(lay, a, p) if lay.n_band else None, band_bounds(lay, p))
    return jnp.concatenate([res, smoothing_rows(lay, a, p), live_equality(lay, rows, a, p), g])
