"""The batch of a sweep on the host: the varied ProblemParams fields stacked along a
leading member axis B, and the starts, validated with errors that name the member."""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping, NamedTuple, Optional

import jax
import numpy as np

from jrider.physics import model as _model
from jrider.problem.core import TERM_NAMES, Problem, ProblemParams, check_params
from jrider.solver.nlp import NLP

#: sweep keyword -> ProblemParams field
BATCH_FIELDS = {"weights": "weights", "postures": "posture", "models": "model", "saddles": "saddle"}
#: the ProblemParams fields that are pytrees (stacked leaf by leaf), not arrays
_PYTREE_FIELDS = ("model", "saddle")


class Batch(NamedTuple):
    """What :func:`prepare_batch` returns: varied {ProblemParams field: (B, ...) numpy, or
    a pytree with (B, ...) leaves}, x0 (B, n) starts, size B."""

    varied: dict
    x0: np.ndarray
    size: int


class Resolved(NamedTuple):
    """A sweep's problem: the Problem (None for a bare NLP), its NLP and base params."""

    problem: Optional[Problem]
    nlp: NLP
    base: Any


def resolve(problem) -> Resolved:
    """The Resolved form of a Problem or an NLP."""
    if isinstance(problem, Problem):
        return Resolved(problem, problem.nlp, problem.params)
    if isinstance(problem, NLP):
        return Resolved(None, problem, problem.params)
    raise TypeError(f"expected a jrider Problem or NLP, got {type(problem).__name__}")


def member_params(params: ProblemParams, varied, i: int) -> ProblemParams:
    """Member i of params whose fields ``varied`` carry a leading batch axis."""
    return params.replace(**{f: jax.tree_util.tree_map(lambda x: x[i], getattr(params, f))
                             for f in varied})


