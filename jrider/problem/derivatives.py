"""Closed-form derivatives of [r; h; g] (:func:`jrider.problem.functions.stacked`).

The inverse dynamics at one time depends on a only through that time's 30 angles, rates
and accelerations z (row r*10 + j: derivative order r of joint j) and gives 13 outputs
there (10 torques, the horse's force and moment). z is affine in a, with a constant
Jacobian dz/da that is block diagonal over the joints (:mod:`jrider.problem.blocks`).
So:

* the Jacobian of [r; g] is the per-time Jacobians (13, 30), in closed form from the
  pair form of the dynamics (:mod:`jrider.physics.dynamics_pairs`), mapped to a by
  dz/da, then through the rows' layout (affine in the outputs);
* the Hessian of w·[r; g] is a sum over times of per-time blocks (30, 30), also in
  closed form, weighted by the transpose of the rows' layout applied to w;
* each equality is a function of one time's angles minus its value at t0: its weighted
  Hessian is a sum over times too, from 10 tangents of its gradient;
* the Gram part JFᵀ diag(d) JF of the interior point's iteration is a sum over times of
  rows_oᵀ diag(e) rows_o (each row of r and g is one output at one time times a
  constant), added to the second-order blocks before the one map to a.

The band rows (functions.band_rows: the conditions at t0, the traced path times and the
band grid times, kinematics only) are affine in per-time quantities of one time's angles
each: their Jacobian from 10 forward tangents of those quantities, their weighted
Hessian a sum over times of blocks from 10 tangents of the gradient, both mapped to a by
joint blocks; the path times' joint blocks are built from their traced design maps.

Each function takes the static :class:`DerivativeData` first, then (a, p).
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics import dynamics_pairs as _pairs
from jrider.physics.dynamics import rnea_rows_compact
from jrider.physics.types import BaseState
from jrider.problem import functions as _fn
from jrider.problem.blocks import JointBlocks, joint_blocks, map_to_params, sum_over_times
from jrider.problem.parameterisation import PiecewisePolynomial, boundary_values
from jrider.problem.trajectory import saddle_rows

__all__ = ["DerivativeData", "derivative_data", "stacked_and_jacobian", "stacked_hessian",
           "stacked_derivatives"]


class DerivativeData(NamedTuple):
    """Static data of the derivatives.

    layout:          the functions' :class:`~jrider.problem.functions.Layout`;
    rows:            the live equality rows;
    state_blocks:    dz/da at Layout.all, (T_all, 30, n) as joint blocks;
    equality_blocks: d theta/da at Layout.equality, (T_eq, 10, n) as joint blocks;
    band_grid_blocks: d theta/da at Layout.band_times as joint blocks, or None (no bands).
    """

    layout: _fn.Layout
    rows: _fn.EqualityRows
    state_blocks: JointBlocks
    equality_blocks: JointBlocks
    band_grid_blocks: JointBlocks = None

    @property
    def n_residual(self) -> int:
        return self.layout.n_residual

    @property
    def n_output_rows(self) -> int:
        """Rows of r from the inverse dynamics' outputs (the smoothing rows follow)."""
        return 13 * self.layout.n_quadrature

    @property
    def n_equality(self) -> int:
        return int(self.rows.live.size)


class JointState(NamedTuple):
    """The inverse dynamics' inputs at Layout.all: the saddle (rows layout) and q, qd,
    qdd (10, T_all)."""

    base: BaseState
    q: jax.Array
    qd: jax.Array
    qdd: jax.Array


class FirstOrder(NamedTuple):
    """[r; h; g] (M,) and its Jacobian (M, n), with what the second order reuses: the
    pair form's coefficients and state, the per-time Jacobians rows_o (T, 13, 30)
    [t, o, k], the linear part of the rows' layout at this point (outputs -> OutputRows)
    and the outputs (torques (10, T), horse_force (2, T), horse_moment (T,))."""

    F: jax.Array
    JF: jax.Array
    coef: Any
    state: Any
    rows_o: jax.Array
    rows_jvp: Callable
    outputs: tuple


