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

This module holds the problem's public face (ProblemParams, Problem, the builders
:func:`sitting_trot` and :func:`sudden_stop`, :func:`limit_violations`). The functions of
(a, p) are in :mod:`jrider.problem.functions`, the closed-form derivatives of [r; h; g]
in :mod:`jrider.problem.derivatives` (with the joint-block products of
:mod:`jrider.problem.blocks`), the angles and inverse dynamics at static times in
:mod:`jrider.problem.trajectory`; :func:`_build` binds them to one problem's static data.
"""
from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics import data
from jrider.physics import model as _m
from jrider.physics.model import RiderModel, default_model
from jrider.problem import conditions as _cd
from jrider.problem import derivatives as _dv
from jrider.problem import functions as _fn
from jrider.problem import trajectory as _tr
from jrider.problem.bernstein import bernstein_map
from jrider.problem.conditions import Conditions
from jrider.problem.parameterisation import PiecewisePolynomial
from jrider.problem.quadrature import piecewise_rule
from jrider.problem.trajectory import Evaluation
from jrider.problem.trajectory import saddle_rows as _saddle_rows  # noqa: F401  (imported from here too)
from jrider.solver.nlp import NLP

GRIDS = ("knots", "frames", "quadrature")
#: Where the joint-angle limits hold (see :class:`AngleBounds`).
ANGLE_BOUNDS = ("grid", "hull")
TERM_NAMES = tuple(f"T_{j}" for j in _m.JOINT_NAMES) + ("M_horse", "F_horse")
FRAME_RATE = 30.0              # video frames per second for grid="frames"
REPORT_STEP = 1e-3             # s: dense grid of Problem.report
#: Where the limits hold: "every_instant" (the default: the angle limits through the
#: Bernstein hull, the torque limits and position conditions on a grid refined until a
#: dense check holds, jrider.refine) or "grid" (on the constraint grid only: the thesis).
LIMITS = ("every_instant", "grid")
#: m: half-width of the band that holds the position conditions at the path times (half
#: the dense check's 0.5 mm tolerance, so that the check holds between them).
POSITION_BAND = 0.25e-3
#: s^4/rad^2: the riding formulation's smoothing weight, 1 / (100 rad/s^2)^2: with the
#: normalised weights, a joint acceleration of 100 rad/s^2 costs as much as a torque at
#: its limit. It removes the swings that lower the torques' and the horse's terms by less
#: than they cost (the counterweight motions of the light segments) and changes those
#: terms by less than 1 % (docs/problem.md, "The smoothing term").
DEFAULT_SMOOTHING = 1e-4
#: path times a problem with limits="every_instant" starts with room for (a bucket: more
#: times than this rebuild the problem with twice as many, once).
PATH_SLOTS = 16


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ProblemParams:
    """Traced inputs of a problem. weights (12,); posture (10,) rad (boundary angles);
    rate, acceleration: boundary rates, scalars or (10,) [rad/s, rad/s^2]; angle_limits
    (10, 2) rad (min, max); torque_limits (10,) N m; model: RiderModel; saddle: SaddleMotion;
    path_times (K,) s: the extra times where the torque limits hold and the drift
    conditions hold within +- position_band [m] (K = Problem.path_slots; slots not in use
    hold t0, where they are void); rein_bit (2,) m, the bit in the saddle frame relative
    to M4; rein_length, rein_band: m; gaze_pitch, gaze_band: rad (the riding conditions,
    :mod:`jrider.problem.conditions`; used where the problem imposes them); smoothing
    [s^4/rad^2 times the weights' unit]: the weight of the joint accelerations' term,
    smoothing sum_j int theta''_j^2 dt (a problem built with smoothing 0 has no such
    term; see DEFAULT_SMOOTHING)."""

    weights: jax.Array
    posture: jax.Array
    rate: jax.Array
    acceleration: jax.Array
    angle_limits: jax.Array
    torque_limits: jax.Array
    model: RiderModel
    saddle: Any
    path_times: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros((0,)))
    position_band: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(POSITION_BAND))
    rein_bit: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray([_cd.DEFAULT_REIN_LENGTH, 0.0]))
    rein_length: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(_cd.DEFAULT_REIN_LENGTH))
    rein_band: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(_cd.DEFAULT_REIN_BAND))
    gaze_pitch: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(0.0))
    gaze_band: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(_cd.DEFAULT_GAZE_BAND))
    smoothing: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(0.0))

    def replace(self, **changes) -> "ProblemParams":
        return dataclasses.replace(self, **changes)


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
    sm = np.asarray(p.smoothing, dtype=np.float64)
    if sm.shape != () or not np.isfinite(sm) or sm < 0:
        raise ValueError(f"smoothing must be a finite number >= 0, got {sm!r}")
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
    for name in ("position_band", "rein_band", "rein_length", "gaze_band"):
        band = np.asarray(getattr(p, name), dtype=np.float64)
        if band.shape != () or not np.isfinite(band) or band <= 0:
            raise ValueError(f"{name} must be a positive scalar, got {band!r}")
    for name, shape in (("rein_bit", (2,)), ("gaze_pitch", ())):
        v = np.asarray(getattr(p, name), dtype=np.float64)
        if v.shape != shape or not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be a finite array of shape {shape}, got {v!r}")
    pt = np.asarray(p.path_times, dtype=np.float64)
    if pt.ndim != 1 or not np.all(np.isfinite(pt)):
        raise ValueError(f"path_times must be a finite (K,) array, got {pt!r}")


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


@dataclasses.dataclass(frozen=True)
class AngleBounds:
    """Where the joint-angle limits hold.

    mode:         "grid": at the constraint grid's times (the thesis: at the knots; the
                  angles may pass their limits in between); "hull": at every instant of
                  [t0, tf], by bounding the Bernstein coefficients of every piece, a
                  sufficient affine condition (:mod:`jrider.problem.bernstein`).
    subdivisions: with "hull", parts per piece, each with its own coefficients: more
                  parts, a tighter bound (its excess over the angle's range falls about 4x
                  per doubling) and more rows, n_j (d_p + 1) n_p subdivisions x 2.
    """

    mode: str = "grid"
    subdivisions: int = 1

    def __post_init__(self):
        if self.mode not in ANGLE_BOUNDS:
            raise ValueError(f"unknown angle_bounds mode {self.mode!r}; choose one of {ANGLE_BOUNDS}")
        if isinstance(self.subdivisions, bool) or not isinstance(self.subdivisions, (int, np.integer)):
            raise TypeError(f"angle bound subdivisions must be an integer, got {self.subdivisions!r}")
        if self.subdivisions < 1:
            raise ValueError(f"angle bound subdivisions must be >= 1, got {self.subdivisions}")

    @classmethod
    def parse(cls, spec) -> "AngleBounds":
        """An AngleBounds from itself or a mode name ("grid", "hull")."""
        if isinstance(spec, AngleBounds):
            return spec
        if isinstance(spec, str):
            return cls(spec)
        raise TypeError(f"angle_bounds must be one of {ANGLE_BOUNDS} or an AngleBounds, got {spec!r}")

    def angles(self, spec: PiecewisePolynomial, grid_angles):
        """The affine map whose rows are bounded: the angles on the grid or the
        Bernstein coefficients."""
        return grid_angles if self.mode == "grid" else bernstein_map(spec, self.subdivisions).coefficients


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
    angle_bounds: AngleBounds
    grid_rule: Any = dataclasses.field(repr=False)   # the grid as given: a GRIDS name or times
    _fns: dict = dataclasses.field(repr=False)
    limits: str = "grid"
    path_slots: int = 0
    conditions: Conditions = Conditions.thesis()
    formulation: Optional[str] = None

    # -- sizes --------------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return self.spec.n_params

    @property
    def n_equality(self) -> int:
        """Equality constraints h(a) = 0: the position conditions (seat, stirrup) imposed
        exactly on the constraint grid."""
        return self.nlp.n_equality()

    def overdetermined(self) -> Optional[str]:
        """A sentence saying that the equality constraints outnumber the parameters (no
        point satisfies them unless they are dependent; IPOPT refuses such a problem as
        Not_Enough_Degrees_Of_Freedom), or None."""
        ne, n = self.n_equality, self.n_params
        if ne <= n:
            return None
        return (f"{ne} equality constraints (the position conditions exact at "
                f"{self.grid.size} constraint-grid times) on {n} parameters: the problem is "
                "over-determined")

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
        """The 12 weighted integrals whose sum is J less the smoothing term, (12,) in
        TERM_NAMES order."""
        return self._fns["terms"](a, self._p(params))

    def smoothing_term(self, a, params=None):
        """J's smoothing term, smoothing sum_j int theta''_j^2 dt (0 if it has none)."""
        return self._fns["smoothing"](a, self._p(params))

    @property
    def layout(self) -> _fn.Layout:
        """Where the problem's functions evaluate the trajectory (static)."""
        return self.nlp.residual.args[0]

    @property
    def smoothing(self) -> bool:
        """Whether J has the smoothing term (ProblemParams.smoothing > 0 when built)."""
        return bool(self.layout.smoothing)

    def residual(self, a, params=None):
        """r(a) with J = |r|^2: (13 n_quadrature,), then 10 n_quadrature smoothing rows."""
        return self._fns["residual"](a, self._p(params))

    def equality(self, a, params=None):
        """h(a) (n_eq,), scaled (divided by 1 cm); feasible when 0."""
        return self.nlp.equality(a, self._p(params))

    def inequality(self, a, params=None):
        """All inequalities, feasible when <= 0: angle limits [rad] (on the grid, or on the
        Bernstein coefficients with angle_bounds "hull") then torque limits on the grid
        divided by their limit (if constrained)."""
        return self._fns["inequality_all"](a, self._p(params))

    def evaluate(self, a, times=None, params=None) -> Evaluation:
        """Angles, torques and horse wrench at ``times`` (default: the 30 fps frames)."""
        t = _grid_times("frames", self.spec, self.n_gauss) if times is None else np.asarray(times, float)
        return _tr.evaluate(self.spec, t, a, self._p(params))

    def with_params(self, **changes) -> "Problem":
        """Same structure (no recompile), some parameters changed (validated)."""
        p = self.params.replace(**{k: (v if k in ("model", "saddle") else jnp.asarray(v, jnp.float64))
                                   for k, v in changes.items()})
        check_params(p)
        return self._at(p)

    def _at(self, p: "ProblemParams") -> "Problem":
        """This structure with params p (not checked)."""
        return dataclasses.replace(self, params=p, nlp=dataclasses.replace(self.nlp, params=p))

    @property
    def path_times(self) -> np.ndarray:
        """The path times in use (those not at t0), sorted."""
        t = np.asarray(self.params.path_times, dtype=np.float64)
        return np.sort(t[t > self.t0 + _fn._T0_TOL])

    def with_path_times(self, times) -> "Problem":
        """The problem with the torque limits and position bands also at ``times`` (s,
        in (t0, tf]): the same structure (no recompile) while they fit its path_slots,
        else one with enough slots (a power of two times PATH_SLOTS, compiled on its
        first solve and kept)."""
        t = np.unique(np.asarray(times, dtype=np.float64).ravel())
        if t.size and (t.min() < self.t0 - 1e-12 or t.max() > self.tf + 1e-12 or not np.all(np.isfinite(t))):
            raise ValueError(f"path times must lie in [{self.t0}, {self.tf}], got [{t.min()}, {t.max()}]")
        t = t[t > self.t0 + _fn._T0_TOL]
        slots = max(self.path_slots, PATH_SLOTS)
        while slots < t.size:
            slots *= 2
        prob = self if slots == self.path_slots else self.with_path_slots(slots)
        padded = np.concatenate([t, np.full(slots - t.size, self.t0)])
        return prob._at(self.params.replace(path_times=jnp.asarray(padded)))

    def with_path_slots(self, slots: int) -> "Problem":
        """The same problem with room for ``slots`` path times (none in use): another
        structure, compiled on its first solve and kept."""
        if isinstance(slots, bool) or not isinstance(slots, (int, np.integer)) or slots < 0:
            raise ValueError(f"path slots must be an integer >= 0, got {slots!r}")
        key = ("path_slots", int(slots))
        if slots != self.path_slots and key not in self._fns:
            self._fns[key] = _build(self.name, self.spec, self.params, self.grid_rule,
                                    self.torque_constraints, self.n_gauss, self.angle_bounds,
                                    limits=self.limits, path_slots=int(slots),
                                    conditions=self.conditions, formulation=self.formulation)
        prob = self if slots == self.path_slots else self._fns[key]
        return prob._at(self.params.replace(path_times=_void_path_times(slots, self.t0)))

    def with_pieces(self, n_pieces: int) -> "Problem":
        """The same problem (params, grid rule, angle bounds, constraints, quadrature) with the angles in
        n_pieces pieces: another structure, compiled on its first solve (and kept, so a
        second call gives the same structure). With grid="knots" (the default) its limits
        are imposed at its own knots."""
        key = ("with_pieces", n_pieces)
        if key not in self._fns:     # shared by with_params copies: one compile per structure
            spec = dataclasses.replace(self.spec, n_pieces=n_pieces)
            self._fns[key] = _build(self.name, spec, self.params.replace(
                                        path_times=_void_path_times(self.path_slots, spec.t0)), self.grid_rule,
                                    self.torque_constraints, self.n_gauss, self.angle_bounds,
                                    limits=self.limits, path_slots=self.path_slots,
                                    conditions=self.conditions, formulation=self.formulation)
        return self._fns[key]._at(self.params.replace(path_times=self._fns[key].params.path_times))

    def initial_guess(self):
        """a = 0: the boundary posture held as still as the boundary rates allow."""
        return jnp.zeros(self.n_params)

    def report(self, a, params=None, *, step: float = REPORT_STEP) -> dict:
        """Worst violation of every limit on a dense grid (default 1 ms), with its time.

        Returns {"angles": [Violation x 20], "torques": [Violation x 20], "equalities":
        [Violation per drift condition], "bands": [Violation per band condition],
        "max_angle_violation_rad", "max_torque_violation_Nm", "max_equality_violation_m",
        "max_band_violation": {name: amount}}; amounts > 0 mean violated (a drift's
        amount is its distance from its t0 value, a band's how far it is passed)."""
        p = self._p(params)
        n = int(round((self.tf - self.t0) / step))
        t = np.linspace(self.t0, self.tf, n + 1)
        return limit_violations(jax.device_get(_tr.evaluate(self.spec, t, a, p)), p, self.conditions)


