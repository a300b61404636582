"""Forward kinematics of the planar rider tree, world frame (x forward, y down).

Every function works on arbitrary leading batch axes (time, scenarios) and computes one
sine/cosine pair per link; the tree is walked with static 0/1 ancestry matrices so that
XLA sees a handful of fused array operations, not a Python loop over links.
Internally positions are taken relative to M4 (the base origin): the dynamics never need
absolute positions, and the horse's forward travel (metres) would only cost precision.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics import model as _m
from jrider.physics._sincos import sincos
from jrider.physics.model import RiderModel
from jrider.physics.types import BaseState

_ANC_T = _m.ANCESTRY.T          # (10, 11): x_joints @ _ANC_T sums along each link's path
_JP = _m.JOINT_PARENT


class LinkKinematics(NamedTuple):
    """Structure-of-arrays kinematics, components (..., 11) or (..., 10); positions rel. M4.

    c, s: cos/sin of link angles; w, al: link angular velocity/acceleration;
    ox, oy / ovx, ovy / oax, oay: link-origin position (rel. M4), velocity, acceleration;
    cx, cy / cvx, cvy / cax, cay: CoM position (rel. M4), velocity, acceleration.
    """

    phi: jax.Array
    c: jax.Array
    s: jax.Array
    w: jax.Array
    al: jax.Array
    ox: jax.Array
    oy: jax.Array
    ovx: jax.Array
    ovy: jax.Array
    oax: jax.Array
    oay: jax.Array
    cx: jax.Array
    cy: jax.Array
    cvx: jax.Array
    cvy: jax.Array
    cax: jax.Array
    cay: jax.Array


class Kinematics(NamedTuple):
    """World-frame kinematics (absolute positions). Shapes: (..., 11) / (..., 11, 2) per link,
    (..., 10, 2) per joint. Units m, m/s, m/s^2, rad, rad/s, rad/s^2."""

    link_angle: jax.Array
    link_rate: jax.Array
    link_angular_acceleration: jax.Array
    joint_position: jax.Array
    joint_velocity: jax.Array
    joint_acceleration: jax.Array
    com_position: jax.Array
    com_velocity: jax.Array
    com_acceleration: jax.Array


def link_angles(model: RiderModel, base_angle, q):
    """Link angles phi (..., 11) [rad] from the base angle (...,) and joint angles (..., 10)."""
    return jnp.asarray(base_angle)[..., None] + (q + model.joint_offset) @ _ANC_T


def link_kinematics_rows(model: RiderModel, base: BaseState, q, qd, qdd) -> LinkKinematics:
    """Kinematics in component-first ("batch-last") layout; each field a list of 11 arrays.

    base: BaseState with vector fields (2, *batch) and scalars (*batch); q, qd, qdd:
    (10, *batch); model unbatched (``vmap`` over riders). For one sample this is the same
    as the natural layout. The tree is unrolled link by link (parents first), so under a
    batch every operation is elementwise over contiguous batch rows and XLA fuses the walk
    into a few loops: much faster on CPU than (10 x 11) products over a minor axis of 10.
    """
    zero = jnp.zeros_like(base.angle)
    phi, w, al = [base.angle], [base.rate], [base.angular_acceleration]
    ox, oy = [zero], [zero]
    ovx, ovy = [base.velocity[0]], [base.velocity[1]]
    oax, oay = [base.acceleration[0]], [base.acceleration[1]]
    s0, c0 = sincos(phi[0])
    c, s = [c0], [s0]
    rx, ry = model.joint_placement[:, 0], model.joint_placement[:, 1]
    for j in range(10):
        p = int(_JP[j])
        phi.append(phi[p] + q[j] + model.joint_offset[j])
        w.append(w[p] + qd[j])
        al.append(al[p] + qdd[j])
        sj, cj = sincos(phi[-1])
        c.append(cj)
        s.append(sj)
        dx = c[p] * rx[j] - s[p] * ry[j]
        dy = s[p] * rx[j] + c[p] * ry[j]
        w2 = w[p] * w[p]
        ox.append(ox[p] + dx)
        oy.append(oy[p] + dy)
        ovx.append(ovx[p] - w[p] * dy)
        ovy.append(ovy[p] + w[p] * dx)
        oax.append(oax[p] - al[p] * dy - w2 * dx)
        oay.append(oay[p] + al[p] * dx - w2 * dy)
    cx, cy, cvx, cvy, cax, cay = [], [], [], [], [], []
    kx, ky = model.com[:, 0], model.com[:, 1]
    for i in range(11):
        ex = c[i] * kx[i] - s[i] * ky[i]
        ey = s[i] * kx[i] + c[i] * ky[i]
        ww = w[i] * w[i]
        cx.append(ox[i] + ex)
        cy.append(oy[i] + ey)
        cvx.append(ovx[i] - w[i] * ey)
        cvy.append(ovy[i] + w[i] * ex)
        cax.append(oax[i] - al[i] * ey - ww * ex)
        cay.append(oay[i] + al[i] * ex - ww * ey)
    return LinkKinematics(phi=phi, c=c, s=s, w=w, al=al, ox=ox, oy=oy, ovx=ovx, ovy=ovy,
                          oax=oax, oay=oay, cx=cx, cy=cy, cvx=cvx, cvy=cvy, cax=cax, cay=cay)


def _lead(M, x):
    """Static matrix M (k, l) applied along the leading (link) axis of x (l, *batch)."""
    return jnp.tensordot(jnp.asarray(M, x.dtype), x, axes=1)


def _col(v, ndim_batch: int):
    """(k,) parameter as (k, 1, ..., 1), to broadcast against (k, *batch)."""
    return jnp.reshape(v, jnp.shape(v) + (1,) * ndim_batch)


_PARENT_OF_JOINT = np.eye(_m.N_LINKS)[_JP]      # (10, 11) one-hot: row j picks link JP[j]


def link_kinematics_compact(model: RiderModel, base: BaseState, q, qd, qdd,
                            omega_sq=None) -> LinkKinematics:
    """The same kinematics as :func:`link_kinematics_rows`, each field one (11, *batch)
    array, written with the static ancestry matrix along the link axis instead of a walk
    link by link.

    omega_sq: (11, *batch) or None. If given, the squared absolute link rates w^2 in the
    centripetal terms of the accelerations (oax, oay, cax, cay) are taken from it instead
    of from qd: the accelerations, and so the inverse dynamics, depend on the rates only
    through w^2 (a planar chain has no cross terms w_i w_k in absolute coordinates), and
    are affine in it, which the structured Hessian of the problem uses. The velocities
    (w, ovx, ..., cvy) still come from qd.

    Why both: this form traces to a third of the operations, so its derivatives compile
    about 7x faster (trot, n_p = 8: Hessian of the stacked function 19.0 s -> 2.6 s), but
    the dense (11 x 10) products cost more flops than the walk's adds: its Jacobian runs
    about 2x slower on CPU (3.1 vs 1.6 ms; ``python benchmarks/compile.py``). The
    problems' solver functions use it throughout, with reverse-mode Jacobians (see
    :mod:`jrider.physics.dynamics`).
    """
    nb = q.ndim - 1
    col = lambda v: _col(v, nb)
    phi = base.angle[None] + _lead(_m.ANCESTRY, q + col(model.joint_offset))
    w = base.rate[None] + _lead(_m.ANCESTRY, qd)
    al = base.angular_acceleration[None] + _lead(_m.ANCESTRY, qdd)
    s, c = sincos(phi)
    cp, sp, wp, alp = (_lead(_PARENT_OF_JOINT, x) for x in (c, s, w, al))
    rx, ry = col(model.joint_placement[:, 0]), col(model.joint_placement[:, 1])
    dx = cp * rx - sp * ry                          # joint j's origin from its parent's
    dy = sp * rx + cp * ry
    if omega_sq is None:
        ww, w2 = w * w, wp * wp                     # own and parent's squared rates
    else:
        ww, w2 = omega_sq, _lead(_PARENT_OF_JOINT, omega_sq)
    ox, oy = _lead(_m.ANCESTRY, dx), _lead(_m.ANCESTRY, dy)
    ovx = base.velocity[0][None] + _lead(_m.ANCESTRY, -wp * dy)
    ovy = base.velocity[1][None] + _lead(_m.ANCESTRY, wp * dx)
    oax = base.acceleration[0][None] + _lead(_m.ANCESTRY, -alp * dy - w2 * dx)
    oay = base.acceleration[1][None] + _lead(_m.ANCESTRY, alp * dx - w2 * dy)
    kx, ky = col(model.com[:, 0]), col(model.com[:, 1])
    ex = c * kx - s * ky
    ey = s * kx + c * ky
    return LinkKinematics(
        phi=phi, c=c, s=s, w=w, al=al, ox=ox, oy=oy, ovx=ovx, ovy=ovy, oax=oax, oay=oay,
        cx=ox + ex, cy=oy + ey, cvx=ovx - w * ey, cvy=ovy + w * ex,
        cax=oax - al * ey - ww * ex, cay=oay + al * ex - ww * ey)


def to_rows(base: BaseState, *joint_arrays):
    """Natural layout (..., 2)/(..., 10) -> component-first (2, ...)/(10, ...)."""
    b = BaseState(*(jnp.moveaxis(jnp.asarray(f), -1, 0) if i < 3 else jnp.asarray(f)
                    for i, f in enumerate(base)))
    return (b,) + tuple(jnp.moveaxis(jnp.asarray(x), -1, 0) for x in joint_arrays)


def link_kinematics(model: RiderModel, base: BaseState, q, qd, qdd) -> LinkKinematics:
    """Structure-of-arrays kinematics of all links (see :class:`LinkKinematics`)."""
    rows = to_rows(base, q, qd, qdd)
    k = link_kinematics_rows(model, *rows)
    return LinkKinematics(*(jnp.stack(jnp.broadcast_arrays(*f), axis=-1) for f in k))


def _origins(model: RiderModel, c, s):
    """World joint vectors d (..., 10) x2 and link origins rel. M4 (..., 11) x2."""
    rx, ry = model.joint_placement[..., 0], model.joint_placement[..., 1]
    cp, sp = c[..., _JP], s[..., _JP]
    dx = cp * rx - sp * ry
    dy = sp * rx + cp * ry
    return dx, dy, dx @ _ANC_T, dy @ _ANC_T


def _com_offsets(model: RiderModel, c, s):
    kx, ky = model.com[..., 0], model.com[..., 1]
    return c * kx - s * ky, s * kx + c * ky


def forward_kinematics(model: RiderModel, base: BaseState, q, qd, qdd) -> Kinematics:
    """Position, velocity and acceleration of every joint and link CoM, world frame.

    base: link 1's motion at M4; q, qd, qdd: (..., 10) joint angles [rad] and derivatives.
    """
    k = link_kinematics(model, base, q, qd, qdd)
    p0 = base.position[..., None, :]
    st = lambda x, y: jnp.stack([x, y], axis=-1)
    return Kinematics(
        link_angle=k.phi, link_rate=k.w, link_angular_acceleration=k.al,
        joint_position=st(k.ox[..., 1:], k.oy[..., 1:]) + p0,
        joint_velocity=st(k.ovx[..., 1:], k.ovy[..., 1:]),
        joint_acceleration=st(k.oax[..., 1:], k.oay[..., 1:]),
        com_position=st(k.cx, k.cy) + p0,
        com_velocity=st(k.cvx, k.cvy),
        com_acceleration=st(k.cax, k.cay),
    )


def com_offsets(model: RiderModel, base_angle, q):
    """CoM positions relative to M4, (..., 11, 2) [m], from posture alone (no rates)."""
    phi = link_angles(model, base_angle, q)
    c, s = jnp.cos(phi), jnp.sin(phi)
    _, _, ox, oy = _origins(model, c, s)
    ex, ey = _com_offsets(model, c, s)
    return jnp.stack([ox + ex, oy + ey], axis=-1)


def link_origin_offsets(model: RiderModel, base_angle, q):
    """Link origins (the joints, link 1's at M4) relative to M4, (..., 11, 2) [m], from
    posture alone."""
    phi = link_angles(model, base_angle, q)
    _, _, ox, oy = _origins(model, jnp.cos(phi), jnp.sin(phi))
    return jnp.stack([ox, oy], axis=-1)


def rider_com_offset(model: RiderModel, base_angle, q):
    """The rider's centre of mass relative to M4, (..., 2) [m].

    Counts the 11 rider segments (pelvis included, saddle excluded: the saddle is not the
    rider).
    """
    r = com_offsets(model, base_angle, q)
    m = model.mass
    return jnp.sum(m[..., :, None] * r, axis=-2) / jnp.sum(m, axis=-1)[..., None]


def foot_com_offset(model: RiderModel, base_angle, q):
    """The foot's (link 4) centre of mass relative to M4, (..., 2) [m]."""
    return com_offsets(model, base_angle, q)[..., 3, :]
