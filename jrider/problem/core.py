"""The thesis' optimisation problem (seed chapter 6) as pure JAX functions of (a, params).

    J(a) = integral over [t0, tf] of  sum_i w_i T_i^2 + w_11 M_horse^2 + w_12 |F_horse|^2
           (Gauss-Legendre, n_g points per piece; seed eq. 6.21)
    h(a) = 0:  rider CoM x - M4 x, and foot CoM y - M4 y, stay at their t0 values
               (seed eqs. 6.17-6.18), on the constraint grid, divided by 1 cm
    g(a) <= 0: torque limits |T_i| <= T_max,i on the grid, divided by the limit
               (left out for the sudden stop, as in seed §7.2)
    A a <= b:  joint-angle limits on the grid (affine in a: theta is affine in a)

Weights are ordered as the joint vector (A, B, C, L5, T12, D, E, F, T1, CS1), then the
horse moment and the horse force: ``w[:10]`` multiply T_A^2 ... T_CS1^2, ``w[10]``
M_horse^2, ``w[11]`` |F_horse|^2. (The seed numbers them the other way round for the
torques: its w_1 is CS1 and w_10 is A.)

Everything a sweep varies is a leaf of :class:`ProblemParams` (weights, boundary posture,
rates, limits, the rider model, the saddle motion): the compiled functions take it as an
argument, so new values never recompile.
"""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics import data
from jrider.physics import dynamics_pairs as _pairs
from jrider.physics import model as _m
from jrider.physics.dynamics import rnea_rows, rnea_rows_compact
from jrider.physics.kinematics import foot_com_offset, rider_com_offset
from jrider.physics.model import RiderModel, default_model
from jrider.physics.types import BaseState
from jrider.problem.parameterisation import PiecewisePolynomial, boundary_values
from jrider.problem.quadrature import piecewise_rule
from jrider.solver.nlp import NLP

GRIDS = ("knots", "frames", "quadrature")
TERM_NAMES = tuple(f"T_{j}" for j in _m.JOINT_NAMES) + ("M_horse", "F_horse")
EQUALITY_SCALE = 0.01          # m: the equalities are divided by 1 cm
FRAME_RATE = 30.0              # video frames per second for grid="frames"
REPORT_STEP = 1e-3             # s: dense grid of Problem.report


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ProblemParams:
    """Traced inputs of a problem. weights (12,); posture (10,) rad (boundary angles);
    rate, acceleration: boundary rates, scalars or (10,) [rad/s, rad/s^2]; angle_limits
    (10, 2) rad (min, max); torque_limits (10,) N m; model: RiderModel; saddle: SaddleMotion."""

    weights: jax.Array
    posture: jax.Array
    rate: jax.Array
    acceleration: jax.Array
    angle_limits: jax.Array
    torque_limits: jax.Array
    model: RiderModel
    saddle: Any

    def replace(self, **changes) -> "ProblemParams":
        return dataclasses.replace(self, **changes)


class Evaluation(NamedTuple):
    """Trajectory quantities at a set of times t (T,): angles/rates/accelerations (T, 10),
    torques (T, 10), horse_force (T, 2), horse_moment (T,), base (BaseState over T),
    rider_com and foot_com (T, 2) relative to M4."""

    t: jax.Array
    theta: jax.Array
    theta_dot: jax.Array
    theta_ddot: jax.Array
    torques: jax.Array
    horse_force: jax.Array
    horse_moment: jax.Array
    base: BaseState
    rider_com: jax.Array
    foot_com: jax.Array


class Violation(NamedTuple):
    """Worst violation of one limit on the dense grid: amount (>0 = violated, in the
    limit's unit), time (s), value at that time and the bound it is compared with."""

    name: str
    amount: float
    time: float
    value: float
    bound: float


def unit_weights() -> np.ndarray:
    """The thesis' formula taken literally: every weight 1 (N m and N)."""
    return np.ones(12)


def normalised_weights(model: Optional[RiderModel] = None) -> np.ndarray:
    """Each torque term divided by its limit squared, the horse force by the rider's
    weight squared and the moment by (weight x 1 m)^2, so the 12 terms are comparable."""
    model = default_model() if model is None else model
    weight = float(model.rider_mass) * float(jnp.linalg.norm(model.gravity))
    return np.concatenate([1.0 / np.asarray(data.TORQUE_LIMIT_NM) ** 2,
                           [1.0 / weight ** 2, 1.0 / weight ** 2]])


def _check_vector(name, x, n):
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries at {np.flatnonzero(~np.isfinite(arr)).tolist()}")
    return arr