#: the name of each drift condition in reports, as the thesis' equalities were named
DRIFT_LABELS = {"seat x": "rider CoM x - M4 x", "stirrup x": "foot CoM x - M4 x",
                "stirrup y": "foot CoM y - M4 y"}
BAND_LABELS = {"rein": "wrist-to-bit distance - rein length", "gaze": "head pitch - gaze pitch"}


def limit_violations(ev: Evaluation, p: ProblemParams, conditions: Conditions) -> dict:
    """Worst violation of every limit and of the riding ``conditions`` (the problem's)
    over the times of an :class:`Evaluation` (the dictionary :meth:`Problem.report`
    returns; amounts > 0 mean violated)."""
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
    ex = _cd.excursions(conditions, p.model, np.asarray(ev.base.angle), np.asarray(ev.theta), p)
    for k, name in enumerate(conditions.drifts):
        x = ex.drift_value[:, k]
        out["equalities"].append(worst(DRIFT_LABELS[name], ex.drift[:, k], x, x[0]))
    widths = np.asarray(_cd.band_widths(conditions, p))
    out["bands"] = [worst(BAND_LABELS[name], ex.band[:, k], ex.band_value[:, k], widths[k])
                    for k, name in enumerate(conditions.bands)]
    out["max_angle_violation_rad"] = max(0.0, max(v.amount for v in out["angles"]))
    out["max_torque_violation_Nm"] = max(0.0, max(v.amount for v in out["torques"]))
    out["max_equality_violation_m"] = max([v.amount for v in out["equalities"]], default=0.0)
    out["max_band_violation"] = {name: max(0.0, v.amount) for name, v in zip(conditions.bands, out["bands"])}
    return out


