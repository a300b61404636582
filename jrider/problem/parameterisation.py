"""Piecewise-polynomial joint-angle trajectories with the linear conditions eliminated.

Seed §6.1: each of the n_j joint angles is a piecewise polynomial on [t0, tf] made of n_p
pieces of degree d_p, continuous with d_c derivatives at the n_p - 1 interior knots and
subject to boundary conditions at t0 and tf. These conditions are linear in the
polynomial coefficients c. They are split into a static matrix C (numpy) and a right-hand
side that is affine in the boundary values b, which stay traced (a sweep varies them):

    C c = E b          (per joint; b = posture, rates, accelerations at t0 and tf)

and eliminated once, in numpy, by an SVD:

    c(a, b) = N a + P b,    N: orthonormal basis of null(C),   C P = E.

The design vector ``a`` holds the free coordinates along N; P b is one trajectory that
meets the conditions: the one of least motion, min ∫ θ̇² dt (see below).

Basis and scaling
-----------------
Piece k covers [t_k, t_{k+1}], Δt = (tf - t0)/n_p, local variable s = (t - t_k)/Δt in
[0, 1]. On it θ_j(t) = Σ_m c[j, k, m] φ_m(s) with the normalised shifted Legendre basis

    φ_m(s) = sqrt(n_p (2m + 1)) P_m(2s - 1),    m = 0 .. d_p,

orthonormal in the time-mean inner product <f, g> = (1/(tf - t0)) ∫ f g dt. Hence |c_j|
is the RMS of θ_j over [t0, tf] (rad), whatever n_p and d_p, and because N is
orthonormal, RMS(N_j a_j) = |a_j|: one unit of a is 1 rad RMS of the free part of the
motion, unlike the seed's badly scaled global monomials a_i0 + a_i1 t + ...

The particular solution is not the least-norm one (least RMS of θ, which would pull the
trajectory toward the arbitrary angle zero: with the Table A.21 posture and rates, the
knee from 69° at t0 to 51° at t = 0.3 s): it is the least-norm solution C⁺ E b moved along null(C) to minimise ∫ θ̇² dt.
So a = 0 holds the boundary posture as still as the prescribed rates allow (a natural
initial guess) and adding δ to every boundary value θ(t0), θ(tf) adds δ to θ(t).

Array layouts
-------------
- a: (n_params,), joint-major: ``a[spec.joint_slices[j]]`` are joint j's coordinates.
  Conditions are per joint, so N is block diagonal and θ_j depends only on its block.
- b: (n_j, 2, 3), ``b[j, e, r]`` = d^r θ_j/dt^r at end e (0: t0, 1: tf), r = 0, 1, 2
  (rad, rad/s, rad/s²). Build it with :func:`boundary_values`. Entries a joint's
  boundary kind does not use are ignored ("fixed_periodic" uses only b[j, 0, :], at both
  ends, so it is periodic whatever b is).
- c: (n_j, n_p, d_p + 1), ``c[j, k, m]`` = coefficient of φ_m on piece k of joint j.
  Flattened (``c.reshape(-1)``) c = N a + P b.reshape(-1), N (n_j*n_c, n_params) block
  diagonal with orthonormal columns, P (n_j*n_c, n_j*6) block diagonal, n_c = n_p (d_p + 1).
- θ at times t: (..., n_j) for t of shape (...,).
- Design matrices at static times (T,): θ^(r)_flat = G_r a + H_r b.reshape(-1), with
  θ_flat time-major, ``θ_flat[i*n_j + j]`` = θ_j^(r)(t_i) (so ``.reshape(T, n_j)``
  matches :meth:`PiecewisePolynomial.evaluate`); G_r (T*n_j, n_params), H_r (T*n_j, n_j*6).
"""
from __future__ import annotations

import dataclasses
import functools
import operator
from typing import Any, NamedTuple, Optional, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np

from jrider.problem.quadrature import piecewise_rule

__all__ = [
    "Boundary",
    "PiecewisePolynomial",
    "AffineMap",
    "ParamsProjection",
    "boundary_values",
    "projection",
    "BOUNDARY_KINDS",
    "DEFAULT_RATE",
    "DEFAULT_ACCELERATION",
]