def check_params(p: ProblemParams) -> None:
    """Validate concrete parameters with messages that name the offending value."""
    w = _check_vector("weights", p.weights, 12)
    if np.any(w < 0):
        i = int(np.flatnonzero(w < 0)[0])
        raise ValueError(f"weights must be >= 0: weight {i} ({TERM_NAMES[i]}) = {w[i]}")
    lim = np.asarray(p.angle_limits, dtype=np.float64)
    if lim.shape != (10, 2):
        raise ValueError(f"angle_limits must have shape (10, 2), got {lim.shape}")
    for j in range(10):
        if lim[j, 0] > lim[j, 1]:
            raise ValueError(f"angle limit of joint {_m.JOINT_NAMES[j]}: min "
                             f"{np.rad2deg(lim[j, 0]):.3f} deg > max {np.rad2deg(lim[j, 1]):.3f} deg")
    tl = _check_vector("torque_limits", p.torque_limits, 10)
    if np.any(tl <= 0):
        j = int(np.flatnonzero(tl <= 0)[0])
        raise ValueError(f"torque limit of joint {_m.JOINT_NAMES[j]} must be > 0, got {tl[j]}")
    q0 = _check_vector("posture", p.posture, 10)
    for j in range(10):
        if not lim[j, 0] <= q0[j] <= lim[j, 1]:
            raise ValueError(
                f"posture of joint {_m.JOINT_NAMES[j]} = {np.rad2deg(q0[j]):.3f} deg is outside "
                f"its limits [{np.rad2deg(lim[j, 0]):.1f}, {np.rad2deg(lim[j, 1]):.1f}] deg")
    for name in ("rate", "acceleration"):
        v = np.asarray(getattr(p, name), dtype=np.float64)
        if not np.all(np.isfinite(v)) or v.shape not in ((), (10,)):
            raise ValueError(f"{name} must be a finite scalar or (10,), got {v!r}")


def _grid_times(grid, spec: PiecewisePolynomial, n_gauss: int) -> np.ndarray:
    if isinstance(grid, str):
        if grid not in GRIDS:
            raise ValueError(f"unknown grid {grid!r}; choose one of {GRIDS} or pass times")
        if grid == "knots":
            return np.asarray(spec.knots, dtype=np.float64)
        if grid == "frames":
            n = int(np.floor((spec.tf - spec.t0) * FRAME_RATE + 1e-9))
            return spec.t0 + np.arange(n + 1) / FRAME_RATE
        return piecewise_rule(spec.knots, n_gauss)[0]
    t = np.asarray(grid, dtype=np.float64).ravel()
    if t.size == 0 or np.any(t < spec.t0 - 1e-12) or np.any(t > spec.tf + 1e-12):
        raise ValueError(f"grid times must lie in [{spec.t0}, {spec.tf}]")
    return t


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A rider trajectory problem (see module docstring). Build with :func:`sitting_trot`
    or :func:`sudden_stop`. ``params`` holds the traced inputs; the function attributes
    (objective, residual, equality, inequality, evaluate...) are jitted once per problem
    structure and take ``params`` as an optional argument."""

    name: str
    spec: PiecewisePolynomial
    params: ProblemParams
    grid: np.ndarray
    torque_constraints: bool
    n_gauss: int
    nlp: NLP
    grid_rule: Any = dataclasses.field(repr=False)   # the grid as given: a GRIDS name or times
    _fns: dict = dataclasses.field(repr=False)

    # -- sizes --------------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return self.spec.n_params

    @property
    def t0(self) -> float:
        return self.spec.t0

    @property
    def tf(self) -> float:
        return self.spec.tf

    def _p(self, params):
        return self.params if params is None else params

    # -- the functions ------------------------------------------------------------------
    def objective(self, a, params=None):
        """J(a) in the weights' units times (N m)^2 s (unit weights: (N m)^2 s)."""
        return self._fns["objective"](a, self._p(params))

    def cost_terms(self, a, params=None):
        """The 12 weighted integrals whose sum is J, (12,) in TERM_NAMES order."""
        return self._fns["terms"](a, self._p(params))

    def residual(self, a, params=None):
        """r(a) with J = |r|^2, (13 * n_quadrature,)."""
        return self._fns["residual"](a, self._p(params))

    def equality(self, a, params=None):
        """h(a) (n_eq,), scaled (divided by 1 cm); feasible when 0."""
        return self.nlp.equality(a, self._p(params))

    def inequality(self, a, params=None):
        """All inequalities, feasible when <= 0: angle limits on the grid [rad] then torque
        limits on the grid divided by their limit (if constrained)."""
        return self._fns["inequality_all"](a, self._p(params))

    def evaluate(self, a, times=None, params=None) -> Evaluation:
        """Angles, torques and horse wrench at ``times`` (default: the 30 fps frames)."""
        t = _grid_times("frames", self.spec, self.n_gauss) if times is None else np.asarray(times, float)
        return _evaluate(self.spec, t, a, self._p(params))

    def with_params(self, **changes) -> "Problem":
        """Same structure (no recompile), some parameters changed (validated)."""
        p = self.params.replace(**{k: (v if k in ("model", "saddle") else jnp.asarray(v, jnp.float64))
                                   for k, v in changes.items()})
        check_params(p)
        return self._at(p)

    def _at(self, p: "ProblemParams") -> "Problem":
        """This structure with params p (not checked)."""
        return dataclasses.replace(self, params=p, nlp=dataclasses.replace(self.nlp, params=p))

    def with_pieces(self, n_pieces: int) -> "Problem":
        """The same problem (params, grid rule, constraints, quadrature) with the angles in
        n_pieces pieces: another structure, compiled on its first solve (and kept, so a
        second call gives the same structure). With grid="knots" (the default) its limits
        are imposed at its own knots."""
        key = ("with_pieces", n_pieces)
        if key not in self._fns:     # shared by with_params copies: one compile per structure
            spec = dataclasses.replace(self.spec, n_pieces=n_pieces)
            self._fns[key] = _build(self.name, spec, self.params, self.grid_rule,
                                    self.torque_constraints, self.n_gauss)
        return self._fns[key]._at(self.params)

    def initial_guess(self):
        """a = 0: the boundary posture held as still as the boundary rates allow."""
        return jnp.zeros(self.n_params)

    def report(self, a, params=None, *, step: float = REPORT_STEP) -> dict:
        """Worst violation of every limit on a dense grid (default 1 ms), with its time.

        Returns {"angles": [Violation x 20], "torques": [Violation x 20], "equalities":
        [Violation x 2], "max_angle_violation_rad", "max_torque_violation_Nm",
        "max_equality_violation_m"}; amounts > 0 mean violated."""
        p = self._p(params)
        n = int(round((self.tf - self.t0) / step))
        t = np.linspace(self.t0, self.tf, n + 1)
        return limit_violations(jax.device_get(_evaluate(self.spec, t, a, p)), p)


