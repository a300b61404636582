"""A batch's members on the host: every leaf's leading axis is the member.

Shared by the sweep's stages (the augmented Lagrangian's second stage, the exchange)
that take some members out of a batch, solve them again and put the results back.
"""
from __future__ import annotations

import jax
import numpy as np


def take(tree, idx):
    """The members ``idx`` (an int or an index array) of every leaf of ``tree``."""
    return jax.tree_util.tree_map(lambda v: np.asarray(v)[idx], tree)


def put(full, idx, part):
    """A copy of ``full`` with members ``idx`` replaced by ``part``'s rows (leaf by leaf;
    None stays None: a bare NLP's sweep has no cost terms)."""
    def one(f, p):
        f = np.array(f)
        f[idx] = p
        return f
    return jax.tree_util.tree_map(one, full, part)


def feasible(max_violation, tol: float) -> np.ndarray:
    """(B,) bool: max violation finite and <= tol."""
    v = np.asarray(max_violation, dtype=np.float64)
    return np.isfinite(v) & (v <= tol)