# ----------------------------------------------------------------- one field
def as_batch_array(name, x, shape_tail) -> np.ndarray:
    """x as a finite float64 array (B, *shape_tail)."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != len(shape_tail) + 1 or arr.shape[1:] != tuple(shape_tail):
        raise ValueError(f"{name} must have shape (B, {', '.join(map(str, shape_tail))}), "
                         f"got {arr.shape}")
    bad = ~np.isfinite(arr.reshape(arr.shape[0], -1))
    if bad.any():
        i, k = (int(v) for v in np.argwhere(bad)[0])
        raise ValueError(f"{name}: member {i} has a non-finite entry (index {k}: {arr.reshape(arr.shape[0], -1)[i, k]})")
    return arr


def _stacked_items(name, items, like):
    """The leaves of a sequence of pytrees shaped like ``like``, stacked."""
    items = list(items)
    if not items:
        raise ValueError(f"{name} is empty")
    ref = jax.tree_util.tree_structure(like)
    for i, it in enumerate(items):
        if jax.tree_util.tree_structure(it) != ref:
            raise ValueError(f"{name}: member {i} has a different structure from the "
                             f"problem's ({type(it).__name__}); members must share one kind")
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x, np.float64) for x in xs]), *items)


def stack_pytrees(name, items, like):
    """A batched pytree from a sequence of pytrees shaped like ``like``, or a pytree whose
    leaves already have a leading batch axis; every leaf finite, one batch size."""
    if isinstance(items, (list, tuple)):
        stacked = _stacked_items(name, items, like)
    else:
        if jax.tree_util.tree_structure(items) != jax.tree_util.tree_structure(like):
            raise ValueError(f"{name} must be a sequence of {type(like).__name__} or one with batched leaves")
        stacked = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), items)
    sizes = set()
    for (path, x), ref in zip(jax.tree_util.tree_leaves_with_path(stacked), jax.tree_util.tree_leaves(like)):
        if x.shape[1:] != np.shape(ref):
            raise ValueError(f"{name}{jax.tree_util.keystr(path)} must have shape (B, "
                             f"{', '.join(map(str, np.shape(ref)))}), got {x.shape}")
        sizes.add(x.shape[0])
        bad = ~np.isfinite(x.reshape(x.shape[0], -1))
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            raise ValueError(f"{name}: member {i} has a non-finite {jax.tree_util.keystr(path)}")
    if len(sizes) != 1:
        raise ValueError(f"{name}: leaves disagree on the batch size: {sorted(sizes)}")
    return stacked


def _check_weights(W):
    neg = W < 0
    if neg.any():
        i, k = (int(v) for v in np.argwhere(neg)[0])
        raise ValueError(f"weights: member {i} has weight {k} ({TERM_NAMES[k]}) = {W[i, k]} < 0")


def _check_postures(P, limits):
    lo, hi = limits[..., 0], limits[..., 1]
    out = (P < lo) | (P > hi)
    if out.any():
        i, j = (int(v) for v in np.argwhere(out)[0])
        lo_ij = np.broadcast_to(lo, P.shape)[i, j]
        hi_ij = np.broadcast_to(hi, P.shape)[i, j]
        raise ValueError(
            f"postures: member {i}, joint {_model.JOINT_NAMES[j]} = {np.rad2deg(P[i, j]):.3f} deg "
            f"is outside its limits [{np.rad2deg(lo_ij):.1f}, {np.rad2deg(hi_ij):.1f}] deg")


# ----------------------------------------------------------------- the batch
def _varied_fields(base: ProblemParams, given: dict, overrides: Mapping[str, Any]) -> dict:
    """{field: stacked value} from the sweep's keywords ``given`` {keyword: value or None}
    and ``overrides`` {field: value}: weights, the overrides, postures, models, saddles."""
    varied = {}
    if given["weights"] is not None:
        W = as_batch_array("weights", given["weights"], (12,))
        _check_weights(W)
        varied["weights"] = W
    taken = {BATCH_FIELDS[k] for k, v in given.items() if v is not None}
    for name, value in overrides.items():
        if name not in {f.name for f in dataclasses.fields(ProblemParams)}:
            raise ValueError(f"unknown ProblemParams field {name!r} in overrides")
        if name in varied or name in taken:
            raise ValueError(f"{name} given twice")
        like = getattr(base, name)
        if name in _PYTREE_FIELDS:
            varied[name] = stack_pytrees(name, value, like)
        else:
            varied[name] = as_batch_array(name, value, np.shape(like))
    if given["postures"] is not None:
        varied["posture"] = as_batch_array("postures", given["postures"], (10,))
    for key in ("models", "saddles"):
        if given[key] is not None:
            varied[BATCH_FIELDS[key]] = stack_pytrees(key, given[key], getattr(base, BATCH_FIELDS[key]))
    return varied


def _given_starts(x0, n: int):
    """x0 given as (n,) or (B, n), finite; None stays None."""
    if x0 is None:
        return None
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.shape != (n,):
        x0 = as_batch_array("x0", x0, (n,))
    if not np.all(np.isfinite(x0)):
        raise ValueError("x0 has non-finite entries")
    return x0


def _batch_size(varied: dict, x0) -> int:
    """B, the one batch size of the varied fields and the starts (1 if none varies)."""
    sizes = {k: jax.tree_util.tree_leaves(v)[0].shape[0] for k, v in varied.items()}
    if x0 is not None and x0.ndim == 2:
        sizes["x0"] = x0.shape[0]
    if len(set(sizes.values())) > 1:
        raise ValueError(f"batch sizes disagree: {sizes}")
    B = next(iter(sizes.values())) if sizes else 1
    if B < 1:
        raise ValueError("empty batch")
    return B


def _check_members(base: ProblemParams, varied: dict, B: int) -> None:
    """The postures within their limits, then every member with the problem's own checks
    (where more than weights, models and saddles vary)."""
    if "posture" in varied:
        lim = np.asarray(varied.get("angle_limits", base.angle_limits))
        _check_postures(varied["posture"], lim)
    if set(varied) - {"weights", "model", "saddle"}:
        for i in range(B):
            try:
                check_params(member_params(base.replace(**varied), tuple(varied), i))
            except ValueError as e:
                raise ValueError(f"member {i}: {e}") from None


def prepare_batch(problem, *, weights=None, postures=None, models=None, saddles=None,
                  overrides: Optional[Mapping[str, Any]] = None, x0=None) -> Batch:
    """Validate and stack the batch inputs (see :func:`jrider.sweep.sweep`). Returns the
    :class:`Batch` (varied fields, x0 (B, n), B); errors name the offending member."""
    _, nlp, base = resolve(problem)
    if not isinstance(base, ProblemParams):
        raise TypeError("sweep needs a problem whose params are ProblemParams")
    given = dict(weights=weights, postures=postures, models=models, saddles=saddles)
    varied = _varied_fields(base, given, overrides or {})
    n = nlp.n_params
    x0 = _given_starts(x0, n)
    B = _batch_size(varied, x0)
    x0 = np.zeros((B, n)) if x0 is None else np.broadcast_to(x0, (B, n)).copy()
    _check_members(base, varied, B)
    return Batch(varied, x0, B)