def limit_violations(ev: Evaluation, p: ProblemParams) -> dict:
    """Worst violation of every limit over the times of an :class:`Evaluation` (the
    dictionary :meth:`Problem.report` returns; amounts > 0 mean violated)."""
    t = np.asarray(ev.t)
    lim = np.asarray(p.angle_limits)
    tl = np.asarray(p.torque_limits)
    out = {"angles": [], "torques": [], "equalities": []}

    def worst(name, amount, value, bound):
        k = int(np.argmax(amount))
        return Violation(name, float(amount[k]), float(t[k]), float(value[k]), float(bound))

    for j, name in enumerate(_m.JOINT_NAMES):
        th, T = np.asarray(ev.theta[:, j]), np.asarray(ev.torques[:, j])
        out["angles"] += [worst(f"theta_{name} max", th - lim[j, 1], th, lim[j, 1]),
                          worst(f"theta_{name} min", lim[j, 0] - th, th, lim[j, 0])]
        out["torques"] += [worst(f"T_{name} max", T - tl[j], T, tl[j]),
                           worst(f"T_{name} min", -tl[j] - T, T, -tl[j])]
    for name, x in (("rider CoM x - M4 x", np.asarray(ev.rider_com[:, 0])),
                    ("foot CoM y - M4 y", np.asarray(ev.foot_com[:, 1]))):
        out["equalities"].append(worst(name, np.abs(x - x[0]), x, x[0]))
    out["max_angle_violation_rad"] = max(0.0, max(v.amount for v in out["angles"]))
    out["max_torque_violation_Nm"] = max(0.0, max(v.amount for v in out["torques"]))
    out["max_equality_violation_m"] = max(v.amount for v in out["equalities"])
    return out


# ---------------------------------------------------------------- evaluation core
def _saddle_rows(p: ProblemParams, t):
    """The saddle's state at the static times t, and the same in rnea_rows' layout."""
    base = p.saddle.state(jnp.asarray(t))
    rows = BaseState(base.position.T, base.velocity.T, base.acceleration.T,
                     base.angle, base.rate, base.angular_acceleration)
    return base, rows


def _dynamics_at(maps, t, a, b, p: ProblemParams, rnea=rnea_rows):
    """theta, rates, accelerations (T, 10) and inverse dynamics at the static times t
    (``rnea``: jrider.physics.dynamics.rnea_rows, or its compact form)."""
    th, thd, thdd = (m(a, b) for m in maps)
    base, rows = _saddle_rows(p, t)
    out = rnea(p.model, rows, th.T, thd.T, thdd.T)
    return th, thd, thdd, base, out


def _evaluate(spec, t, a, p):
    maps = spec.design_matrices(t)
    return _evaluate_jit(maps, np.asarray(t), a, p)


