"""Design maps that are block diagonal over the joints, and the products with them that
the closed-form derivatives need.

A design map D (T, R n_j, n) [t, r n_j + j, :] takes the parameters a (n,) to R
derivative orders of the n_j joint angles at T static times. Row (r, j) is nonzero only
in joint j's columns (a is joint-major: ``PiecewisePolynomial.joint_slices``), so every
product with D is a product with its per-joint blocks, p columns each instead of n.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

__all__ = ["JointBlocks", "joint_blocks", "sum_over_times", "map_to_params"]


class JointBlocks(NamedTuple):
    """A design map D (T, R n_j, n) as its joint blocks.

    basis: (T, R, n_j, p), p the most parameters of any joint (zero padded);
    keep:  (n,) the flat positions j p + k of a's entries, in a's order.
    """

    basis: np.ndarray
    keep: np.ndarray


def joint_blocks(D, joint_slices) -> JointBlocks:
    """The joint blocks of D (T, R n_j, n); ValueError if a row of joint j reaches outside
    joint_slices[j] or the slices do not tile a in order."""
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


def sum_over_times(H_t, D: JointBlocks):
    """sum_t D_tᵀ H_t D_t (n, n) from per-time blocks H_t (T, K, K) [t, k, l], K = R n_j
    (row r n_j + j): D_t is block diagonal, so the products are over (R, p) blocks."""
    T, R, n_j, p = D.basis.shape
    B = jnp.asarray(D.basis)
    H5 = H_t.reshape(T, R, n_j, R, n_j)                              # [t, r, j, s, i]
    E = jnp.einsum("trjsi,tsil->trjil", H5, B)
    H = jnp.einsum("trjk,trjil->jkil", B, E).reshape(n_j * p, n_j * p)
    return H[D.keep][:, D.keep]


def map_to_params(d, D: JointBlocks):
    """Per-time derivatives d (T, ..., K) [t, ., r n_j + j] in the angles, rates and
    accelerations -> the same in a, (..., T, n)."""
    T, R, n_j, p = D.basis.shape
    d5 = d.reshape(d.shape[:-1] + (R, n_j))
    out = jnp.einsum("t...rj,trjk->...tjk", d5, jnp.asarray(D.basis))
    return out.reshape(out.shape[:-2] + (n_j * p,))[..., D.keep]