#: Boundary-condition kinds (see :class:`Boundary`).
BOUNDARY_KINDS = ("fixed_periodic", "periodic", "fixed", "free")
#: Default θ̇ at t0 and tf, rad/s (seed Table A.21).
DEFAULT_RATE = 0.5
#: Default θ̈ at t0 and tf, rad/s² (seed Table A.21).
DEFAULT_ACCELERATION = 0.5
#: b holds θ, θ̇, θ̈ at each end: fixed conditions go up to this derivative order.
MAX_FIXED_ORDER = 2
_N_ORDERS = MAX_FIXED_ORDER + 1
_B_PER_JOINT = 2 * _N_ORDERS
_ENDS = ("start", "end", "both")
_STRING_KINDS = {
    "fixed_periodic": ("fixed_periodic", "both"),
    "periodic": ("periodic", "both"),
    "fixed": ("fixed", "both"),
    "fixed_start": ("fixed", "start"),
    "fixed_end": ("fixed", "end"),
    "free": ("free", "both"),
}
_DERIV = ("θ", "θ̇", "θ̈")


def _deriv_name(r: int) -> str:
    return _DERIV[r] if r < len(_DERIV) else f"d^{r}θ/dt^{r}"


def _as_int(value, name: str) -> int:
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    try:
        return operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {value!r}") from None


@dataclasses.dataclass(frozen=True)
class Boundary:
    """Boundary condition of one joint.

    kind:  "fixed_periodic": θ^(r)(t0) = θ^(r)(tf) = b[j, 0, r] for r <= order (default 2:
                             posture, rate, acceleration; the thesis default, Table A.21);
           "periodic":       θ^(r)(t0) = θ^(r)(tf) for r <= order (default d_c), values free;
           "fixed":          θ^(r)(t0) = b[j, 0, r] and/or θ^(r)(tf) = b[j, 1, r] for
                             r <= order (default 0), at ``at`` = "start" | "end" | "both";
           "free":           no condition.
    order: highest derivative order constrained (None: the kind's default). Fixed values
           come from b, which holds orders 0..2, so fixed kinds accept order <= 2.
    """

    kind: str
    order: Optional[int] = None
    at: str = "both"

    def __post_init__(self):
        if self.kind not in BOUNDARY_KINDS:
            raise ValueError(
                f"unknown boundary kind {self.kind!r}; expected one of {BOUNDARY_KINDS}")
        if self.at not in _ENDS:
            raise ValueError(f"boundary 'at' must be one of {_ENDS}, got {self.at!r}")
        if self.at != "both" and self.kind != "fixed":
            raise ValueError(f"boundary at={self.at!r} applies to kind 'fixed' only, "
                             f"not {self.kind!r}")
        if self.order is not None:
            order = _as_int(self.order, "boundary order")
            if order < 0:
                raise ValueError(f"boundary order must be >= 0, got {order}")
            if self.kind in ("fixed", "fixed_periodic") and order > MAX_FIXED_ORDER:
                raise ValueError(
                    f"boundary {self.kind!r} order must be <= {MAX_FIXED_ORDER} "
                    f"(b holds θ, θ̇, θ̈), got {order}")
            object.__setattr__(self, "order", order)

    @classmethod
    def parse(cls, spec: Union[str, "Boundary"]) -> "Boundary":
        """A Boundary from itself or a string: one of BOUNDARY_KINDS, "fixed_start", "fixed_end"."""
        if isinstance(spec, Boundary):
            return spec
        if isinstance(spec, str):
            if spec not in _STRING_KINDS:
                raise ValueError(f"unknown boundary kind {spec!r}; expected one of "
                                 f"{tuple(_STRING_KINDS)} or a Boundary")
            kind, at = _STRING_KINDS[spec]
            return cls(kind, at=at)
        raise TypeError(f"boundary must be a string or a Boundary, got {spec!r}")

    def resolved_order(self, continuity: int) -> int:
        """Highest constrained derivative order (-1: none)."""
        if self.kind == "free":
            return -1
        if self.order is not None:
            return self.order
        return {"fixed_periodic": 2, "periodic": continuity, "fixed": 0}[self.kind]


# ----------------------------------------------------------------------------- basis


def _legendre_table(x, degree: int, max_order: int, xp):
    """[P_m^(r)(x) for m = 0..degree], stacked on a last axis, for r = 0..max_order.

    x: (...,) in [-1, 1]. Returns a list (length max_order + 1) of (..., degree + 1).
    Three-term recurrence for the values and P^(r)_{n+1} = P^(r)_{n-1} + (2n+1) P^(r-1)_n
    for derivatives: stable and exact, no monomial conversion (whose coefficients grow
    like binomials and lose digits at high degree). xp: numpy or jax.numpy.
    """
    one = xp.ones_like(x)
    zero = xp.zeros_like(x)
    prev = [one] + [x] * (degree >= 1)
    for n in range(1, degree):
        prev.append(((2 * n + 1) * x * prev[n] - n * prev[n - 1]) / (n + 1))
    table = [xp.stack(prev, axis=-1)]
    for _ in range(max_order):
        cur = [zero] + [prev[0]] * (degree >= 1)
        for n in range(1, degree):
            cur.append(cur[n - 1] + (2 * n + 1) * prev[n])
        table.append(xp.stack(cur, axis=-1))
        prev = cur
    return table