def _evaluate_impl(maps, t, a, p):
    b = boundary_values(p.posture, p.rate, p.acceleration)
    th, thd, thdd, base, out = _dynamics_at(maps, t, a, b, p)
    return Evaluation(
        t=jnp.asarray(t), theta=th, theta_dot=thd, theta_ddot=thdd, torques=out.torques.T,
        horse_force=out.horse_force.T, horse_moment=out.horse_moment, base=base,
        rider_com=rider_com_offset(p.model, base.angle, th),
        foot_com=foot_com_offset(p.model, base.angle, th))


# The maps and times are data here, not static: one compilation per shape.
_evaluate_jit = jax.jit(_evaluate_impl)


def _gradient_tangents(fn, z, seeds):
    """The tangents of grad fn at z along each of ``seeds`` (stacked on a leading axis):
    Hessian-vector products, forward over reverse."""
    grad = jax.grad(fn)
    return jax.vmap(lambda v: jax.jvp(grad, (z,), (v,))[1])(jnp.asarray(seeds))


class JointBlocks(NamedTuple):
    """A design map D (T, R n_j, n) [t, r n_j + j, :] whose row (r, j) is nonzero only in
    joint j's columns (the joint-major layout of a: parameterisation.joint_slices), as
    its blocks: basis (T, R, n_j, p) with p the most parameters of any joint (zero
    padded), and keep (n,) the flat (j p + k) positions of a's entries, in a's order."""

    basis: np.ndarray
    keep: np.ndarray


def _joint_blocks(D, joint_slices) -> JointBlocks:
    T, Rj, n = D.shape
    n_j = len(joint_slices)
    R = Rj // n_j
    p = max(sl.stop - sl.start for sl in joint_slices)
    D4 = D.reshape(T, R, n_j, n)
    basis = np.zeros((T, R, n_j, p))
    keep = []
    for j, sl in enumerate(joint_slices):
        outside = np.delete(D4[:, :, j], np.arange(sl.start, sl.stop), axis=-1)
        if np.any(outside != 0):
            raise ValueError(f"joint {j}'s rows reach outside its parameters {sl}")
        basis[:, :, j, :sl.stop - sl.start] = D4[:, :, j, sl]
        keep.extend(j * p + np.arange(sl.stop - sl.start))
    keep = np.asarray(keep)
    if not np.array_equal(np.concatenate([np.arange(n)[sl] for sl in joint_slices]), np.arange(n)):
        raise ValueError("joint_slices must tile a in order")
    return JointBlocks(basis, keep)


def _sum_over_times(H_t, D: JointBlocks):
    """sum_t D_tᵀ H_t D_t (n, n) from per-time blocks H_t (T, K, K) [t, k, l], K = R n_j
    (row r n_j + j), and a joint-block map D: each angle, rate or acceleration of joint j
    depends only on joint j's p parameters, so D_t is block diagonal and the products are
    over (R, p) blocks (the trot's Hessian at n_p = 8: 21 -> 8 Mflop; fifteenth session)."""
    T, R, n_j, p = D.basis.shape
    B = jnp.asarray(D.basis)
    H5 = H_t.reshape(T, R, n_j, R, n_j)                              # [t, r, j, s, i]
    E = jnp.einsum("trjsi,tsil->trjil", H5, B)
    H = jnp.einsum("trjk,trjil->jkil", B, E).reshape(n_j * p, n_j * p)
    return H[D.keep][:, D.keep]


def _map_to_params(d, D: JointBlocks):
    """d (T, ..., K) [t, ., r n_j + j] per-time derivatives in z -> (..., T, n) in a."""
    T, R, n_j, p = D.basis.shape
    d5 = d.reshape(d.shape[:-1] + (R, n_j))
    out = jnp.einsum("t...rj,trjk->...tjk", d5, jnp.asarray(D.basis))
    return out.reshape(out.shape[:-2] + (n_j * p,))[..., D.keep]