def derivative_data(spec: PiecewisePolynomial, lay: _fn.Layout, rows: _fn.EqualityRows) -> DerivativeData:
    """The DerivativeData of a problem with angles ``spec``."""
    T_all = lay.all.times.size
    dz_da = np.stack([m.G.reshape(T_all, 10, -1) for m in lay.all.maps], axis=1)
    dz_da = dz_da.reshape(T_all, 30, spec.n_params)
    T_eq = lay.equality.times.size
    G_eq = lay.equality.maps[0].G.reshape(T_eq, 10, spec.n_params)
    band = None
    if lay.conditions.bands:
        G_b = _fn.band_grid_map(lay).G
        band = joint_blocks(G_b.reshape(lay.band_times.size, 10, spec.n_params), spec.joint_slices)
    return DerivativeData(lay, rows, joint_blocks(dz_da, spec.joint_slices),
                          joint_blocks(G_eq, spec.joint_slices), band)


def gradient_tangents(fn, z, seeds):
    """The tangents of grad fn at z along each of ``seeds`` (stacked on a leading axis):
    Hessian-vector products, forward over reverse."""
    grad = jax.grad(fn)
    return jax.vmap(lambda v: jax.jvp(grad, (z,), (v,))[1])(jnp.asarray(seeds))


def _traced_basis(spec: PiecewisePolynomial, times, orders, width: int):
    """The joint blocks' basis (T, R, n_j, width) of the design map at traced times (T,)."""
    T, n_j = times.shape[0], spec.n_joints
    maps = spec.traced_design_matrices(times, orders)
    D = jnp.stack([m.G.reshape(T, n_j, -1) for m in maps], axis=1)      # (T, R, n_j, n)
    cols = [jnp.pad(D[:, :, j, sl], ((0, 0), (0, 0), (0, width - (sl.stop - sl.start))))
            for j, sl in enumerate(spec.joint_slices)]
    return jnp.stack(cols, axis=2)


def state_blocks(dd: DerivativeData, p) -> JointBlocks:
    """dz/da at Layout.all then the path times, as joint blocks (static when K = 0)."""
    lay = dd.layout
    if lay.path_slots == 0:
        return dd.state_blocks
    width = dd.state_blocks.basis.shape[-1]
    path = _traced_basis(lay.spec, jnp.asarray(p.path_times, jnp.float64), (0, 1, 2), width)
    return JointBlocks(jnp.concatenate([jnp.asarray(dd.state_blocks.basis), path]),
                       dd.state_blocks.keep)


def band_blocks(dd: DerivativeData, p) -> JointBlocks:
    """d theta/da at the band rows' times (functions.band_sampling: t0, the path times,
    then the band grid times), as joint blocks."""
    lay = dd.layout
    width = dd.state_blocks.basis.shape[-1]
    t = jnp.concatenate([jnp.full((1,), lay.spec.t0), jnp.asarray(p.path_times, jnp.float64)])
    basis = _traced_basis(lay.spec, t, (0,), width)
    if dd.band_grid_blocks is not None:
        basis = jnp.concatenate([basis, jnp.asarray(dd.band_grid_blocks.basis)])
    return JointBlocks(basis, dd.state_blocks.keep)


def joint_state(dd: DerivativeData, a, p) -> JointState:
    """The inverse dynamics' inputs at Layout.all (then the path times)."""
    b = boundary_values(p.posture, p.rate, p.acceleration)
    s = _fn.all_sampling(dd.layout, p)
    th, thd, thdd = (m(a, b) for m in s.maps)
    return JointState(saddle_rows(p, s.times).rows, th.T, thd.T, thdd.T)


def per_time_seeds(T: int, n_j: int) -> np.ndarray:
    """(n_j, T, n_j): tangent j is joint j's unit vector at every one of T times. Of a
    function that sums functions of one time's angles each, its tangents along these
    give every time's derivative in that time's angles at once."""
    return np.broadcast_to(np.eye(n_j)[:, None, :], (n_j, T, n_j))