def _basis_scale(n_pieces: int, degree: int, step: float, order: int) -> np.ndarray:
    """(degree + 1,) factors turning P_m^(r)(x) into d^r φ_m/dt^r (x = 2s - 1, s = u/Δt)."""
    m = np.arange(degree + 1)
    return np.sqrt(n_pieces * (2 * m + 1)) * (2.0 / step) ** order


def _locate(t, t0: float, step: float, n_pieces: int, xp):
    """Piece index k (..., int) and local x = 2s - 1 (...,) of times t.

    A time on an interior knot belongs to the piece on its right (derivatives of order
    > d_c are right-sided there); t outside [t0, tf] extrapolates the end pieces.
    """
    u = (t - t0) / step
    k = xp.clip(xp.floor(u), 0, n_pieces - 1)
    return k.astype(np.int32 if xp is np else jnp.int32), 2.0 * (u - k) - 1.0


# ----------------------------------------------------------------------- conditions


def _conditions(bc: Boundary, n_pieces: int, degree: int, continuity: int, step: float):
    """Linear conditions C c = E b_j of one joint, with a label per row.

    c: (n_c,) piece-major coefficients; b_j = b[j].reshape(6) = [θ, θ̇, θ̈ at t0,
    θ, θ̇, θ̈ at tf]. Rows are in physical units (d^r/dt^r); they are normalised later.
    Returns C (n_rows, n_c), E (n_rows, 6), labels (n_rows,).
    """
    nb = degree + 1
    n_c = n_pieces * nb
    order = bc.resolved_order(continuity)
    max_order = max(continuity, order, 0)
    ends = _legendre_table(np.array([-1.0, 1.0]), degree, max_order, np)
    at0 = [ends[r][0] * _basis_scale(n_pieces, degree, step, r) for r in range(max_order + 1)]
    at1 = [ends[r][1] * _basis_scale(n_pieces, degree, step, r) for r in range(max_order + 1)]
    first, last = slice(0, nb), slice(n_c - nb, n_c)
    rows, rhs, labels = [], [], []

    def add(blocks, e_col, label):
        row, e = np.zeros(n_c), np.zeros(_B_PER_JOINT)
        for sl, vals in blocks:
            row[sl] += vals            # += : with n_p = 1 both ends share one block
        if e_col is not None:
            e[e_col] = 1.0
        rows.append(row), rhs.append(e), labels.append(label)

    for k in range(n_pieces - 1):
        left, right = slice(k * nb, (k + 1) * nb), slice((k + 1) * nb, (k + 2) * nb)
        for r in range(continuity + 1):
            add([(left, at1[r]), (right, -at0[r])], None,
                f"{_deriv_name(r)} continuous at interior knot {k + 1}")
    for r in range(order + 1):
        d = _deriv_name(r)
        if bc.kind == "fixed_periodic":
            add([(first, at0[r])], r, f"{d}(t0) = b[j, 0, {r}]")
            add([(last, at1[r])], r, f"{d}(tf) = b[j, 0, {r}]")
        elif bc.kind == "periodic":
            add([(first, at0[r]), (last, -at1[r])], None, f"{d}(t0) = {d}(tf)")
        elif bc.kind == "fixed":
            if bc.at in ("start", "both"):
                add([(first, at0[r])], r, f"{d}(t0) = b[j, 0, {r}]")
            if bc.at in ("end", "both"):
                add([(last, at1[r])], _N_ORDERS + r, f"{d}(tf) = b[j, 1, {r}]")
    C = np.array(rows).reshape(-1, n_c)
    E = np.array(rhs).reshape(-1, _B_PER_JOINT)
    return C, E, tuple(labels)


class _Elimination(NamedTuple):
    N: np.ndarray          # (n_c, m) orthonormal basis of null(C)
    P: np.ndarray          # (n_c, 6) particular solution map, C P = E, least motion
    rank: int
    n_rows: int
    inconsistent: tuple    # indices of b_j entries for which C c = E b_j has no solution