def _build(name, spec, params, grid, torque_constraints, n_gauss) -> Problem:
    if spec.n_params == 0:
        raise ValueError(f"n_pieces={spec.n_pieces} leaves no free parameter with degree "
                         f"{spec.degree}, continuity {spec.continuity} and boundary "
                         f"{spec.boundary[0].kind!r}: every angle is fixed; use more pieces")
    tq, wq = piecewise_rule(spec.knots, n_gauss)
    tg = _grid_times(grid, spec, n_gauss)
    nq = tq.size
    maps_q = spec.design_matrices(tq)
    sqrt_wq = np.sqrt(wq)
    G0g, H0g = spec.design_matrices(tg, orders=(0,))[0]
    t_eq = tg[tg > spec.t0 + 1e-12]
    maps_eq0 = spec.design_matrices(np.concatenate([[spec.t0], t_eq]), orders=(0,))[0]

    def residual(a, p):
        b = boundary_values(p.posture, p.rate, p.acceleration)
        out = _dynamics_at(maps_q, tq, a, b, p)[-1]
        return _weighted(out, p)

    def _weighted(out, p):
        return _weighted_arrays(out.torques, out.horse_force, out.horse_moment, p)

    def _weighted_arrays(torques, horse_force, horse_moment, p):
        sw = jnp.sqrt(p.weights)
        rt = torques * sw[:10, None]
        rm = horse_moment[None, :] * sw[10]
        rf = horse_force * sw[11]
        return (jnp.concatenate([rt, rm, rf], axis=0) * sqrt_wq).reshape(-1)

    def terms(a, p):
        r = residual(a, p).reshape(13, nq)
        r2 = jnp.sum(r * r, axis=1)
        return jnp.concatenate([r2[:11], r2[11:13].sum(keepdims=True)])

    def objective(a, p):
        r = residual(a, p)
        return jnp.sum(r * r)

    def equality(a, p):
        b = boundary_values(p.posture, p.rate, p.acceleration)
        return _equality_of(maps_eq0(a, b), p)

    def _equality_of(th, p):
        """The equalities from the angles (T_eq + 1, 10) at t0 and t_eq."""
        ang = p.saddle.state(jnp.asarray(np.concatenate([[spec.t0], t_eq]))).angle
        xc = rider_com_offset(p.model, ang, th)[:, 0]
        yf = foot_com_offset(p.model, ang, th)[:, 1]
        return jnp.concatenate([xc[1:] - xc[0], yf[1:] - yf[0]]) / EQUALITY_SCALE

    def torque_ineq(a, p):
        b = boundary_values(p.posture, p.rate, p.acceleration)
        return _torque_limits(_dynamics_at(spec_maps_grid, tg, a, b, p)[-1].torques, p)

    def _torque_limits(torques, p):
        T = torques / p.torque_limits[:, None]          # (10, Ng)
        return jnp.concatenate([(T - 1.0).reshape(-1), (-T - 1.0).reshape(-1)])

    spec_maps_grid = spec.design_matrices(tg)
    # The solver's [r; h; g]: one inverse-dynamics pass over the quadrature and grid
    # times together, so the traced graph (and the compile time of its Jacobian and
    # Hessian) holds the dynamics once instead of twice.
    t_all = np.concatenate([tq, tg])
    maps_all = spec.design_matrices(t_all)

    # Angle limits, affine: theta(tg) = G a + H b  <= max  and  >= min. Rows whose G is zero
    # (angles fixed by the boundary conditions, e.g. at t0) are constants, checked by
    # check_params (posture within limits), and dropped.
    keep = np.flatnonzero(np.abs(G0g).sum(axis=1) > 1e-13)
    Gk, Hk = G0g[keep], H0g[keep]
    joint_of_row = keep % 10
    A_lin = np.vstack([Gk, -Gk])

    def linear_b(p):
        b = boundary_values(p.posture, p.rate, p.acceleration).reshape(-1)
        hb = Hk @ b
        lo, hi = p.angle_limits[joint_of_row, 0], p.angle_limits[joint_of_row, 1]
        return jnp.concatenate([hi - hb, hb - lo])

    def inequality_all(a, p):
        lin = A_lin @ a - linear_b(p)
        if torque_constraints:
            return jnp.concatenate([lin, torque_ineq(a, p)])
        return lin

    # Drop equality rows that vanish identically (e.g. at tf for a periodic trot, where the
    # posture and the saddle both repeat): they carry no information and break LICQ.
    probe = [jnp.asarray(np.random.default_rng(s).normal(size=spec.n_params) * 0.1) for s in (0, 1)]
    eq_and_jac = jax.jit(lambda x, p: (equality(x, p), jax.jacfwd(equality)(x, p)))
    vals, jacs = (np.stack(v) for v in zip(*[jax.device_get(eq_and_jac(x, params)) for x in probe]))
    live = np.flatnonzero((np.abs(vals).max(0) > 1e-12) | (np.abs(jacs).max(axis=(0, 2)) > 1e-12))
    equality_live = (lambda a, p: equality(a, p)[live]) if live.size < vals.shape[1] else equality

    def _post(torques, horse_force, horse_moment, p):
        """(r, g) from the dynamics outputs over t_all: the rows of stacked but h. The
        one place that lays them out, for stacked and for its Jacobian."""
        res = _weighted_arrays(torques[:, :nq], horse_force[:, :nq], horse_moment[:nq], p)
        tl = _torque_limits(torques[:, nq:], p) if torque_constraints else res[:0]
        return res, tl

    def stacked(a, p):
        # the compact dynamics (whole link arrays): it runs faster than the walk here and
        # compiles in a fraction of its time (eleventh session: the n_p = 8 interior
        # point's loop 62 -> 31 s, one process side by side)
        b = boundary_values(p.posture, p.rate, p.acceleration)
        out = _dynamics_at(maps_all, t_all, a, b, p, rnea_rows_compact)[-1]
        res, tl = _post(out.torques, out.horse_force, out.horse_moment, p)
        return jnp.concatenate([res, equality_live(a, p), tl])

    # d(theta, theta', theta'')/da at every time (constant: the maps are affine in a),
    # as (T, 30, n) with row r*10 + j = derivative order r of joint j.
    T_all = t_all.size
    dz_da = np.stack([m.G.reshape(T_all, 10, -1) for m in maps_all], axis=1)
    dz_da = dz_da.reshape(T_all, 30, spec.n_params)
    dz_blocks = _joint_blocks(dz_da, spec.joint_slices)
    # The inverse dynamics at one time depends on a only through that time's 30 angles,
    # rates and accelerations and gives 13 outputs there (10 torques, the horse's force
    # and moment): per-time Jacobians (13, 30) and weighted Hessians (30, 30), which
    # dz_da maps to a.

    def _joint_state(a, p):
        """(the saddle's rows, q, qd, qdd (10, T_all)) at t_all: the dynamics' inputs."""
        b = boundary_values(p.posture, p.rate, p.acceleration)
        th, thd, thdd = (m(a, b) for m in maps_all)
        return _saddle_rows(p, t_all)[1], th.T, thd.T, thdd.T

    def _first_order(a, p):
        """[r; h; g], its Jacobian, and what the second order reuses: the pair form's
        coefficients and state, the per-time Jacobians rows_o (T, 13, 30) [t, o, k],
        and _post's linear part (outputs -> rows) at this point."""
        rows, q, qd, qdd = _joint_state(a, p)
        out = rnea_rows_compact(p.model, rows, q, qd, qdd)
        # the per-time Jacobians (13 outputs x 30 variables) in closed form, from the
        # pair form of the dynamics (jrider.physics.dynamics_pairs)
        coef = _pairs.pair_coefficients(p.model)
        state = _pairs.pair_state(p.model, rows, q, qd, qdd)
        rows_o = _pairs.jacobian_rows(coef, state)
        d_dz = (rows_o[:, :10], rows_o[:, 10:12], rows_o[:, 12])     # [t, o, k]
        d_da = tuple(_map_to_params(d, dz_blocks) for d in d_dz)
        outs = (out.torques, out.horse_force, out.horse_moment)
        (res, tl), post_jvp = jax.linearize(lambda *o: _post(*o, p), *outs)
        J_res, J_tl = jax.vmap(post_jvp, in_axes=-1, out_axes=-1)(*d_da)
        # the equalities by reverse mode too: n_eq (14) cotangents instead of n tangents
        h, eq_vjp = jax.vjp(lambda x: equality_live(x, p), a)
        J_h = jax.vmap(lambda c: eq_vjp(c)[0])(jnp.eye(h.shape[0], dtype=h.dtype))
        F, JF = jnp.concatenate([res, h, tl]), jnp.concatenate([J_res, J_h, J_tl])
        return F, JF, (coef, state, rows_o, post_jvp, outs)

    def stacked_and_jacobian(a, p):
        return _first_order(a, p)[:2]

    n_res, n_eq, n_eq_all = 13 * nq, int(live.size), int(vals.shape[1])
    T_eq = t_eq.size + 1
    G_eq = _joint_blocks(maps_eq0.G.reshape(T_eq, 10, spec.n_params), spec.joint_slices)
    seeds_eq = np.broadcast_to(np.eye(10)[:, None, :], (10, T_eq, 10))

    def _post_transpose(p):
        """Rows (r, g) -> the 13 outputs at each time (13, T_all): the transpose of
        _post's linear part (_post is affine)."""
        zeros = (jnp.zeros((10, T_all)), jnp.zeros((2, T_all)), jnp.zeros((T_all,)))
        vjp = jax.vjp(lambda *o: _post(*o, p), *zeros)[1]
        return lambda rows_r, rows_g: jnp.concatenate(
            [v.reshape(-1, T_all) for v in vjp((rows_r, rows_g))])

    def _second_order(a, p, w, coef, state, extra=None):
        # w·[r; g] = sum over times of a function of that time's 30 angles, rates and
        # accelerations alone, so its Hessian in those is block diagonal over times, and
        # dz_da maps the blocks to a. It is linear in the inverse dynamics' 13 outputs:
        # the weights of the outputs at each time are the transpose of _post applied to
        # (w_r, w_g), and the per-time blocks of the weighted outputs come in closed form
        # from the pair form of the dynamics (jrider.physics.dynamics_pairs). extra: more
        # per-time blocks (T, 30, 30) to sum with them.
        w_r, w_h, w_g = w[:n_res], w[n_res:n_res + n_eq], w[n_res + n_eq:]
        Hz = _pairs.weighted_hessian_blocks(coef, state, _post_transpose(p)(w_r, w_g))
        H = _sum_over_times(Hz if extra is None else Hz + extra, dz_blocks)
        if n_eq:
            # each equality is xc(t) - xc(t0) (or the foot's): a sum of functions of
            # one time's angles, the same structure, 10 tangents
            b = boundary_values(p.posture, p.rate, p.acceleration)
            w_all = jnp.zeros((n_eq_all,), w.dtype).at[live].set(w_h)
            He = _gradient_tangents(lambda th: jnp.dot(w_all, _equality_of(th, p)),
                                    maps_eq0(a, b), seeds_eq)          # [j, t, l]
            H = H + _sum_over_times(jnp.moveaxis(He, 1, 0), G_eq)
        return H

    def stacked_hessian(a, p, w):
        return _second_order(a, p, w, _pairs.pair_coefficients(p.model),
                             _pairs.pair_state(p.model, *_joint_state(a, p)))

    def stacked_derivatives(a, p, weights):
        # F, JF and the Hessian at one point share the pair form's state, and the Gram
        # part JFᵀ diag(d) JF of the r and g rows is a sum over times like the second
        # order: each row is one output at one time times a constant c (_post), so its
        # per-time block is rows_oᵀ diag(e) rows_o with e the transpose of _post applied
        # to d c (c from _post's linear part on ones), added to the second-order blocks
        # before one map to a.
        F, JF, (coef, state, rows_o, post_jvp, outs) = _first_order(a, p)
        w, d = weights(F)
        d_r, d_h, d_g = d[:n_res], d[n_res:n_res + n_eq], d[n_res + n_eq:]
        c_r, c_g = post_jvp(*(jnp.ones_like(o) for o in outs))
        e = _post_transpose(p)(d_r * c_r, d_g * c_g)                    # (13, T)
        gram = jnp.einsum("tok,ot,tol->tkl", rows_o, e, rows_o)
        H = _second_order(a, p, w, coef, state, extra=gram)
        if n_eq:
            J_h = JF[n_res:n_res + n_eq]
            H = H + J_h.T @ (d_h[:, None] * J_h)
        return F, JF, H

    nlp = NLP(
        n_params=spec.n_params, residual=residual, equality=equality_live,
        inequality=torque_ineq if torque_constraints else None,
        linear_A=A_lin, linear_b=linear_b, params=params, stacked=stacked,
        # the closed-form per-time derivatives (pair form) against the reverse-mode
        # Jacobian (13 cotangents) and the forward-over-reverse Hessian (10 tangents)
        # they replace, n = 50, inside one compiled loop, fifteenth session: Jacobian
        # 1.23 -> 0.60 ms, Hessian 1.48 -> 0.70 ms. At n = 10 too (seventeenth session:
        # a 64-member sweep in two worker processes 30.4-30.6 -> 34.2-34.6 solutions/s,
        # the same 3008 iterations; the thesis solve 0.066-0.070 s either way, its
        # compile 12 -> 10-11 s)
        stacked_jacobian=stacked_and_jacobian,
        stacked_hessian=stacked_hessian,
        stacked_derivatives=stacked_derivatives,
        inequality_pairs=True)       # _torque_limits: [T/lim - 1; -T/lim - 1]
    fns = {k: jax.jit(f) for k, f in (("objective", objective), ("terms", terms),
                                       ("residual", residual), ("inequality_all", inequality_all))}
    return Problem(name=name, spec=spec, params=params, grid=tg, torque_constraints=torque_constraints,
                   n_gauss=n_gauss, nlp=nlp, _fns=fns,
                   grid_rule=grid if isinstance(grid, str) else tg)