def _void_path_times(slots, t0):
    """(slots,) path times all void (at t0). float64 given: a weak-typed fill is another
    abstract value than the times that with_path_times pads, and would recompile."""
    return jnp.full((int(slots),), t0, dtype=jnp.float64)


def _build(name, spec, params, grid, torque_constraints, n_gauss,
           angle_bounds: AngleBounds, *, limits: str = "grid", path_slots: int = 0,
           conditions: Conditions = Conditions.thesis(), formulation=None) -> Problem:
    """The Problem of angles ``spec`` with its limits on ``grid`` (a GRIDS name or times)
    or, for the angles, as ``angle_bounds`` says, n_gauss Gauss points per piece,
    ``path_slots`` path times and the riding ``conditions``, at the (checked) parameters
    ``params``."""
    if spec.n_params == 0:
        raise ValueError(f"n_pieces={spec.n_pieces} leaves no free parameter with degree "
                         f"{spec.degree}, continuity {spec.continuity} and boundary "
                         f"{spec.boundary[0].kind!r}: every angle is fixed; use more pieces")
    tg = _grid_times(grid, spec, n_gauss)
    # the smoothing rows exist where the weight is > 0 when built (static: it sets r's size)
    lay = _fn.layout(spec, tg, n_gauss, torque_constraints, path_slots, conditions,
                     smoothing=float(params.smoothing) > 0)
    lay = lay._replace(band_grid=_fn.band_grid(lay, spec.n_params, params))
    if np.shape(params.path_times) != (path_slots,):
        params = params.replace(path_times=_void_path_times(path_slots, spec.t0))
    angle_rows = _fn.angle_limits(angle_bounds.angles(spec, lay.grid.maps[0]))
    rows = _fn.equality_rows(lay, spec.n_params, params)
    fns = {"objective": jax.jit(partial(_fn.objective, lay)),
           "terms": jax.jit(partial(_fn.terms, lay)),
           "smoothing": jax.jit(partial(_fn.smoothing_term, lay)),
           "residual": jax.jit(partial(_fn.residual, lay)),
           "inequality_all": jax.jit(partial(_fn.inequality_all, lay, angle_rows))}
    return Problem(name=name, spec=spec, params=params, grid=tg, torque_constraints=torque_constraints,
                   n_gauss=n_gauss, nlp=_nlp(spec, lay, angle_rows, rows, params), _fns=fns,
                   angle_bounds=angle_bounds, limits=limits, path_slots=int(path_slots),
                   grid_rule=grid if isinstance(grid, str) else tg, conditions=conditions,
                   formulation=formulation)


