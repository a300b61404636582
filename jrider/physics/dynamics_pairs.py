"""The inverse dynamics of the planar rider in pair form, for closed-form first and
second derivatives along a trajectory.

In complex notation (x + i y, world frame) every link-fixed vector v of link k is
v e_k with e_k = exp(i phi_k), its second time derivative (i alpha_k - u_k) v e_k with
u_k = omega_k^2, and a planar cross product is x cross y = Im(conj(x) y). Every position
in :func:`jrider.physics.dynamics.rnea_rows_compact` is a sum of link-fixed vectors, every
acceleration a sum of link-fixed vectors times X_k = i alpha_k - u_k plus the base's
acceleration, and every output is a cross product of the two, or a sum of forces. So
each moment output o (the 10 joint torques, the horse's moment about M4) is

    out_o = sum_ab Im((K_oab X_b + K0_oab) E_ab) + sum_a Im((L_oa G + L0_oa) conj(e_a))
            + sum_b I_ob alpha_b,       E_ab = conj(e_a) e_b = exp(i (phi_b - phi_a)),

and the horse's force (complex) is F = sum_b (P_b X_b + P0_b) e_b + m_total G + F_world,
with G = a_base - g and constant coefficients that depend on the model alone
(:func:`pair_coefficients`): K from the masses and the link geometry, K0, L0, P0 and
F_world from the applied loads. The derivatives in phi, alpha and u are then sums over
the 11 x 11 pairs, with no automatic differentiation (:func:`jacobian_rows`,
:func:`weighted_hessian_blocks`); the variables of a trajectory map to them linearly
(phi = base angle + ANCESTRY (q + offset), alpha likewise from qdd, u = omega^2 with
omega = base rate + ANCESTRY qd).

Layouts as in rnea_rows_compact: link arrays (11, T), joint arrays (10, T), outputs in
the order torques (10), horse force x, y, horse moment (13 rows). Checked against
rnea_rows_compact and jax.jacfwd / jax.hessian in tests/test_dynamics_pairs.py.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics import model as _m
from jrider.physics.model import RiderModel
from jrider.physics.types import BaseState

_N = _m.N_LINKS
_ANC = _m.ANCESTRY                                     # (11, 10)
_JP = np.asarray(_m.JOINT_PARENT)                      # parent link of joint j
# the links whose wrench a moment output sums: row j < 10 the subtree joint j carries
# (links of the subtree of link j + 1), row 10 every link (the horse's moment)
_SUM_OVER = np.vstack([_m.SUBTREE, np.ones((1, _N))])  # (11, 11)
# the point each moment is taken about: joint j's origin (link j + 1's), or M4
_ABOUT = np.vstack([np.eye(_N)[1:], np.zeros((1, _N))])  # (11 outputs, 11 links) one-hot


# Aᵀ M A = M.reshape(121) @ _A_KRON and Aᵀ diag(d) A = d @ _A_DIAG, (10, 10) flattened
_A_KRON = np.einsum("ai,bj->abij", _ANC, _ANC).reshape(_N * _N, -1)
_A_DIAG = np.einsum("ai,aj->aij", _ANC, _ANC).reshape(_N, -1)


class PairCoefficients(NamedTuple):
    """Model-dependent coefficients of the pair form (module docstring), complex128.
    K, K0 (11 outputs, 11, 11); L, L0 (11, 11); I (11, 11) real; P, P0 (11,);
    m_total () real; F_world () complex."""

    K: jnp.ndarray
    K0: jnp.ndarray
    L: jnp.ndarray
    L0: jnp.ndarray
    I: jnp.ndarray
    P: jnp.ndarray
    P0: jnp.ndarray
    m_total: jnp.ndarray
    F_world: jnp.ndarray


def _cplx(xy):
    return xy[..., 0] + 1j * xy[..., 1]


def pair_coefficients(model: RiderModel) -> PairCoefficients:
    """The pair-form coefficients of one model (unbatched leaves; vmap for a batch)."""
    r = _cplx(model.joint_placement)                               # (10,)
    kappa = _cplx(model.com)                                       # (11,)
    # O[i, k]: link i's origin in link-fixed vectors, sum of joint placements r_j (in the
    # frame of joint j's parent k) over the joints j on the path to link i
    at_parent = np.eye(_N)[_JP]                                    # (10, 11): joint -> parent
    O = jnp.asarray(_ANC) @ (r[:, None] * at_parent)              # (11, 11)
    C = O + jnp.diag(kappa)                                        # link CoMs
    m = model.mass
    about = jnp.asarray(_ABOUT) @ O                                # (11 outputs, 11)
    D = C[None, :, :] - about[:, None, :]                          # [o, i, a]: CoM_i - point_o
    S = jnp.asarray(_SUM_OVER) * m[None, :]                        # [o, i]
    K = jnp.einsum("oi,oia,ib->oab", S, jnp.conj(D), C)
    L = jnp.einsum("oi,oia->oa", S, jnp.conj(D))
    I = jnp.asarray(_SUM_OVER) * model.inertia[None, :]
    # the saddle: a body fixed to link 1 (index 0), in the horse's wrench only
    ks = _cplx(model.saddle_com)
    ms = model.saddle_mass
    K = K.at[10, 0, 0].add(ms * jnp.conj(ks) * ks)
    L = L.at[10, 0].add(ms * jnp.conj(ks))
    I = I.at[10, 0].add(model.saddle_inertia)
    P = jnp.einsum("i,ib->b", m, C).at[0].add(ms * ks)
    # applied loads: force l = mag * dir (times e_F in frame F, or in the world) at the
    # point o_L + pi e_L of link L; each takes -l and -(p x l) from its link's wrench
    K0 = jnp.zeros_like(K)
    L0 = jnp.zeros_like(L)
    P0 = jnp.zeros_like(P)
    F_world = jnp.zeros((), K.dtype)
    pi = _cplx(model.load_point)
    for l_ in range(len(_m.LOAD_NAMES)):
        link, frame = int(_m.LOAD_LINK[l_]), int(_m.LOAD_FRAME[l_])
        f = model.load_magnitude[int(_m.LOAD_KIND[l_])] * _cplx(model.load_direction[l_])
        p = O[link] + pi[l_] * jnp.eye(_N)[link]                   # (11,) link-fixed parts
        carried = jnp.asarray(_SUM_OVER[:, link])                  # (11 outputs,)
        Q = carried[:, None] * (p[None, :] - about)                # [o, a]
        if frame >= 0:
            K0 = K0.at[:, :, frame].add(-jnp.conj(Q) * f)
            P0 = P0.at[frame].add(-f)
        else:
            L0 = L0 + (-jnp.conj(Q) * f)
            F_world = F_world - f
    m_total = jnp.sum(m) + ms
    return PairCoefficients(K, K0, L, L0, I, P, P0, m_total, F_world)


class PairState(NamedTuple):
    """Per-time quantities of the pair form: e (11, T), X (11, T) complex; omega (11, T);
    G (T,) complex."""

    e: jnp.ndarray
    X: jnp.ndarray
    omega: jnp.ndarray
    G: jnp.ndarray


def pair_state(model: RiderModel, base: BaseState, q, qd, qdd) -> PairState:
    """q, qd, qdd (10, T); base in rows layout (fields (2, T) / (T,))."""
    A = jnp.asarray(_ANC)
    phi = base.angle[None] + A @ (q + model.joint_offset[:, None])
    omega = base.rate[None] + A @ qd
    alpha = base.angular_acceleration[None] + A @ qdd
    e = jax.lax.complex(jnp.cos(phi), jnp.sin(phi))
    G = (base.acceleration[0] - model.gravity[0]) + 1j * (base.acceleration[1] - model.gravity[1])
    return PairState(e, 1j * alpha - omega * omega, omega, G)


def values(c: PairCoefficients, st: PairState):
    """(moments (11, T): torques then the horse's moment; horse force (2, T))."""
    E = jnp.conj(st.e.T)[:, :, None] * st.e.T[:, None, :]            # [t, a, b]
    Y = (jnp.einsum("oab,bt->toab", c.K, st.X) + c.K0[None]) * E[:, None]
    Z = (c.L[None] * st.G[:, None, None] + c.L0[None]) * jnp.conj(st.e.T)[:, None, :]
    alpha = jnp.imag(st.X)
    mom = jnp.imag(Y.sum((2, 3)) + Z.sum(2)).T + c.I @ alpha
    F = ((c.P[:, None] * st.X + c.P0[:, None]) * st.e).sum(0) + c.m_total * st.G + c.F_world
    return mom, jnp.stack([jnp.real(F), jnp.imag(F)])


def jacobian_rows(c: PairCoefficients, st: PairState):
    """d out / d z (T, 13, 30) [t, o, r*10 + j]: the 13 outputs (torques, horse force x,
    y, horse moment) in the 30 variables (q, qd, qdd) of each time."""
    ce = jnp.conj(st.e.T)                                          # (T, 11) conj(e_a)
    Xe = (st.X * st.e).T                                           # (T, 11) X_b e_b
    # sums over one index of the pair terms Y_ab = (K_ab X_b + K0_ab) conj(e_a) e_b, as
    # products with K (dense matrix-vector products, no (T, 11, 11, 11) array)
    Kce = jnp.einsum("oab,ta->tob", c.K, ce)                       # sum_a K_ab conj(e_a)
    K0ce = jnp.einsum("oab,ta->tob", c.K0, ce)
    col = Kce * Xe[:, None] + K0ce * st.e.T[:, None]               # sum_a Y_ab, at b
    row = ce[:, None] * (jnp.einsum("oab,tb->toa", c.K, Xe)
                         + jnp.einsum("oab,tb->toa", c.K0, st.e.T))  # sum_b Y_ab, at a
    Z = (c.L[None] * st.G[:, None, None] + c.L0[None]) * ce[:, None, :]
    d_phi = jnp.real(col) - jnp.real(row) - jnp.real(Z)            # [t, o, p]
    KE = Kce * st.e.T[:, None]                                     # sum_a K_ab E_ab
    d_alpha = jnp.real(KE) + c.I[None]                             # [t, o, b]
    d_u = -jnp.imag(KE)
    W = (c.P[:, None] * st.X + c.P0[:, None]) * st.e               # (11, T) force parts
    Pe = c.P[:, None] * st.e
    # F: d/dphi_p = i W_p, d/dalpha_p = i P_p e_p, d/du_p = -P_p e_p; rows x = Re, y = Im
    f_phi = jnp.stack([-jnp.imag(W), jnp.real(W)]).transpose(2, 0, 1)       # [t, 2, p]
    f_alpha = jnp.stack([-jnp.imag(Pe), jnp.real(Pe)]).transpose(2, 0, 1)
    f_u = jnp.stack([-jnp.real(Pe), -jnp.imag(Pe)]).transpose(2, 0, 1)
    order = lambda mom, force: jnp.concatenate([mom[:, :10], force, mom[:, 10:]], axis=1)
    g_phi, g_alpha, g_u = order(d_phi, f_phi), order(d_alpha, f_alpha), order(d_u, f_u)
    A = jnp.asarray(_ANC)
    dq = g_phi @ A                                                 # [t, o, j]
    dqd = (g_u * 2.0 * st.omega.T[:, None, :]) @ A
    dqdd = g_alpha @ A
    return jnp.concatenate([dq, dqd, dqdd], axis=2)                # [t, o, k]


def weighted_hessian_blocks(c: PairCoefficients, st: PairState, w):
    """The Hessian of sum_o w[o, t] out_o(t) in the 30 variables (q, qd, qdd) of each
    time, (T, 30, 30) [t, k, l]; w (13, T) in the outputs' order (torques, force x, y,
    moment). In real arithmetic: E_ab = cos(phi_b - phi_a) + i sin(phi_b - phi_a)."""
    wm = jnp.concatenate([w[:10], w[12:]])                         # (11, T) moments
    Kw = jnp.einsum("ot,oab->tab", wm, c.K)                        # (T, 11, 11)
    K0w = jnp.einsum("ot,oab->tab", wm, c.K0)
    Lw = jnp.einsum("ot,oa->ta", wm, c.L) * st.G[:, None] + jnp.einsum("ot,oa->ta", wm, c.L0)
    co, si = jnp.real(st.e).T, jnp.imag(st.e).T                    # (T, 11)
    Ec = co[:, :, None] * co[:, None, :] + si[:, :, None] * si[:, None, :]
    Es = co[:, :, None] * si[:, None, :] - si[:, :, None] * co[:, None, :]
    Kr, Ki = jnp.real(Kw), jnp.imag(Kw)
    ReKE = Kr * Ec - Ki * Es                                       # Re(Kw_ab E_ab)
    ImKE = Kr * Es + Ki * Ec
    alpha, u = jnp.imag(st.X).T[:, None, :], -jnp.real(st.X).T[:, None, :]
    V = alpha * ReKE - u * ImKE + jnp.real(K0w) * Es + jnp.imag(K0w) * Ec   # Im(Y_ab)
    # singles: Im((L_p G + L0_p) conj(e_p)); the force Re(conj(wF) F), F = sum_p W_p
    Zw = jnp.imag(Lw) * co - jnp.real(Lw) * si                     # (T, 11)
    wF = (w[10] + 1j * w[11])[:, None]
    Pe = c.P[None, :] * st.e.T                                     # (T, 11)
    W = (c.P[None, :] * st.X.T + c.P0[None, :]) * st.e.T
    fW = jnp.real(jnp.conj(wF) * W)
    fPr, fPi = jnp.real(jnp.conj(wF) * Pe), jnp.imag(jnp.conj(wF) * Pe)
    # per-time second derivatives in (phi, alpha, u), each (T, 11, 11) [t, p, c]
    d_pp = V.sum(1) + V.sum(2) + Zw + fW
    colI, colR = ImKE.sum(1), ReKE.sum(1)
    g_u = -colI - fPr                                              # d f / d u
    two_w = 2.0 * st.omega.T                                       # (T, 11) du/domega
    # to (q, qd, qdd): phi and alpha move with ANCESTRY q (qdd), u with 2 omega ANCESTRY qd;
    # Aᵀ M A and Aᵀ diag(d) A as one matrix product each, for all blocks and times
    T = V.shape[0]
    full = jnp.stack([V + jnp.swapaxes(V, 1, 2), ImKE, ReKE * two_w[:, None, :]])
    diags = jnp.stack([d_pp, colI + fPr, (colR - fPi) * two_w, 2.0 * g_u])
    on_diag = (diags.reshape(4 * T, -1) @ _A_DIAG).reshape(4, T, 10, 10)
    H_qq, H_qa, H_qv = (full.reshape(3 * T, -1) @ _A_KRON).reshape(3, T, 10, 10) - on_diag[:3]
    H_vv = on_diag[3]                                              # Aᵀ diag(2 df/du) A
    zero = jnp.zeros_like(H_qq)
    return jnp.concatenate([
        jnp.concatenate([H_qq, H_qv, H_qa], axis=2),
        jnp.concatenate([jnp.swapaxes(H_qv, 1, 2), H_vv, zero], axis=2),
        jnp.concatenate([jnp.swapaxes(H_qa, 1, 2), zero, zero], axis=2)], axis=1)