def _make(name, saddle_default, torque_constraints, *, n_pieces, degree, continuity, boundary,
          weights, posture, rate, acceleration, grid, saddle, model, loads, n_gauss,
          angle_limits, torque_limits, t0, tf) -> Problem:
    if model is None:
        model = default_model(loads=loads)
    elif not loads:
        model = model.with_loads(stirrup=0.0, knee_friction=0.0, rein=0.0)
    if not isinstance(model, RiderModel):
        raise TypeError(f"model must be a RiderModel, got {type(model).__name__}")
    if isinstance(weights, str):
        if weights not in ("unit", "normalised"):
            raise ValueError(f"weights must be an array of 12, 'unit' or 'normalised', got {weights!r}")
        weights = unit_weights() if weights == "unit" else normalised_weights(model)
    weights = unit_weights() if weights is None else weights
    posture = np.deg2rad(data.POSTURE_DEG) if posture is None else posture
    angle_limits = np.deg2rad(np.array(data.ANGLE_LIMITS_DEG)) if angle_limits is None else angle_limits
    torque_limits = np.array(data.TORQUE_LIMIT_NM) if torque_limits is None else torque_limits
    saddle = saddle_default() if saddle is None else saddle
    if tf is None:
        tf = data.PERIOD_S
    spec = PiecewisePolynomial(t0=t0, tf=tf, n_pieces=n_pieces, degree=degree,
                               continuity=continuity, boundary=boundary, n_joints=10)
    if int(n_gauss) < 1:
        raise ValueError(f"n_gauss must be >= 1, got {n_gauss}")
    params = ProblemParams(
        weights=jnp.asarray(weights, jnp.float64), posture=jnp.asarray(posture, jnp.float64),
        rate=jnp.asarray(rate, jnp.float64), acceleration=jnp.asarray(acceleration, jnp.float64),
        angle_limits=jnp.asarray(angle_limits, jnp.float64),
        torque_limits=jnp.asarray(torque_limits, jnp.float64), model=model, saddle=saddle)
    check_params(params)
    return _build(name, spec, params, grid, torque_constraints, int(n_gauss))