def _eliminate(C: np.ndarray, E: np.ndarray, Q: np.ndarray,
               rtol: float = 1e-10) -> _Elimination:
    """Null space of C and a particular solution of C c = E b, by one SVD.

    Q (n_c, n_c) PSD: the particular solution minimises cᵀ Q c among all solutions
    (ties, along null(C) ∩ null(Q), broken by least Euclidean norm).
    """
    n_rows, n_c = C.shape
    if n_rows == 0:
        return _Elimination(np.eye(n_c), np.zeros((n_c, E.shape[1])), 0, 0, ())
    # Rows mix derivative orders ((2/Δt)^r apart): normalise them so the rank decision
    # does not depend on units. Row scaling changes neither null(C) nor the solutions.
    norms = np.linalg.norm(C, axis=1)
    scale = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
    Cs, Es = C * scale[:, None], E * scale[:, None]
    U, S, Vt = np.linalg.svd(Cs, full_matrices=True)
    rank = int(np.sum(S > rtol * max(S[0], 1.0))) if S.size else 0
    Ur, Vr = U[:, :rank], Vt[:rank].T
    proj = Ur.T @ Es
    P = Vr @ (proj / S[:rank, None])                 # least-norm solution C⁺ E
    # E b must lie in range(C) for every b: a column of E outside it is an entry of b
    # that the conditions would force to special values.
    resid = np.linalg.norm(Es - Ur @ proj, axis=0)
    bad = np.nonzero(resid > 1e-9 * np.maximum(1.0, np.linalg.norm(Es, axis=0)))[0]
    N = Vt[rank:].T.copy()
    if N.size:
        # Deterministic signs: the largest entry of each basis vector is positive.
        idx = np.argmax(np.round(np.abs(N), 10), axis=0)
        N *= np.sign(N[idx, np.arange(N.shape[1])])
        # Least motion: P <- P + N z, z = argmin |Q^½ (P + N z)|.
        QN = N.T @ Q @ N
        P = P - N @ (np.linalg.pinv(QN, rcond=1e-12, hermitian=True) @ (N.T @ Q @ P))
    return _Elimination(N, P, rank, n_rows, tuple(int(i) for i in bad))


def _b_entry_name(j: int, col: int) -> str:
    e, r = divmod(col, _N_ORDERS)
    return f"b[{j}, {e}, {r}] ({_deriv_name(r)} at {'t0' if e == 0 else 'tf'})"


def _motion_metric(n_pieces: int, degree: int, step: float) -> np.ndarray:
    """Q (n_c, n_c) with cᵀ Q c = ∫ θ̇² dt / (tf - t0) for one joint (block diagonal)."""
    # Per piece, θ̇ = (2/Δt) Σ c_m sqrt(n_p (2m+1)) P_m'(x): integrate with Gauss-Legendre
    # on x in [-1, 1], exact for the degree 2 d_p - 2 integrand.
    x, w = np.polynomial.legendre.leggauss(degree + 1)
    d1 = _legendre_table(x, degree, 1, np)[1] * _basis_scale(n_pieces, degree, step, 1)
    # mean over [t0, tf] = (1/n_p) Σ_k (1/2) ∫_{-1}^{1} dx
    q = d1.T @ (w[:, None] * d1) / (2.0 * n_pieces)
    return np.kron(np.eye(n_pieces), q)


@functools.lru_cache(maxsize=256)
def _joint_elimination(bc: Boundary, n_pieces: int, degree: int, continuity: int,
                       step: float):
    C, E, labels = _conditions(bc, n_pieces, degree, continuity, step)
    el = _eliminate(C, E, _motion_metric(n_pieces, degree, step))
    for arr in (C, E, el.N, el.P):
        arr.setflags(write=False)
    return C, E, labels, el


# ------------------------------------------------------------------ boundary values


def boundary_values(posture, rate=DEFAULT_RATE, acceleration=DEFAULT_ACCELERATION, *,
                    final_posture=None, final_rate=None, final_acceleration=None):
    """Boundary values b (..., n_j, 2, 3) for :class:`PiecewisePolynomial` (jnp, traceable).

    posture: (..., n_j) θ at t0 (rad), e.g. seed Table A.21 in radians;
    rate, acceleration: θ̇ (rad/s), θ̈ (rad/s²) at t0, scalars or broadcastable to posture
    (defaults 0.5, Table A.21). The final_* values (at tf, used only by "fixed" joints
    with at="end"/"both") default to the initial ones.
    b[..., j, e, r]: joint j, end e (0: t0, 1: tf), derivative order r.
    """
    theta0 = jnp.asarray(posture, dtype=jnp.float64)
    if theta0.ndim < 1:
        raise ValueError(f"posture must have a joint axis (..., n_j), got shape {theta0.shape}")
    start = jnp.stack(jnp.broadcast_arrays(theta0, rate, acceleration), axis=-1)
    end = jnp.stack(jnp.broadcast_arrays(
        theta0 if final_posture is None else jnp.asarray(final_posture, jnp.float64),
        rate if final_rate is None else final_rate,
        acceleration if final_acceleration is None else final_acceleration), axis=-1)
    start, end = jnp.broadcast_arrays(start, end)
    return jnp.stack([start, end], axis=-2).astype(jnp.float64)


