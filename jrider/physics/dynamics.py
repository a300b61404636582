"""Newton-Euler inverse dynamics of the rider on a prescribed saddle motion (seed §5.3).

Sign conventions (docs/design.md): T_j is the torque the parent applies to the child about +z
at joint j; the joint force is the force the parent applies to the child; F_horse and
M_horse are the wrench the horse applies to link 1 (force in world coordinates, moment
about M4).

Algorithm (the recursive Newton-Euler algorithm, Pinocchio's ``rnea``, in planar form):
for every link k the net wrench it needs, f_k = m_k (a_Ck - g) - F_ext,k and, about M4,
n_k = I_k alpha_k + r_Ck x m_k (a_Ck - g) - sum r_e x F_e. The wrench a joint transmits is
the sum over the subtree it carries, so with the static subtree matrix S:
F_j = S f, T_j = S n - r_j x F_j; the horse supplies the total.

Two forms of the same algorithm: :func:`rnea_rows` walks the tree link by link (fast to
run: XLA fuses the walk into a few loops), :func:`rnea_rows_compact` works on whole link
arrays with static incidence matrices (a third of the operations: its derivatives compile
about 7x faster; its forward-mode Jacobian runs about 2x slower). The problems' solver
functions evaluate the compact form, and take its per-time derivatives in closed form
from the pair form of the same recursion (:mod:`jrider.physics.dynamics_pairs`); the walk
serves single evaluations (reports, the checked ``inverse_dynamics``). ``python benchmarks/compile.py`` compares the two.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics import model as _m
from jrider.physics.kinematics import _col, _lead, link_kinematics_compact, link_kinematics_rows, to_rows
from jrider.physics.model import RiderModel, check_joint_vector
from jrider.physics.types import BaseState


class DynamicsResult(NamedTuple):
    """torques (..., 10) N m; joint_forces (..., 10, 2) N (parent on child, world);
    horse_force (..., 2) N (world); horse_moment (...) N m (about M4)."""

    torques: jax.Array
    joint_forces: jax.Array
    horse_force: jax.Array
    horse_moment: jax.Array


def _rot(c, s, x, y):
    return c * x - s * y, s * x + c * y


def _loads(model: RiderModel, k):
    """Per applied load: (link, Fx, Fy, moment about M4), from list-form kinematics."""
    out = []
    for i in range(len(_m.LOAD_NAMES)):
        link, frame, kind = int(_m.LOAD_LINK[i]), int(_m.LOAD_FRAME[i]), int(_m.LOAD_KIND[i])
        px, py = _rot(k.c[link], k.s[link], model.load_point[i, 0], model.load_point[i, 1])
        px, py = px + k.ox[link], py + k.oy[link]
        ux, uy = model.load_direction[i, 0], model.load_direction[i, 1]
        if frame >= 0:
            ux, uy = _rot(k.c[frame], k.s[frame], ux, uy)
        mag = model.load_magnitude[kind]
        fx, fy = mag * ux, mag * uy
        out.append((link, fx, fy, px * fy - py * fx))
    return out


def external_loads(model: RiderModel, k):
    """World forces of the applied loads and their moments about M4, each (4, *batch);
    ``k`` is row-form kinematics (:func:`jrider.physics.kinematics.link_kinematics_rows`)."""
    loads = _loads(model, k)
    return tuple(_stack_rows([ld[i] for ld in loads]) for i in (1, 2, 3))


def _stack_rows(xs):
    # World-frame loads are constants: broadcast them to the batch of the others.
    return jnp.stack(jnp.broadcast_arrays(*xs), axis=0)


def rnea_rows(model: RiderModel, base: BaseState, q, qd, qdd) -> DynamicsResult:
    """Inverse dynamics in component-first layout, no input checks (the fast core).

    base vector fields (2, *batch), q/qd/qdd (10, *batch); returns torques (10, *batch),
    joint_forces (10, 2, *batch), horse_force (2, *batch), horse_moment (*batch).
    For a single sample the layouts coincide with :func:`rnea`'s.
    """
    k = link_kinematics_rows(model, base, q, qd, qdd)
    gx, gy = model.gravity[0], model.gravity[1]
    fx, fy, n = [], [], []
    for i in range(_m.N_LINKS):
        m = model.mass[i]
        fxi = m * (k.cax[i] - gx)
        fyi = m * (k.cay[i] - gy)
        fx.append(fxi)
        fy.append(fyi)
        n.append(model.inertia[i] * k.al[i] + k.cx[i] * fyi - k.cy[i] * fxi)

    # Saddle: a rigid body fixed to link 1 (carried only by the horse, not by any joint).
    ex, ey = _rot(k.c[0], k.s[0], model.saddle_com[0], model.saddle_com[1])
    w, al, ms = k.w[0], k.al[0], model.saddle_mass
    sfx = ms * (base.acceleration[0] - al * ey - w * w * ex - gx)
    sfy = ms * (base.acceleration[1] + al * ex - w * w * ey - gy)
    fx[0] = fx[0] + sfx
    fy[0] = fy[0] + sfy
    n[0] = n[0] + model.saddle_inertia * al + ex * sfy - ey * sfx

    for link, lfx, lfy, lmz in _loads(model, k):
        fx[link] = fx[link] - lfx
        fy[link] = fy[link] - lfy
        n[link] = n[link] - lmz

    # Backward pass: accumulate subtree wrenches child -> parent (children have larger
    # indices than their parents, so one reverse sweep suffices).
    for i in range(_m.N_LINKS - 1, 0, -1):
        p = int(_m.LINK_PARENT[i])
        fx[p] = fx[p] + fx[i]
        fy[p] = fy[p] + fy[i]
        n[p] = n[p] + n[i]
    torques = [n[i] - (k.ox[i] * fy[i] - k.oy[i] * fx[i]) for i in range(1, _m.N_LINKS)]
    return DynamicsResult(
        torques=_stack_rows(torques),
        joint_forces=jnp.stack([_stack_rows(fx[1:]), _stack_rows(fy[1:])], axis=1),
        horse_force=_stack_rows([fx[0], fy[0]]),
        horse_moment=n[0],
    )


# Static incidence of the compact form: the link each load acts on, (4, 11) one-hot (its
# transpose adds the loads to their links); the frame its direction is given in, (4, 11)
# one-hot, and which loads have one at all.
_LOAD_AT_LINK = np.eye(_m.N_LINKS)[_m.LOAD_LINK]
_LOAD_ON_LINK = _LOAD_AT_LINK.T
_LOAD_FRAME_OF = np.eye(_m.N_LINKS)[np.maximum(_m.LOAD_FRAME, 0)]
_LOAD_IN_LINK_FRAME = (_m.LOAD_FRAME >= 0).astype(np.float64)
_ROOT = np.eye(_m.N_LINKS)[0]
# SUBTREE_LINKS[i, k] = 1: link k is carried by link i (itself included; row 0: all)
_SUBTREE_LINKS = np.vstack([np.ones((1, _m.N_LINKS)), _m.SUBTREE])


def rnea_rows_compact(model: RiderModel, base: BaseState, q, qd, qdd,
                      omega_sq=None) -> DynamicsResult:
    """:func:`rnea_rows` (same layouts, same numbers to rounding) in compact form: whole
    (11, *batch) link arrays and static incidence matrices instead of a walk link by
    link (see :func:`jrider.physics.kinematics.link_kinematics_compact` for why both exist).
    omega_sq (11, *batch): the squared absolute link rates, if given (then the result
    depends on qd only through it; see link_kinematics_compact).
    """
    k = link_kinematics_compact(model, base, q, qd, qdd, omega_sq)
    col = lambda v: _col(v, q.ndim - 1)
    gx, gy = model.gravity[0], model.gravity[1]
    m = col(model.mass)
    fx = m * (k.cax - gx)
    fy = m * (k.cay - gy)
    n = col(model.inertia) * k.al + k.cx * fy - k.cy * fx

    # the saddle, carried by link 1
    c0, s0, w0, al0 = k.c[0], k.s[0], k.w[0], k.al[0]
    ex, ey = _rot(c0, s0, model.saddle_com[0], model.saddle_com[1])
    ms = model.saddle_mass
    w0sq = w0 * w0 if omega_sq is None else omega_sq[0]
    sfx = ms * (base.acceleration[0] - al0 * ey - w0sq * ex - gx)
    sfy = ms * (base.acceleration[1] + al0 * ex - w0sq * ey - gy)
    sn = model.saddle_inertia * al0 + ex * sfy - ey * sfx

    # applied loads: point in the loaded link's frame, direction in LOAD_FRAME's (or world)
    cl, sl = _lead(_LOAD_AT_LINK, k.c), _lead(_LOAD_AT_LINK, k.s)
    px, py = _rot(cl, sl, col(model.load_point[:, 0]), col(model.load_point[:, 1]))
    px = px + _lead(_LOAD_AT_LINK, k.ox)
    py = py + _lead(_LOAD_AT_LINK, k.oy)
    in_frame = col(jnp.asarray(_LOAD_IN_LINK_FRAME))
    cf = in_frame * _lead(_LOAD_FRAME_OF, k.c) + (1.0 - in_frame)
    sf = in_frame * _lead(_LOAD_FRAME_OF, k.s)
    ux, uy = _rot(cf, sf, col(model.load_direction[:, 0]), col(model.load_direction[:, 1]))
    mag = col(model.load_magnitude[_m.LOAD_KIND])
    lfx, lfy = mag * ux, mag * uy
    root = col(jnp.asarray(_ROOT))
    fx = fx + root * sfx[None] - _lead(_LOAD_ON_LINK, lfx)
    fy = fy + root * sfy[None] - _lead(_LOAD_ON_LINK, lfy)
    n = n + root * sn[None] - _lead(_LOAD_ON_LINK, px * lfy - py * lfx)

    Fx, Fy, N = (_lead(_SUBTREE_LINKS, x) for x in (fx, fy, n))
    return DynamicsResult(
        torques=N[1:] - (k.ox[1:] * Fy[1:] - k.oy[1:] * Fx[1:]),
        joint_forces=jnp.stack([Fx[1:], Fy[1:]], axis=1),
        horse_force=jnp.stack([Fx[0], Fy[0]]),
        horse_moment=N[0],
    )


def rnea(model: RiderModel, base: BaseState, q, qd, qdd) -> DynamicsResult:
    """Inverse dynamics in the natural layout (leading batch axes), no input checks.
    Shapes as in :func:`inverse_dynamics`."""
    out = rnea_rows(model, *to_rows(base, q, qd, qdd))
    return DynamicsResult(
        torques=jnp.moveaxis(out.torques, 0, -1),
        joint_forces=jnp.moveaxis(out.joint_forces, (0, 1), (-2, -1)),
        horse_force=jnp.moveaxis(out.horse_force, 0, -1),
        horse_moment=out.horse_moment,
    )


_rnea_jit = jax.jit(rnea)


def check_base_state(base: BaseState) -> BaseState:
    """Shape and finiteness checks of a BaseState (finiteness only when concrete)."""
    if not isinstance(base, BaseState):
        raise TypeError(f"base must be a jrider.BaseState, got {type(base).__name__}")
    out = []
    for name, v in zip(BaseState._fields, base):
        vec = name in ("position", "velocity", "acceleration")
        if isinstance(v, jax.core.Tracer):
            out.append(v)
            continue
        arr = np.asarray(v, dtype=np.float64)
        if vec and (arr.ndim == 0 or arr.shape[-1] != 2):
            raise ValueError(f"BaseState.{name} must have trailing dimension 2 (x, y), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            idx = tuple(np.argwhere(~np.isfinite(arr))[0])
            raise ValueError(f"BaseState.{name} has a non-finite value at index {idx}")
        out.append(jnp.asarray(arr))
    return BaseState(*out)


def inverse_dynamics(model: RiderModel, base: BaseState, q, qd, qdd) -> DynamicsResult:
    """Joint torques and the horse's wrench for a prescribed motion.

    model: :class:`RiderModel`; base: :class:`BaseState` of link 1 at M4, fields (..., 2) or
    (...,); q, qd, qdd: (..., 10) joint angles [rad], rates [rad/s], accelerations
    [rad/s^2] in the order A, B, C, L5, T12, D, E, F, T1, CS1. Leading axes broadcast.
    Inputs are checked (shapes; finiteness when concrete) before any computation.
    """
    if not isinstance(model, RiderModel):
        raise TypeError(f"model must be a jrider.RiderModel, got {type(model).__name__}")
    q = check_joint_vector("q", q)
    qd = check_joint_vector("qd", qd)
    qdd = check_joint_vector("qdd", qdd)
    base = check_base_state(base)
    return _rnea_jit(model, base, q, qd, qdd)
