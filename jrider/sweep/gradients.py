"""dJ*/dparams of every member of a sweep, from its solutions (any schedule): the envelope
theorem (:func:`jrider.solver.objective_gradient`) vmapped over the members.

    res = jrider.sweep(problem, weights=W)
    g = jrider.sweep.gradients(problem, res)       # ProblemParams, every leaf (B, ...)
    g.weights                                       # (B, 12): dJ*_b / dw = c(a*_b)

The gradient needs only each member's a*, multipliers and active set, which every
schedule returns; members that did not converge have NaN gradients.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jrider.solver import _Structure, objective_gradient

#: the compiled batched gradient, per (NLP structure, varied fields)
_PROGRAMS: dict = {}


def _program(nlp, axes, varied):
    key = (_Structure(nlp), tuple(varied))
    if key not in _PROGRAMS:
        one = lambda sol, p: objective_gradient(nlp, sol, params=p)
        _PROGRAMS[key] = jax.jit(jax.vmap(one, in_axes=(0, axes)))
    return _PROGRAMS[key]


def _in_axes(params, varied):
    """The vmap axes of a sweep's params: 0 for the varied fields, None for the others."""
    fields = {f: (0 if f in varied else None) for f in params.__dataclass_fields__}
    return params.replace(**fields)


def gradients(problem, result, *, chunk: int = 256):
    """dJ*/dparams (a ProblemParams, every leaf with a leading axis B) of the members of
    ``result`` (a :class:`jrider.sweep.SweepResult` of ``problem``), in chunks of
    ``chunk`` members (one compiled program)."""
    nlp = getattr(problem, "nlp", problem)
    axes = _in_axes(result.params, result.varied)
    fn = _program(nlp, axes, result.varied)
    B = result.size
    parts = []
    for lo in range(0, B, chunk):
        idx = np.arange(lo, min(lo + chunk, B))
        pad = np.concatenate([idx, np.full(chunk - idx.size, idx[-1])]) if B > chunk else idx
        sol = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[pad], result.solution)
        p = jax.tree_util.tree_map(
            lambda ax, sub: sub if ax is None else jax.tree_util.tree_map(lambda x: jnp.asarray(x)[pad], sub),
            axes, result.params, is_leaf=lambda x: x is None)
        parts.append(jax.tree_util.tree_map(lambda g: np.asarray(g)[:idx.size], fn(sol, p)))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts)