# ---------------------------------------------------------------- the parameterisation


class AffineMap(NamedTuple):
    """θ^(r) at static times as an affine map: θ_flat = G a + H b.reshape(-1).

    G: (T*n_j, n_params), H: (T*n_j, n_j*6), rows time-major (row i*n_j + j is joint j
    at time t_i). ``G, H = m`` unpacks; ``m(a, b)`` evaluates to (T, n_j).
    """

    G: np.ndarray
    H: np.ndarray

    def __call__(self, a, b):
        n_j = self.H.shape[1] // _B_PER_JOINT
        flat = self.G @ jnp.asarray(a) + self.H @ jnp.asarray(b).reshape(-1)
        return flat.reshape(-1, n_j)


@dataclasses.dataclass(frozen=True)
class PiecewisePolynomial:
    """Joint-angle trajectories: n_pieces polynomial pieces of ``degree`` on [t0, tf].

    t0, tf:      time interval (s), tf > t0 (thesis: 0, 1.2 s, one trot period).
    n_pieces:    n_p >= 1 equal pieces (thesis 4).
    degree:      d_p, polynomial degree of each piece (thesis 3).
    continuity:  d_c, derivatives continuous at the interior knots, 0 <= d_c < d_p (thesis 2).
    boundary:    one kind for every joint or a sequence of n_joints (str or Boundary, see
                 :class:`Boundary`; thesis: "fixed_periodic").
    n_joints:    n_j (10 for the rider, in jrider.physics.model.JOINT_NAMES order).

    Frozen and hashable on these fields only (numpy members are derived), so it can be a
    static argument of ``jax.jit``; ``dataclasses.replace(spec, n_pieces=8)`` rebuilds.
    See the module docstring for the layouts of a, b, c and the design matrices.
    """

    t0: float = 0.0
    tf: float = 1.2
    n_pieces: int = 4
    degree: int = 3
    continuity: int = 2
    boundary: Any = "fixed_periodic"
    n_joints: int = 10

    N: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    P: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    joint_slices: tuple = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        t0, tf = float(self.t0), float(self.tf)
        if not (np.isfinite(t0) and np.isfinite(tf)):
            raise ValueError(f"t0 and tf must be finite, got t0={t0}, tf={tf}")
        if tf <= t0:
            raise ValueError(f"tf must be > t0, got t0={t0}, tf={tf}")
        n_p = _as_int(self.n_pieces, "n_pieces")
        d_p = _as_int(self.degree, "degree")
        d_c = _as_int(self.continuity, "continuity")
        n_j = _as_int(self.n_joints, "n_joints")
        if n_p < 1:
            raise ValueError(f"n_pieces must be >= 1, got {n_p}")
        if n_j < 1:
            raise ValueError(f"n_joints must be >= 1, got {n_j}")
        if d_c < 0:
            raise ValueError(f"continuity must be >= 0, got {d_c}")
        if d_c >= d_p:
            raise ValueError(f"continuity must be < degree (d_c < d_p), got "
                             f"continuity={d_c}, degree={d_p}")
        bcs = self._parse_boundary(self.boundary, n_j)
        for name, value in (("t0", t0), ("tf", tf), ("n_pieces", n_p), ("degree", d_p),
                            ("continuity", d_c), ("n_joints", n_j), ("boundary", bcs)):
            object.__setattr__(self, name, value)

        step = (tf - t0) / n_p
        n_c = n_p * (d_p + 1)
        blocks = []
        for j, bc in enumerate(bcs):
            C, _, labels, el = _joint_elimination(bc, n_p, d_p, d_c, step)
            if el.inconsistent:
                raise ValueError(self._overdetermined_message(j, bc, labels, el, n_c))
            blocks.append(el)
        sizes = [el.N.shape[1] for el in blocks]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        N = np.zeros((n_j * n_c, offsets[-1]))
        P = np.zeros((n_j * n_c, n_j * _B_PER_JOINT))
        for j, el in enumerate(blocks):
            rows = slice(j * n_c, (j + 1) * n_c)
            N[rows, offsets[j]:offsets[j + 1]] = el.N
            P[rows, j * _B_PER_JOINT:(j + 1) * _B_PER_JOINT] = el.P
        N.setflags(write=False)
        P.setflags(write=False)
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "joint_slices", tuple(
            slice(int(offsets[j]), int(offsets[j + 1])) for j in range(n_j)))

    # -- construction helpers -------------------------------------------------------

    @staticmethod
    def _parse_boundary(boundary, n_j: int) -> tuple:
        if isinstance(boundary, (str, Boundary)):
            return (Boundary.parse(boundary),) * n_j
        try:
            items = list(boundary)
        except TypeError:
            raise TypeError(f"boundary must be a kind (str or Boundary) or a sequence of "
                            f"n_joints={n_j} kinds, got {boundary!r}") from None
        if len(items) != n_j:
            raise ValueError(f"boundary has {len(items)} entries, expected one per joint "
                             f"(n_joints={n_j})")
        return tuple(Boundary.parse(b) for b in items)

    def _overdetermined_message(self, j, bc, labels, el, n_c) -> str:
        entries = ", ".join(_b_entry_name(j, c) for c in el.inconsistent)
        bl = [lab.replace("b[j,", f"b[{j},") for lab in labels if "continuous" not in lab]
        return (
            f"joint {j}: boundary {bc.kind!r} (order {bc.resolved_order(self.continuity)}"
            f"{'' if bc.kind != 'fixed' else ', at ' + bc.at}) with C{self.continuity} "
            f"continuity at {self.n_pieces - 1} interior knot(s) over-determines its "
            f"{self.n_pieces} degree-{self.degree} piece(s): {el.n_rows} conditions on "
            f"{n_c} coefficients (rank {el.rank}); they hold only if {entries} take "
            f"special values. Boundary conditions: {'; '.join(bl)}. Use more pieces, a "
            f"higher degree, or a weaker boundary condition for this joint.")

    # -- sizes and grids ------------------------------------------------------------

    @property
    def n_params(self) -> int:
        """Length of the design vector a."""
        return int(self.N.shape[1])

    @property
    def params_per_joint(self) -> tuple:
        """Number of entries of a per joint."""
        return tuple(s.stop - s.start for s in self.joint_slices)

    @property
    def step(self) -> float:
        """Δt = (tf - t0)/n_p, s."""
        return (self.tf - self.t0) / self.n_pieces

    @property
    def knots(self) -> np.ndarray:
        """(n_p + 1,) breakpoints t0 = t_0 < ... < t_{n_p} = tf, s (ends included)."""
        return np.linspace(self.t0, self.tf, self.n_pieces + 1)

    @property
    def n_coefficients(self) -> int:
        """Coefficients per joint, n_p (d_p + 1)."""
        return self.n_pieces * (self.degree + 1)

    @property
    def b_shape(self) -> tuple:
        """Shape of the boundary values b: (n_j, 2, 3)."""
        return (self.n_joints, 2, _N_ORDERS)

    def quadrature(self, n_g: int = 6):
        """Gauss–Legendre rule on the pieces: (times, weights), each (n_p * n_g,)."""
        return piecewise_rule(self.knots, n_g)

    def boundary_values(self, posture, rate=DEFAULT_RATE, acceleration=DEFAULT_ACCELERATION,
                        **final):
        """:func:`boundary_values` with a check of the joint count; returns (n_j, 2, 3)."""
        b = boundary_values(posture, rate, acceleration, **final)
        if b.shape[-3:] != self.b_shape:
            raise ValueError(f"boundary values have shape {b.shape}, expected "
                             f"(..., {', '.join(map(str, self.b_shape))})")
        return b

    def joint_constraints(self, j: int):
        """(C (n_rows, n_c), E (n_rows, 6), labels) of joint j: C c_j = E b[j].reshape(6)."""
        C, E, labels, _ = _joint_elimination(self.boundary[j], self.n_pieces, self.degree,
                                             self.continuity, self.step)
        return C, E, labels

    # -- evaluation (JAX) -----------------------------------------------------------

    def _check(self, a, b):
        a = jnp.asarray(a, dtype=jnp.float64)
        b = jnp.asarray(b, dtype=jnp.float64)
        if a.shape != (self.n_params,):
            raise ValueError(f"a must have shape ({self.n_params},), got {a.shape} "
                             f"(use jax.vmap for batches)")
        if b.shape != self.b_shape:
            raise ValueError(f"b must have shape {self.b_shape}, got {b.shape} (see "
                             f"boundary_values; use jax.vmap for batches)")
        return a, b

    def coefficients(self, a, b):
        """Piece coefficients c (n_j, n_p, d_p + 1) = N a + P b (jnp)."""
        return _coefficients(self, *self._check(a, b))

    def _evaluate(self, a, b, t, orders):
        a, b = self._check(a, b)
        return _evaluate(self, a, b, jnp.asarray(t, dtype=jnp.float64), tuple(orders))

    def evaluate(self, a, b, t, order: int = 0):
        """d^order θ/dt^order at times t (..., ) s: (..., n_j) in rad/s^order.

        Exact derivatives of the polynomials; t may be traced. At an interior knot,
        orders > d_c are the right-hand piece's values.
        """
        order = _as_int(order, "order")
        if order < 0:
            raise ValueError(f"order must be >= 0, got {order}")
        return self._evaluate(a, b, t, (order,))[0]

    def angles(self, a, b, t):
        """(θ, θ̇, θ̈) at times t (...,): each (..., n_j), rad, rad/s, rad/s²."""
        return tuple(self._evaluate(a, b, t, (0, 1, 2)))

    # -- static design matrices (numpy) ---------------------------------------------

    def basis(self, times, order: int = 0) -> np.ndarray:
        """(T, n_c) numpy: row i maps a joint's coefficients c_j to θ_j^(order)(t_i)."""
        order = _as_int(order, "order")
        if order < 0:
            raise ValueError(f"order must be >= 0, got {order}")
        times = self._static_times(times)
        k, x = _locate(times, self.t0, self.step, self.n_pieces, np)
        vals = _legendre_table(x, self.degree, order, np)[order]
        vals = vals * _basis_scale(self.n_pieces, self.degree, self.step, order)
        nb = self.degree + 1
        B = np.zeros((times.size, self.n_coefficients))
        cols = k[:, None] * nb + np.arange(nb)[None, :]
        np.put_along_axis(B, cols, vals, axis=1)
        return B

    def design_matrices(self, times, orders: Sequence[int] = (0, 1, 2)) -> tuple:
        """θ^(r) at static times (T,) as affine maps of (a, b): one AffineMap per order.

        ``(G0, H0), (G1, H1), (G2, H2) = spec.design_matrices(t)``; θ^(r) at t is
        ``(G_r @ a + H_r @ b.reshape(-1)).reshape(T, n_j)``. Joint-angle limits on any
        grid are therefore affine in a. G_r is block sparse: row i*n_j + j is nonzero only
        in columns joint_slices[j].
        """
        times = self._static_times(times)
        T, n_j = times.size, self.n_joints
        n_c = self.n_coefficients
        maps = []
        for r in orders:
            B = self.basis(times, _as_int(r, "order"))
            G = np.zeros((T, n_j, self.n_params))
            H = np.zeros((T, n_j, n_j * _B_PER_JOINT))
            for j, sl in enumerate(self.joint_slices):
                rows = slice(j * n_c, (j + 1) * n_c)
                bcols = slice(j * _B_PER_JOINT, (j + 1) * _B_PER_JOINT)
                G[:, j, sl] = B @ self.N[rows, sl]
                H[:, j, bcols] = B @ self.P[rows, bcols]
            maps.append(AffineMap(G.reshape(T * n_j, -1), H.reshape(T * n_j, -1)))
        return tuple(maps)

    def traced_design_matrices(self, times, orders: Sequence[int] = (0, 1, 2)) -> tuple:
        """:meth:`design_matrices` at times (T,) that may be traced (jnp): the same
        AffineMaps, as jax arrays, so that new times of the same count need no recompile.
        Times outside [t0, tf] extrapolate the end pieces (not checked: they may be traced)."""
        return _traced_design(self, jnp.asarray(times, jnp.float64).reshape(-1),
                              tuple(_as_int(r, "order") for r in orders))

    def _static_times(self, times) -> np.ndarray:
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        tol = 1e-9 * (self.tf - self.t0)
        if times.size and (times.min() < self.t0 - tol or times.max() > self.tf + tol):
            raise ValueError(f"times must lie in [t0, tf] = [{self.t0}, {self.tf}], got "
                             f"[{times.min()}, {times.max()}]")
        return times