def _nlp(spec, lay: _fn.Layout, limits: _fn.AngleLimits, rows: _fn.EqualityRows, params) -> NLP:
    """The solver's view of the problem: its functions bound to their static data, and
    the closed-form derivatives of [r; h; g] (jrider.problem.derivatives)."""
    dd = _dv.derivative_data(spec, lay, rows)
    return NLP(
        n_params=spec.n_params, residual=partial(_fn.residual, lay),
        equality=partial(_fn.live_equality, lay, rows),
        inequality=partial(_fn.torque_inequality, lay) if lay.has_inequality else None,
        linear_A=limits.A, linear_b=partial(_fn.linear_b, limits), params=params,
        stacked=partial(_fn.stacked, lay, rows),
        stacked_jacobian=partial(_dv.stacked_and_jacobian, dd),
        stacked_hessian=partial(_dv.stacked_hessian, dd),
        stacked_derivatives=partial(_dv.stacked_derivatives, dd),
        inequality_pairs=True)       # [T/lim - 1; u - 1; -T/lim - 1; -u - 1]


#: The boundary conditions by default, by limits: at every instant the position
#: conditions cannot hold near t0 if the boundary rates are prescribed (the Table A.21
#: rates alone move the rider's CoM 27 mm/s and the foot 58 mm/s relative to M4), so
#: the rates are left free: a periodic trot, a stop from and to the boundary posture.
DEFAULT_BOUNDARY = {("sitting_trot", "every_instant"): "periodic",
                    ("sudden_stop", "every_instant"): "fixed",
                    ("sitting_trot", "grid"): "fixed_periodic",
                    ("sudden_stop", "grid"): "fixed_periodic"}