_DOC_OPTIONS = """
    n_pieces, degree, continuity: the piecewise-polynomial angles (thesis 4, 3, 2: 10
        parameters); boundary: "fixed_periodic" (Table A.21 posture and rates at t0 and tf,
        the thesis), "periodic" (free boundary values), "fixed", "free" or a per-joint list.
    weights: (12,) array, "unit" (default, the thesis' formula literally) or "normalised"
        (see :func:`normalised_weights`); ordered T_A..T_CS1, M_horse, F_horse.
    posture: (10,) rad boundary angles (default Table A.21); rate, acceleration: boundary
        rates (default 0.5 rad/s, 0.5 rad/s^2, Table A.21).
    grid: where the limits and equalities are imposed: "knots" (the seed), "frames"
        (30 fps) or "quadrature", or an array of times.
    saddle: a SaddleMotion; model: a RiderModel (default :func:`jrider.default_model`);
    loads: external loads on/off; n_gauss: Gauss points per piece (6, seed Table 6.1);
    angle_limits (10, 2) rad, torque_limits (10,) N m: default seed Tables A.13/A.12.
"""


def sitting_trot(n_pieces: int = 4, degree: int = 3, continuity: int = 2, *,
                 boundary="fixed_periodic", weights=None, posture=None, rate=data.BOUNDARY_RATE,
                 acceleration=data.BOUNDARY_ACCELERATION, grid="knots", saddle=None, model=None,
                 loads: bool = True, n_gauss: int = 6, angle_limits=None, torque_limits=None,
                 t0: float = 0.0, tf: Optional[float] = None) -> Problem:
    from jrider import saddle as _saddle
    return _make("sitting_trot", _saddle.trot, True, n_pieces=n_pieces, degree=degree,
                 continuity=continuity, boundary=boundary, weights=weights, posture=posture,
                 rate=rate, acceleration=acceleration, grid=grid, saddle=saddle, model=model,
                 loads=loads, n_gauss=n_gauss, angle_limits=angle_limits,
                 torque_limits=torque_limits, t0=t0, tf=tf)


