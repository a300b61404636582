"""Multi-start: the trot problem has several local optima, and which one a solve reaches
depends on its start, so solve from n starts as one sweep over the starts and keep the
distinct optima.

    res = multistart(problem, n=64, seed=0)
    res.best.objective, res.best.params; res.optima[k].objective / .params / .count
"""
from __future__ import annotations

import time
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jrider.problem.start import coarse_start
from jrider.solver import Solution, SolverOptions, Status
from jrider.sweep import members as _members
from jrider.sweep.batch import resolve
from jrider.sweep.core import run_batch, status_names


class LocalOptimum(NamedTuple):
    """One distinct local optimum: objective J, params a (n,), count of starts that reached
    it, their indices (members), how many of them the solver declared CONVERGED, and the
    largest violation among them."""

    objective: float
    params: np.ndarray
    count: int
    members: tuple
    n_converged: int
    max_violation: float


class MultistartResult(NamedTuple):
    """What :func:`multistart` returns.

    best:          unbatched Solution of the best member (lowest objective among the
                   feasible ones; least violation if none is feasible).
    best_index:    its member index; best_feasible: whether it is feasible.
    optima:        distinct feasible local optima, lowest objective first.
    starts:        (n, n_params) the starts; solutions: batched Solution (n members);
    status:        (n,) status names; compile_seconds, solve_seconds.
    """

    best: Solution
    best_index: int
    best_feasible: bool
    optima: tuple
    starts: np.ndarray
    solutions: Solution
    status: tuple
    compile_seconds: float
    solve_seconds: float


#: the depth (rad) inside the angle limits at which starts are centred where a = 0 is
#: outside them, halved until such a centre exists
CENTRE_MARGIN = 0.05


def interior_centre(A, b, *, margin: float = CENTRE_MARGIN) -> np.ndarray:
    """The point nearest a = 0 at least ``margin`` inside A a <= b (each row's own units),
    the margin halved until the limits leave that much room (down to 1e-6; none: a
    ValueError). a = 0 itself where it is inside already (b >= margin)."""
    A, b = np.asarray(A, np.float64), np.asarray(b, np.float64)
    if np.all(b >= margin):
        return np.zeros(A.shape[1])
    from jrider.solver.qp import solve_qp
    n = A.shape[1]
    while margin >= 1e-6:
        d = np.asarray(solve_qp(jnp.eye(n), jnp.zeros(n), A, jnp.asarray(b - margin),
                                max_iter=200, tol=1e-12).d)
        if np.all(A @ d <= b - 0.5 * margin):
            return d
        margin *= 0.5
    raise ValueError(f"a = 0 is outside the angle limits A a <= b (by up to {float(-np.min(b)):.3g}) "
                     f"and they leave no point 1e-6 inside them: cannot centre the starts")


def feasible_starts(A, b, n: int, *, seed: int = 0, spread: float = 0.5,
                    include_zero: bool = True, shrink: float = 0.95) -> np.ndarray:
    """n starts a = c + z, z ~ N(0, spread^2 I), z scaled toward 0 until A a <= b, about
    the centre c = :func:`interior_centre`: a = 0 where it is within the limits (a
    boundary posture within them held), otherwise the nearest point CENTRE_MARGIN inside
    them (a periodic trot's a = 0 is every angle at 0). The first is a = 0 itself when
    ``include_zero`` (the solver projects it onto the limits, as a solve from a = 0
    does). Returns (n, n_params)."""
    b = np.asarray(b, dtype=np.float64)
    rng = np.random.default_rng(seed)
    n_par = A.shape[1] if A is not None else None
    if n_par is None:
        raise ValueError("feasible_starts needs the affine limits A")
    z = rng.normal(scale=spread, size=(n, n_par))
    if A.shape[0] == 0:
        if include_zero:
            z[0] = 0.0
        return z
    A = np.asarray(A, np.float64)
    c = interior_centre(A, b) if np.any(b < 0) else np.zeros(n_par)
    room = b - A @ c                                          # >= 0
    Az = z @ A.T                                              # (n, nl)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(Az > 0, room[None, :] / Az, np.inf)
    scale = np.minimum(1.0, shrink * ratio.min(axis=1))
    X = c[None, :] + z * scale[:, None]
    if include_zero:
        X[0] = 0.0
    return X