#: The named formulations (see _DOC_OPTIONS): the defaults each gives to the weights
#: and conditions left None. Where the limits hold is the ``limits`` option, apart.
FORMULATIONS = {
    "thesis": {"weights": "unit", "conditions": Conditions.thesis(), "smoothing": 0.0},
    "riding": {"weights": "normalised", "conditions": Conditions.riding(),
               "smoothing": DEFAULT_SMOOTHING},
}


def _formulation_options(formulation, weights, conditions, smoothing):
    """(weights, Conditions, smoothing) of ``formulation`` with the options given."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"unknown formulation {formulation!r}; choose one of {tuple(FORMULATIONS)}")
    d = FORMULATIONS[formulation]
    conditions = d["conditions"] if conditions is None else conditions
    if not isinstance(conditions, Conditions):
        raise TypeError(f"conditions must be a Conditions, got {conditions!r}")
    return (d["weights"] if weights is None else weights, conditions,
            d["smoothing"] if smoothing is None else smoothing)


def _saddle_angle(params: ProblemParams, t: float) -> float:
    return float(np.asarray(params.saddle.state(jnp.asarray([t], jnp.float64)).angle)[0])


def _condition_params(params: ProblemParams, t0: float, *, rein_bit, rein_length, rein_band,
                      gaze_band) -> ProblemParams:
    """params with the rein and gaze references of its posture (the saddle at t0), the
    values given overriding them (checked by check_params after)."""
    bit = None if rein_bit is None else np.asarray(rein_bit, np.float64)
    ref = _cd.default_references(params.model, _saddle_angle(params, t0), params.posture,
                                 rein_length, bit)
    return params.replace(rein_bit=jnp.asarray(ref["rein_bit"], jnp.float64),
                          rein_length=jnp.asarray(ref["rein_length"], jnp.float64),
                          rein_band=jnp.asarray(rein_band, jnp.float64),
                          gaze_pitch=jnp.asarray(ref["gaze_pitch"], jnp.float64),
                          gaze_band=jnp.asarray(gaze_band, jnp.float64))


def _check_rein(params: ProblemParams, t0: float, posture_fixed: bool) -> None:
    """The rein within reach of the trunk and arm, and, if the boundary fixes the posture
    at t0 (posture_fixed), held by that posture itself (ValueError otherwise)."""
    length, band = float(params.rein_length), float(params.rein_band)
    _cd.check_reach(params.model, np.asarray(params.rein_bit), length, band)
    if posture_fixed:
        d = float(_cd.rein_distance(params.model, jnp.asarray([_saddle_angle(params, t0)]),
                                    params.posture[None], params.rein_bit)[0])
        if abs(d - length) > band:
            raise ValueError(
                f"the boundary posture puts the wrist {d:.4f} m from the bit, outside the "
                f"rein length {length:.4f} +- {band:.4f} m; move rein_bit or set rein_length")


def _limits_options(name, limits, boundary, angle_bounds):
    """(boundary, AngleBounds, path slots) of a problem with ``limits``."""
    if limits not in LIMITS:
        raise ValueError(f"unknown limits {limits!r}; choose one of {LIMITS}")
    boundary = DEFAULT_BOUNDARY[name, limits] if boundary is None else boundary
    if angle_bounds is None:
        angle_bounds = "hull" if limits == "every_instant" else "grid"
    return boundary, AngleBounds.parse(angle_bounds), (PATH_SLOTS if limits == "every_instant" else 0)


def _make(name, saddle_default, torque_constraints, *, n_pieces, degree, continuity, boundary,
          weights, posture, rate, acceleration, grid, saddle, model, loads, n_gauss,
          angle_limits, torque_limits, t0, tf, angle_bounds, limits, formulation, conditions,
          rein_bit, rein_length, rein_band, gaze_band, smoothing) -> Problem:
    weights, conditions, smoothing = _formulation_options(formulation, weights, conditions, smoothing)
    boundary, angle_bounds, path_slots = _limits_options(name, limits, boundary, angle_bounds)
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
        torque_limits=jnp.asarray(torque_limits, jnp.float64), model=model, saddle=saddle,
        smoothing=jnp.asarray(smoothing, jnp.float64))
    params = _condition_params(params, float(t0), rein_bit=rein_bit, rein_length=rein_length,
                               rein_band=rein_band, gaze_band=gaze_band)
    check_params(params)
    if conditions.rein:
        _check_rein(params, float(t0), any(b.kind in ("fixed", "fixed_periodic") and b.at != "end"
                                           for b in spec.boundary))
    return _build(name, spec, params, grid, torque_constraints, int(n_gauss), angle_bounds,
                  limits=limits, path_slots=path_slots, conditions=conditions,
                  formulation=formulation)


_DOC_OPTIONS = """
    formulation: "riding" (default) or "thesis": the defaults of the weights, the
        conditions and the smoothing left None. "riding": weights "normalised", every
        riding condition (Conditions.riding(): seat, stirrup x and y, rein, gaze) and the
        smoothing term (DEFAULT_SMOOTHING). "thesis": weights "unit", the seat and the
        stirrup along y (Conditions.thesis()), no smoothing; with limits="grid" and the
        other defaults it is the seed's problem as published (J* 976 905.05 for the trot
        at 8 pieces).
    smoothing: s^4/rad^2, the weight of J's smoothing term smoothing sum_j int
        theta''_j^2 dt; None: the formulation's (thesis 0: no such term; riding
        DEFAULT_SMOOTHING, 1e-4). A problem built with smoothing > 0 has the term's rows
        and may vary the weight (with_params, sweeps) without a recompile.
    conditions: a :class:`jrider.problem.conditions.Conditions` (seat, stirrup "vector" /
        "vertical" / "off", rein, gaze); None: the formulation's.
    rein_bit: (2,) m, the bit in the saddle frame relative to M4 (default
        DEFAULT_REIN_LENGTH ahead of the wrist in the boundary posture, the saddle at
        t0); rein_length: m (default the bit's distance from the wrist there);
        rein_band: m (7.5 mm); gaze_band: rad (10 deg); used where imposed.
    limits: "every_instant" (default) or "grid". "every_instant": the angle limits hold at
        every instant (angle_bounds "hull"), and the problem has PATH_SLOTS path times
        where :func:`jrider.refine` adds the times at which the torque limits or the
        position conditions break between the grid's, until a 1 ms check holds; solve it
        with ``jrider.refine(problem)`` (``jrider.solve`` solves one round). "grid": every
        limit on the grid only (with the defaults: the thesis' problem, limits at the
        knots).
    n_pieces, degree, continuity: the piecewise-polynomial angles (thesis 4, 3, 2: 10
        parameters); boundary: "fixed_periodic" (Table A.21 posture and rates at t0 and tf,
        the thesis), "periodic" (free boundary values), "fixed", "free" or a per-joint list;
        None (default): DEFAULT_BOUNDARY of the problem and its limits (every instant:
        "periodic" for the trot, "fixed" (the posture at t0 and tf, rates free) for the
        stop; grid: "fixed_periodic").
    weights: (12,) array, "unit" (the thesis' formula literally) or "normalised" (see
        :func:`normalised_weights`), ordered T_A..T_CS1, M_horse, F_horse; None: the
        formulation's.
    posture: (10,) rad boundary angles (default Table A.21); rate, acceleration: boundary
        rates (default 0.5 rad/s, 0.5 rad/s^2, Table A.21).
    grid: where the limits and equalities are imposed: "knots" (the seed), "frames"
        (30 fps) or "quadrature", or an array of times.
    angle_bounds: "grid" (the angle limits on the grid too) or "hull" (at every instant,
        through the Bernstein coefficients of the pieces), or an :class:`AngleBounds`
        (``AngleBounds("hull", subdivisions=2)``: a tighter bound); None (default): "hull"
        with limits "every_instant", "grid" with limits "grid".
    saddle: a SaddleMotion; model: a RiderModel (default :func:`jrider.default_model`);
    loads: external loads on/off; n_gauss: Gauss points per piece (6, seed Table 6.1);
    angle_limits (10, 2) rad, torque_limits (10,) N m: default seed Tables A.13/A.12.
"""


def sitting_trot(n_pieces: int = 4, degree: int = 3, continuity: int = 2, *,
                 boundary=None, weights=None, posture=None, rate=data.BOUNDARY_RATE,
                 acceleration=data.BOUNDARY_ACCELERATION, grid="knots", saddle=None, model=None,
                 loads: bool = True, n_gauss: int = 6, angle_limits=None, torque_limits=None,
                 t0: float = 0.0, tf: Optional[float] = None, angle_bounds=None,
                 limits: str = "every_instant", formulation: str = "riding",
                 conditions: Optional[Conditions] = None, rein_bit=None, rein_length=None,
                 rein_band: float = _cd.DEFAULT_REIN_BAND,
                 gaze_band: float = _cd.DEFAULT_GAZE_BAND, smoothing=None) -> Problem:
    from jrider import saddle as _saddle
    return _make("sitting_trot", _saddle.trot, True, n_pieces=n_pieces, degree=degree,
                 continuity=continuity, boundary=boundary, weights=weights, posture=posture,
                 rate=rate, acceleration=acceleration, grid=grid, saddle=saddle, model=model,
                 loads=loads, n_gauss=n_gauss, angle_limits=angle_limits,
                 torque_limits=torque_limits, t0=t0, tf=tf, angle_bounds=angle_bounds,
                 limits=limits, formulation=formulation, conditions=conditions,
                 rein_bit=rein_bit, rein_length=rein_length, rein_band=rein_band,
                 gaze_band=gaze_band, smoothing=smoothing)


def sudden_stop(n_pieces: int = 4, degree: int = 3, continuity: int = 2, *,
                boundary=None, weights=None, posture=None, rate=data.BOUNDARY_RATE,
                acceleration=data.BOUNDARY_ACCELERATION, grid="knots", saddle=None, model=None,
                loads: bool = True, n_gauss: int = 6, angle_limits=None, torque_limits=None,
                t0: float = 0.0, tf: Optional[float] = None, angle_bounds=None,
                limits: str = "every_instant", formulation: str = "riding",
                conditions: Optional[Conditions] = None, rein_bit=None, rein_length=None,
                rein_band: float = _cd.DEFAULT_REIN_BAND,
                gaze_band: float = _cd.DEFAULT_GAZE_BAND, smoothing=None) -> Problem:
    from jrider import saddle as _saddle
    return _make("sudden_stop", _saddle.sudden_stop, False, n_pieces=n_pieces, degree=degree,
                 continuity=continuity, boundary=boundary, weights=weights, posture=posture,
                 rate=rate, acceleration=acceleration, grid=grid, saddle=saddle, model=model,
                 loads=loads, n_gauss=n_gauss, angle_limits=angle_limits,
                 torque_limits=torque_limits, t0=t0, tf=tf, angle_bounds=angle_bounds,
                 limits=limits, formulation=formulation, conditions=conditions,
                 rein_bit=rein_bit, rein_length=rein_length, rein_band=rein_band,
                 gaze_band=gaze_band, smoothing=smoothing)


sitting_trot.__doc__ = ("The seed's sitting trot (§7.1): one 1.2 s period on the default "
                        "trot saddle, torque limits constrained.\n" + _DOC_OPTIONS)
sudden_stop.__doc__ = ("The seed's sudden stop (§7.2): trot decelerating to rest around "
                       "t = 0.6 s; torque limits are not constrained, only reported.\n" + _DOC_OPTIONS)