def _band_jacobian(dd: DerivativeData, a, p):
    """The band rows u (n_band,) and their Jacobian (n_band, n): each time's quantities
    depend on that time's angles alone, so 10 tangents give their per-time Jacobians,
    mapped to a by the joint blocks, then through the rows' layout (affine in them)."""
    lay = dd.layout
    s = _fn.band_sampling(lay, a, p)
    quantities = lambda th: _fn.band_quantities(lay, s.saddle_angle, th, p)
    Q, dQ = jax.vmap(lambda v: jax.jvp(quantities, (s.angles,), (v,)))(per_time_seeds(*s.angles.shape))
    dQ_da = map_to_params(jnp.moveaxis(dQ, 0, -1), band_blocks(dd, p))     # (n_q, T_b, n)
    u, rows_jvp = jax.linearize(lambda q: _fn.band_rows_of(lay, q, p), Q[0])
    return u, jax.vmap(rows_jvp, in_axes=-1, out_axes=-1)(jnp.moveaxis(dQ_da, 0, 1))


def _band_hessian(dd: DerivativeData, a, p, w_band):
    """The Hessian (n, n) of w·[u - c; -u - c] in a, w_band (2 n_band,) in those halves:
    a sum over the band times of per-time blocks from 10 tangents."""
    lay, nb = dd.layout, dd.layout.n_band
    s = _fn.band_sampling(lay, a, p)
    n_q = len(lay.conditions.drifts) + len(lay.conditions.bands)
    zeros = jnp.zeros(s.angles.shape[:1] + (n_q,))
    c = jax.vjp(lambda q: _fn.band_rows_of(lay, q, p), zeros)[1](w_band[:nb] - w_band[nb:])[0]
    He = gradient_tangents(lambda th: jnp.sum(c * _fn.band_quantities(lay, s.saddle_angle, th, p)),
                           s.angles, per_time_seeds(*s.angles.shape))          # [j, t, l]
    return sum_over_times(jnp.moveaxis(He, 1, 0), band_blocks(dd, p))


def first_order(dd: DerivativeData, a, p) -> FirstOrder:
    """[r; h; g] and its Jacobian: r and g from the per-time Jacobians in closed form,
    h by reverse mode (n_eq cotangents instead of n tangents)."""
    lay = dd.layout
    js = joint_state(dd, a, p)
    out = rnea_rows_compact(p.model, *js)
    coef = _pairs.pair_coefficients(p.model)
    state = _pairs.pair_state(p.model, *js)
    rows_o = _pairs.jacobian_rows(coef, state)
    d_dz = (rows_o[:, :10], rows_o[:, 10:12], rows_o[:, 12])     # [t, o, k]
    blocks = state_blocks(dd, p)
    d_da = tuple(map_to_params(d, blocks) for d in d_dz)
    outs = (out.torques, out.horse_force, out.horse_moment)
    (res, tl), rows_jvp = jax.linearize(lambda *o: _fn.output_rows(lay, *o, p), *outs)
    J_res, J_tl = jax.vmap(rows_jvp, in_axes=-1, out_axes=-1)(*d_da)
    h, eq_vjp = jax.vjp(lambda x: _fn.live_equality(lay, dd.rows, x, p), a)
    J_h = jax.vmap(lambda c: eq_vjp(c)[0])(jnp.eye(h.shape[0], dtype=h.dtype))
    if lay.n_band:
        u, J_u = _band_jacobian(dd, a, p)
        tl, J_tl = _fn.join_inequality(tl, u, _fn.band_bounds(lay, p)), _fn.join_inequality(J_tl, J_u)
    r_s, J_s = _smoothing_jacobian(dd, a, p)
    F, JF = jnp.concatenate([res, r_s, h, tl]), jnp.concatenate([J_res, J_s, J_h, J_tl])
    return FirstOrder(F, JF, coef, state, rows_o, rows_jvp, outs)


def _smoothing_jacobian(dd: DerivativeData, a, p):
    """The smoothing rows (affine in a) and their constant Jacobian; (0,), (0, n) without."""
    lay = dd.layout
    if not lay.smoothing:
        return jnp.zeros((0,)), jnp.zeros((0, a.shape[0]))
    return _fn.smoothing_rows(lay, a, p), jnp.sqrt(p.smoothing) * jnp.asarray(_fn.acceleration_map(lay)[0])


def rows_transpose(dd: DerivativeData, p) -> Callable:
    """(rows_r, rows_g) -> the 13 outputs at each time (13, T_all): the transpose of the
    linear part of the rows' layout (output_rows is affine in the outputs)."""
    lay, T_all = dd.layout, dd.layout.all.times.size + dd.layout.path_slots
    zeros = (jnp.zeros((10, T_all)), jnp.zeros((2, T_all)), jnp.zeros((T_all,)))
    vjp = jax.vjp(lambda *o: _fn.output_rows(lay, *o, p), *zeros)[1]
    return lambda rows_r, rows_g: jnp.concatenate(
        [v.reshape(-1, T_all) for v in vjp(_fn.OutputRows(rows_r, rows_g))])