def cluster_optima(objective, params, feasible, converged, violation, *,
                   objective_rtol: float = 1e-6, params_tol: float = 1e-3) -> tuple:
    """Group feasible members whose objectives agree to ``objective_rtol`` (relative) and
    whose params lie within ``params_tol * (1 + |a_rep|)`` (Euclidean) of the cluster's
    representative (its lowest member). Returns LocalOptimum tuple, lowest J first."""
    J = np.asarray(objective, dtype=np.float64)
    X = np.asarray(params, dtype=np.float64)
    idx = [int(i) for i in np.argsort(J) if feasible[i] and np.isfinite(J[i])]
    clusters = []                         # [rep_index, members]
    for i in idx:
        for c in clusters:
            r = c[0]
            if abs(J[i] - J[r]) <= objective_rtol * max(abs(J[r]), 1e-300) and \
                    np.linalg.norm(X[i] - X[r]) <= params_tol * (1.0 + np.linalg.norm(X[r])):
                c[1].append(i)
                break
        else:
            clusters.append([i, [i]])
    return tuple(LocalOptimum(objective=float(J[r]), params=X[r].copy(), count=len(m),
                              members=tuple(m), n_converged=int(sum(bool(converged[k]) for k in m)),
                              max_violation=float(np.max(np.asarray(violation)[m])))
                 for r, m in clusters)


def best_member(objective, violation, *, feasibility_tol: float = 1e-6):
    """(best index, feasible (n,) bool): the feasible member (violation <= feasibility_tol,
    both finite) with the lowest objective, or, if none is feasible, the least-violation
    member. The rule :func:`multistart` picks its ``best`` by."""
    J = np.asarray(objective, dtype=np.float64)
    V = np.asarray(violation, dtype=np.float64)
    feas = _members.feasible(V, feasibility_tol) & np.isfinite(J)
    if feas.any():
        return int(np.flatnonzero(feas)[np.argmin(J[feas])]), feas
    return int(np.nanargmin(np.where(np.isfinite(V), V, np.inf))), feas


def multistart(problem, *, n: int = 64, seed: int = 0, spread: float = 0.5,
               include_zero: bool = True, include_coarse: bool = False,
               options: Optional[SolverOptions] = None,
               chunk: Optional[int] = None, feasibility_tol: float = 1e-6,
               objective_rtol: float = 1e-6, params_tol: float = 1e-3, mesh=None,
               progress=None, schedule: str = "auto") -> MultistartResult:
    """Solve ``problem`` from n starts drawn inside the angle box (see
    :func:`feasible_starts`; spread in units of the design vector) as a sweep over the
    starts (``chunk`` and ``schedule`` as in :func:`jrider.sweep.sweep`: by default one
    worker per core on CPUs, in processes from PROCESSES_FROM starts and threads below;
    min(n, DEFAULT_CHUNK) at once on accelerators), then return the best feasible member and the
    distinct local optima (:func:`cluster_optima`). A member is feasible when its max
    violation (scaled, as the NLP scales its constraints) is <= ``feasibility_tol``.
    include_coarse: the next start after a = 0 is :func:`jrider.coarse_start`'s (a
    Problem with more than COARSE_PIECES pieces; its solve, and its compile the first
    time, count in ``solve_seconds``), so that the best member is never worse than the
    coarse-start solve."""
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if not spread >= 0:
        raise ValueError(f"spread must be >= 0, got {spread}")
    prob, nlp, base = resolve(problem)
    if include_coarse and prob is None:
        raise TypeError("include_coarse needs a jrider Problem, not a bare NLP")
    if include_coarse and n < 1 + bool(include_zero):
        raise ValueError(f"include_coarse with include_zero needs n >= 2, got {n}")
    if nlp.linear_A is not None:
        b = np.asarray(jax.device_get(nlp.linear_b(base)))
        X0 = feasible_starts(np.asarray(nlp.linear_A), b, n, seed=seed, spread=spread,
                             include_zero=include_zero)
    else:
        rng = np.random.default_rng(seed)
        X0 = rng.normal(scale=spread, size=(n, nlp.n_params))
        if include_zero:
            X0[0] = 0.0
    t_coarse = 0.0
    if include_coarse:
        t0 = time.perf_counter()
        X0[int(bool(include_zero))] = np.asarray(coarse_start(prob, options=options).params)
        t_coarse = time.perf_counter() - t0
    run = run_batch(problem, {}, X0, chunk=chunk, options=options, mesh=mesh, progress=progress,
                    schedule=schedule)
    sol = run.solution
    J = np.asarray(sol.objective)
    V = np.asarray(sol.max_violation)
    conv = np.asarray(sol.status) == Status.CONVERGED
    best, feas = best_member(J, V, feasibility_tol=feasibility_tol)
    optima = cluster_optima(J, sol.params, feas, conv, V, objective_rtol=objective_rtol,
                            params_tol=params_tol)
    return MultistartResult(best=jax.tree_util.tree_map(lambda x: x[best], sol), best_index=best,
                            best_feasible=bool(feas[best]), optima=optima, starts=X0,
                            solutions=sol, status=status_names(sol.status),
                            compile_seconds=run.compile_seconds,
                            solve_seconds=run.solve_seconds + t_coarse)