def sudden_stop(n_pieces: int = 4, degree: int = 3, continuity: int = 2, *,
                boundary="fixed_periodic", weights=None, posture=None, rate=data.BOUNDARY_RATE,
                acceleration=data.BOUNDARY_ACCELERATION, grid="knots", saddle=None, model=None,
                loads: bool = True, n_gauss: int = 6, angle_limits=None, torque_limits=None,
                t0: float = 0.0, tf: Optional[float] = None) -> Problem:
    from jrider import saddle as _saddle
    return _make("sudden_stop", _saddle.sudden_stop, False, n_pieces=n_pieces, degree=degree,
                 continuity=continuity, boundary=boundary, weights=weights, posture=posture,
                 rate=rate, acceleration=acceleration, grid=grid, saddle=saddle, model=model,
                 loads=loads, n_gauss=n_gauss, angle_limits=angle_limits,
                 torque_limits=torque_limits, t0=t0, tf=tf)


sitting_trot.__doc__ = ("The seed's sitting trot (§7.1): one 1.2 s period on the default "
                        "trot saddle, torque limits constrained.\n" + _DOC_OPTIONS)
sudden_stop.__doc__ = ("The seed's sudden stop (§7.2): trot decelerating to rest around "
                       "t = 0.6 s; torque limits are not constrained, only reported.\n" + _DOC_OPTIONS)
