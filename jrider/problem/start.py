"""Starting points for a solve: the coarse-to-fine start.

    start = coarse_start(problem)                 # solve the 4-piece problem, project it
    sol = jrider.solve(problem, x0=start.params)

The trot has several local optima, and which one a solve reaches depends on its start.
From a = 0, the interior point on a fine parameterisation (12 pieces) takes many short
steps before it speeds up, and tends to end at higher optima than from the projection of
the coarse problem's solution (the thesis' 4 pieces: one parameter a joint). With 8
pieces the coarse start ends lower on fewer than half of the weightings, so it is an
explicit choice, not the default of :func:`jrider.solve` (``jrider trot`` uses it from 12
pieces; ``python benchmarks/solver.py --coarse`` compares the two starts).
"""
from __future__ import annotations

import operator
import warnings
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jrider.problem.core import Problem
from jrider.problem.parameterisation import boundary_values, projection
from jrider.solver import Solution, SolverOptions, solve

__all__ = ["CoarseStart", "coarse_start", "projected", "COARSE_PIECES"]

#: Pieces of the coarse problem by default: the thesis' parameterisation (one parameter
#: per joint with the default C2 cubics and fixed periodic ends).
COARSE_PIECES = 4


class CoarseStart(NamedTuple):
    """What :func:`coarse_start` returns.

    params:   (n,) the start for the problem: the coarse solution's angles projected onto
              the problem's pieces (exactly the same angles when the pieces nest).
    problem:  the coarse Problem (same params, grid rule, constraints).
    solution: the coarse problem's Solution. Any status gives a start: the thesis' 4-piece
              trot is INFEASIBLE, and its least-violation point is a good start.
    """

    params: jnp.ndarray
    problem: Problem
    solution: Solution


def coarse_start(problem: Problem, *, pieces: int = COARSE_PIECES, params=None,
                 options: SolverOptions | None = None) -> CoarseStart:
    """Solve ``problem`` with its angles in ``pieces`` pieces from a = 0 and project the
    result onto the problem's pieces (:func:`jrider.problem.parameterisation.projection`).

    pieces: fewer than the problem's, and with at least one free parameter; exact when the
    problem's piece count is a multiple of it (4 -> 8, 12). params: the problem's
    parameters (default ``problem.params``). options: for the coarse solve (default
    SolverOptions()). The coarse problem is a new structure: its first solve compiles it.
    On concrete arrays only (not under jit or vmap); for a batch, ``sweep(problem, ...,
    x0="coarse")`` does the same member by member.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"coarse_start needs a jrider Problem, got {type(problem).__name__}")
    try:
        pieces = operator.index(pieces)
    except TypeError:
        raise TypeError(f"pieces must be an integer, got {pieces!r}") from None
    n_p = problem.spec.n_pieces
    if not 1 <= pieces < n_p:
        raise ValueError(f"pieces must be between 1 and the problem's {n_p - 1}, got {pieces}")
    coarse = problem.with_pieces(pieces)       # ValueError if it has no free parameter
    p = problem.params if params is None else params
    sol = solve(coarse.nlp, params=p, options=options)
    return CoarseStart(jnp.asarray(projected(coarse, sol.params, p, problem)), coarse, sol)


def projected(coarse: Problem, a, params, problem: Problem) -> np.ndarray:
    """Parameters a (..., coarse.n_params) of ``coarse`` projected onto ``problem``'s
    pieces, for the boundary values of ``params`` (ProblemParams; leaves may carry the
    same batch axes): (..., problem.n_params), numpy. A member whose a is not finite (a
    NON_FINITE solve) starts from a = 0, with a RuntimeWarning naming it."""
    a = np.asarray(a, np.float64)
    b = np.asarray(boundary_values(params.posture, params.rate, params.acceleration), np.float64)
    out = np.asarray(projection(coarse.spec, problem.spec)(a, b), np.float64)
    bad = ~np.all(np.isfinite(out), axis=-1)
    if np.any(bad):
        where = "" if out.ndim == 1 else f" of members {np.flatnonzero(bad).tolist()}"
        warnings.warn(f"the {coarse.spec.n_pieces}-piece solution{where} is not finite: "
                      f"a = 0 instead", RuntimeWarning, stacklevel=2)
        out = np.where(bad[..., None], 0.0, out)
    return out