def equality_hessian(dd: DerivativeData, a, p, w_h):
    """The Hessian (n, n) of w_h·h in a: each row is a function of one time's angles
    minus the same at t0, so a sum over times of blocks from 10 tangents."""
    lay, rows = dd.layout, dd.rows
    b = boundary_values(p.posture, p.rate, p.acceleration)
    w_all = jnp.zeros((rows.n_all,), w_h.dtype).at[rows.live].set(w_h)
    He = gradient_tangents(lambda th: jnp.dot(w_all, _fn.equality_of(lay, th, p)),
                           lay.equality.maps[0](a, b),
                           per_time_seeds(lay.equality.times.size, 10))          # [j, t, l]
    return sum_over_times(jnp.moveaxis(He, 1, 0), dd.equality_blocks)


def second_order(dd: DerivativeData, a, p, w, coef, state, extra=None):
    """The Hessian (n, n) of w·[r; h; g] in a, w (M,), at the pair form's coefficients
    and state there. extra: more per-time blocks (T, 30, 30) to sum with r's and g's."""
    n_res, n_eq = dd.n_residual, dd.n_equality
    # the smoothing rows (after the outputs' in r) are affine: no second order
    w_r, w_h, w_g = w[:dd.n_output_rows], w[n_res:n_res + n_eq], w[n_res + n_eq:]
    w_g, w_band = _fn.split_inequality(dd.layout, w_g)
    Hz = _pairs.weighted_hessian_blocks(coef, state, rows_transpose(dd, p)(w_r, w_g))
    H = sum_over_times(Hz if extra is None else Hz + extra, state_blocks(dd, p))
    if n_eq:
        H = H + equality_hessian(dd, a, p, w_h)
    if dd.layout.n_band:
        H = H + _band_hessian(dd, a, p, w_band)
    return H


def stacked_and_jacobian(dd: DerivativeData, a, p):
    """([r; h; g] (M,), its Jacobian (M, n))."""
    fo = first_order(dd, a, p)
    return fo.F, fo.JF


def stacked_hessian(dd: DerivativeData, a, p, w):
    """The Hessian (n, n) of w·[r; h; g] in a."""
    coef = _pairs.pair_coefficients(p.model)
    return second_order(dd, a, p, w, coef, _pairs.pair_state(p.model, *joint_state(dd, a, p)))


def stacked_derivatives(dd: DerivativeData, a, p, weights):
    """(F, JF, H) at a: F = [r; h; g], JF its Jacobian, H the Hessian of w·F plus
    JFᵀ diag(d) JF for (w, d) = weights(F), sharing the pair form's state."""
    n_res, n_eq = dd.n_residual, dd.n_equality
    fo = first_order(dd, a, p)
    w, d = weights(fo.F)
    n_out = dd.n_output_rows
    d_r, d_s, d_h, d_g = d[:n_out], d[n_out:n_res], d[n_res:n_res + n_eq], d[n_res + n_eq:]
    d_g, d_band = _fn.split_inequality(dd.layout, d_g)
    c_r, c_g = fo.rows_jvp(*(jnp.ones_like(o) for o in fo.outputs))
    e = rows_transpose(dd, p)(d_r * c_r, d_g * c_g)                    # (13, T)
    gram = jnp.einsum("tok,ot,tol->tkl", fo.rows_o, e, fo.rows_o)
    H = second_order(dd, a, p, w, fo.coef, fo.state, extra=gram)
    if dd.layout.smoothing:
        J_s = fo.JF[n_out:n_res]
        H = H + J_s.T @ (d_s[:, None] * J_s)
    if n_eq:
        J_h = fo.JF[n_res:n_res + n_eq]
        H = H + J_h.T @ (d_h[:, None] * J_h)
    if dd.layout.n_band:
        J_band = _fn.split_inequality(dd.layout, fo.JF[n_res + n_eq:])[1]
        H = H + J_band.T @ (d_band[:, None] * J_band)
    return fo.F, fo.JF, H