class ParamsProjection(NamedTuple):
    """The affine map a_dst = M a_src + K b.reshape(-1) of :func:`projection`.
    M (dst.n_params, src.n_params), K (dst.n_params, n_j * 6); numpy."""

    M: np.ndarray
    K: np.ndarray

    def __call__(self, a, b):
        """a_dst for a (..., src.n_params) and b (..., n_j, 2, 3): (..., dst.n_params)."""
        xp = np if isinstance(a, np.ndarray) and isinstance(b, np.ndarray) else jnp
        b = xp.asarray(b).reshape(*np.shape(b)[:-3], -1)
        return xp.asarray(a) @ self.M.T + b @ self.K.T


def projection(src: PiecewisePolynomial, dst: PiecewisePolynomial) -> ParamsProjection:
    """The map from src's parameters to dst's whose angles are nearest in L2 on [t0, tf].

    a_dst minimises ∫ |θ_dst(a_dst, b) - θ_src(a_src, b)|² dt for the same boundary
    values b: a least-squares fit, exact (θ_dst = θ_src everywhere) when src's
    trajectories are dst's too, e.g. the same degree, continuity and boundary kinds with
    dst.n_pieces a multiple of src.n_pieces (4 -> 8, 4 -> 12; not 8 -> 12). The integral is
    computed exactly, by Gauss-Legendre rules on the pieces between the union of both
    knot sets. Used to start a fine problem from a coarse one's solution
    (:func:`jrider.problem.start.coarse_start`).
    """
    for name in ("t0", "tf", "n_joints"):
        if getattr(src, name) != getattr(dst, name):
            raise ValueError(f"projection needs the same {name}: {getattr(src, name)} "
                             f"against {getattr(dst, name)}")
    tol = 1e-12 * (dst.tf - dst.t0)
    knots = np.union1d(src.knots, dst.knots)
    knots = knots[np.concatenate([[True], np.diff(knots) > tol])]
    knots[-1] = dst.tf
    t, w = piecewise_rule(knots, max(src.degree, dst.degree) + 1)   # exact for degree 2 d
    (Gs, Hs), = src.design_matrices(t, (0,))
    (Gd, Hd), = dst.design_matrices(t, (0,))
    sw = np.repeat(np.sqrt(w), dst.n_joints)[:, None]            # rows are time-major
    rhs = np.concatenate([sw * Gs, sw * (Hs - Hd)], axis=1)
    X = np.linalg.lstsq(sw * Gd, rhs, rcond=None)[0]
    M, K = X[:, :src.n_params].copy(), X[:, src.n_params:].copy()
    M.setflags(write=False)
    K.setflags(write=False)
    return ParamsProjection(M, K)


