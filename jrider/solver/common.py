"""What both methods share: the problem's sizes, its feasibility measure and the
fraction to the boundary."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.solver.nlp import NLP


class Sizes(NamedTuple):
    """The NLP's sizes: parameters n, residuals m, equalities ne, nonlinear inequalities
    ni, affine inequalities nl."""

    n: int
    m: int
    ne: int
    ni: int
    nl: int


def sizes(nlp: NLP, p) -> Sizes:
    """The NLP's :class:`Sizes` at params p (by shape evaluation: no computation)."""
    a = jax.ShapeDtypeStruct((nlp.n_params,), jnp.float64)
    size = lambda fn: 0 if fn is None else int(np.prod(jax.eval_shape(fn, a, p).shape))
    nl = 0 if nlp.linear_A is None else int(np.shape(nlp.linear_A)[0])
    return Sizes(nlp.n_params, size(nlp.residual), size(nlp.equality),
                 size(nlp.inequality), nl)


def feasibility(F, x, A, b, sz: Sizes):
    """max(|h|, g+, (A x - b)+), 0 without constraints. F: (m+ne+ni,) = [r; h; g] at x;
    A: (nl, n), numpy or jax; b: (nl,)."""
    h, g = F[sz.m:sz.m + sz.ne], F[sz.m + sz.ne:]
    parts = [jnp.abs(h), jnp.maximum(g, 0.0), jnp.zeros(1, x.dtype)]
    if sz.nl:
        parts.append(jnp.maximum(jnp.asarray(A) @ x - b, 0.0))
    return jnp.max(jnp.concatenate(parts))


def max_step(v, dv, tau=1.0):
    """Largest alpha in (0, 1] with v + alpha dv >= (1 - tau) v (v > 0): the fraction to
    the boundary (tau = 1: v + alpha dv >= 0)."""
    ratio = jnp.where(dv < 0, -tau * v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio, initial=jnp.inf))