# Jitted kernels with the (hashable) spec static: eager calls compile once per spec and
# shape instead of dispatching every small op; inside a caller's jit they are inlined.

@functools.partial(jax.jit, static_argnums=0)
def _coefficients(spec: PiecewisePolynomial, a, b):
    c = spec.N @ a + spec.P @ b.reshape(-1)
    return c.reshape(spec.n_joints, spec.n_pieces, spec.degree + 1)


@functools.partial(jax.jit, static_argnums=(0, 4))
def _evaluate(spec: PiecewisePolynomial, a, b, t, orders: tuple):
    c = _coefficients(spec, a, b)
    k, x = _locate(t, spec.t0, spec.step, spec.n_pieces, jnp)
    table = _legendre_table(x, spec.degree, max(orders), jnp)
    coeff = jnp.moveaxis(c[:, k, :], 0, -2)                      # (..., n_j, d_p + 1)
    out = []
    for r in orders:
        phi = table[r] * _basis_scale(spec.n_pieces, spec.degree, spec.step, r)
        out.append(jnp.sum(phi[..., None, :] * coeff, axis=-1))
    return tuple(out)


@functools.partial(jax.jit, static_argnums=(0, 2))
def _traced_design(spec: PiecewisePolynomial, t, orders: tuple):
    n_j, n_p, nb = spec.n_joints, spec.n_pieces, spec.degree + 1
    k, x = _locate(t, spec.t0, spec.step, n_p, jnp)
    table = _legendre_table(x, spec.degree, max(orders), jnp)
    N4 = jnp.asarray(spec.N.reshape(n_j, n_p, nb, -1))[:, k]          # (n_j, T, nb, n)
    P4 = jnp.asarray(spec.P.reshape(n_j, n_p, nb, -1))[:, k]
    maps = []
    for r in orders:
        phi = table[r] * _basis_scale(n_p, spec.degree, spec.step, r)  # (T, nb)
        G = jnp.einsum("tm,jtmn->tjn", phi, N4)
        H = jnp.einsum("tm,jtmn->tjn", phi, P4)
        maps.append(AffineMap(G.reshape(t.size * n_j, -1), H.reshape(t.size * n_j, -1)))
    return tuple(maps)
