"""Sweeps with limits at every instant: :func:`jrider.refine` member by member.

    res = refine_sweep(problem, weights=W)        # a Problem with limits="every_instant"
    res.holds (B,)   res.rounds (B,)   res.sweep.solution.params (B, n)

Each round is one :func:`jrider.sweep.sweep` of the members still refining in each slot
bucket (``slot_buckets``: the fewest slots of SLOT_BUCKETS that hold a member's path
times; a round then costs about what its members' times need, not what the member with
the most needs). The path times are a traced ProblemParams leaf, so every member carries
its own (``overrides`` ``path_times`` (B, K)) and a bucket compiles once. After each
round every member's solution is checked on the dense grid (:func:`jrider.problem.refine.violating_times`); a
CONVERGED member that breaks a limit beyond its tolerance gets the times of its local
maxima and takes part in the next round, from its last solution (warm started with
``warm_start=True``, as in :func:`jrider.refine`). A member stops when its
check holds (``holds``), when its solve gives no CONVERGED verdict, when no time is left
to add, or after ``max_rounds`` solves. The result holds every member in the widest
bucket used, those solved in fewer slots widened (:func:`_widened`). With
``slot_buckets=False`` every member is solved in the problem's slots; where a member needs
more path times than it has, the slots double (one new compile), as in
:func:`jrider.refine`, and that round solves every member in the new structure (the
finished ones again, from their solutions, counted in their ``rounds``).
"""
from __future__ import annotations

import time
from typing import NamedTuple

import jax
import numpy as np

from jrider.problem.core import PATH_SLOTS, Problem
from jrider.problem.functions import inequality_row_map, n_inequality
from jrider.problem.refine import Tolerances, check
from jrider.solver import Status, warm_start_flag
from jrider.sweep.batch import member_params

__all__ = ["RefinedSweep", "SLOT_BUCKETS", "refine_sweep", "slot_bucket"]


class RefinedSweep(NamedTuple):
    """What :func:`refine_sweep` returns.

    sweep: a SweepResult holding every member's last round (solution, status, params
    with each member's ``path_times``, terms); holds (B,): CONVERGED and every limit held
    on the dense grid; rounds (B,): solves per member; problem: the problem with the
    final number of path slots; tolerances; seconds: wall time of every round's sweep
    (compilation included) and of the dense checks."""

    sweep: object
    holds: np.ndarray
    rounds: np.ndarray
    problem: Problem
    tolerances: Tolerances
    seconds: float

    @property
    def converged(self) -> np.ndarray:
        """(B,) CONVERGED and held on the dense grid."""
        return (np.asarray(self.sweep.solution.status) == Status.CONVERGED) & self.holds


def _merge(total, part, idx):
    """total's members idx replaced by part's (numpy pytrees with a leading batch axis)."""
    def put(t, p):
        t = np.array(t, copy=True)
        t[idx] = p
        return t
    return jax.tree_util.tree_map(put, total, part)


#: the path slots a member is solved in (``slot_buckets=True``): the fewest of these that
#: hold its path times, doubling beyond the last. An iteration costs about linearly in the
#: slots, void ones included (docs/problem.md), and most members need far fewer than the
#: most that any member needs; each bucket is one structure, compiled once
SLOT_BUCKETS = (0, 8, 16, 32)


def slot_bucket(n_times: int, buckets=SLOT_BUCKETS) -> int:
    """The fewest slots of ``buckets`` (then doubling the last) that hold n_times."""
    for b in buckets:
        if b >= n_times:
            return int(b)
    b = max(int(buckets[-1]), 1)
    while b < n_times:
        b *= 2
    return b


def refine_sweep(problem: Problem, *, weights=None, postures=None, overrides=None, x0=None,
                 tolerances: Tolerances = Tolerances(), max_rounds: int = 8, log=None,
                 warm_start: bool = False, slot_buckets: bool = True,
                 **sweep_options) -> RefinedSweep:
    """Sweep ``problem`` over weights (B, 12), postures (B, 10) and/or overrides
    {ProblemParams field: (B, ...)}, each member refined until its limits hold on the
    dense grid (module docstring). x0: (n,) or (B, n) starts (default a = 0);
    sweep_options: passed to every round's :func:`jrider.sweep.sweep` (schedule, chunk,
    options, ...); log: a callable given one line per round, or None; warm_start: the
    rounds after the first start warm, as in :func:`jrider.refine`; slot_buckets: each
    member is solved in the fewest path slots of SLOT_BUCKETS that hold its path times
    (the first round in none); False: every member in ``problem``'s slots (PATH_SLOTS if
    it has none), doubled for all where one needs more."""
    from jrider.sweep.core import sweep
    if not isinstance(problem, Problem):
        raise TypeError(f"refine_sweep needs a jrider Problem, got {type(problem).__name__}")
    if not isinstance(tolerances, Tolerances):
        raise TypeError(f"tolerances must be a Tolerances, got {tolerances!r}")
    if isinstance(max_rounds, bool) or not isinstance(max_rounds, (int, np.integer)) or max_rounds < 1:
        raise ValueError(f"max_rounds must be an integer >= 1, got {max_rounds!r}")
    if not isinstance(slot_buckets, (bool, np.bool_)):
        raise TypeError(f"slot_buckets must be a bool, got {slot_buckets!r}")
    warm_start = warm_start_flag(warm_start)
    overrides = dict(overrides or {})
    if "path_times" in overrides:
        raise ValueError("refine_sweep sets the path times itself; leave path_times out of overrides")
    if slot_buckets:
        prob = problem.with_path_slots(0)
    else:
        prob = problem if problem.path_slots else problem.with_path_slots(PATH_SLOTS)
    start = time.perf_counter()
    B = _batch_size(prob, weights, postures, overrides, x0)
    # the path times vary from the first round (all void), so that every round of one
    # structure runs the same compiled program
    void = np.full((B, prob.path_slots), prob.t0)
    res = sweep(prob, weights=weights, postures=postures, x0=x0,
                overrides={**overrides, "path_times": void}, **sweep_options)
    times = [np.zeros(0) for _ in range(B)]
    holds, rounds = np.zeros(B, bool), np.ones(B, int)
    todo = np.arange(B)
    for k in range(max_rounds):
        next_todo = []
        for i in todo:
            if Status(int(np.asarray(res.solution.status)[i])) != Status.CONVERGED:
                continue
            member = prob._at(member_params(res.params, res.varied, int(i)))
            chk = check(member, np.asarray(res.solution.params)[i], tolerances)
            holds[i] = chk.holds
            if chk.new.size:
                times[i] = np.concatenate([times[i], chk.new])
                next_todo.append(int(i))
        if log is not None:
            log(f"round {k}: {len(todo)} members solved, {int(holds.sum())} of {B} hold; "
                f"{len(next_todo)} go on; {time.perf_counter() - start:.1f} s")
        todo = np.asarray(next_todo, int)
        if todo.size == 0 or k + 1 == max_rounds:
            break
        if slot_buckets:
            groups: dict = {}
            for i in todo:
                groups.setdefault(slot_bucket(times[i].size), []).append(int(i))
        else:
            slots = prob.path_slots
            while slots < max(times[i].size for i in todo):
                slots *= 2
            if slots != prob.path_slots:
                # another structure: every member is solved again in it (those already
                # done from their solutions, at their path times), so that one batched
                # Solution holds them all
                todo = np.arange(B)
            groups = {slots: [int(i) for i in todo]}
        for K, idx in sorted(groups.items()):
            idx = np.asarray(idx, int)
            part_prob = problem.with_path_slots(K)
            PT = np.full((idx.size, K), prob.t0)
            for r, i in enumerate(idx):
                PT[r, :times[i].size] = np.sort(times[i])
            sub = {f: jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], getattr(res.params, f))
                   for f in res.varied if f != "path_times"}
            part = sweep(part_prob, overrides={**sub, "path_times": PT},
                         x0=np.asarray(res.solution.params)[idx], warm_start=warm_start,
                         **sweep_options)
            res, prob = _merged(res, prob, part, part_prob, idx)
        rounds[todo] += 1
    return RefinedSweep(res, holds, rounds, prob, tolerances, time.perf_counter() - start)


def _batch_size(prob, weights, postures, overrides, x0) -> int:
    from jrider.sweep.batch import prepare_batch
    return prepare_batch(prob, weights=weights, postures=postures, overrides=overrides, x0=x0).size


def _widened(res, prob: Problem, wide: Problem):
    """res (solved in ``prob``'s path slots) as if solved in ``wide``'s (at least as many):
    the void slots' inequality rows inactive, with zero multipliers."""
    if wide.path_slots == prob.path_slots:
        return res
    rows = inequality_row_map(prob.layout, wide.layout)
    sol = res.solution
    lay = wide.layout
    B, ni = np.asarray(sol.params).shape[0], n_inequality(lay)
    z = np.zeros((B, ni))
    z[:, rows] = np.asarray(sol.multipliers_ineq)
    active = np.zeros((B, ni), bool)
    active[:, rows] = np.asarray(sol.active_ineq)
    pt = np.asarray(res.params.path_times)
    pt = np.concatenate([pt, np.full((B, wide.path_slots - pt.shape[-1]), wide.t0)], axis=1)
    return res._replace(solution=sol._replace(multipliers_ineq=z, active_ineq=active),
                        params=res.params.replace(path_times=pt))


def _merged(res, prob: Problem, part, part_prob: Problem, idx):
    """(res with members idx replaced by part's, the structure of the result): the one of
    prob and part_prob with more path slots, the other result widened to it."""
    wide = part_prob if part_prob.path_slots > prob.path_slots else prob
    res, part = _widened(res, prob, wide), _widened(part, part_prob, wide)
    B = res.size
    seconds = dict(compile_seconds=res.compile_seconds + part.compile_seconds,
                   solve_seconds=res.solve_seconds + part.solve_seconds)
    if len(idx) == B:       # every member solved again: part is the result
        return part._replace(x0=res.x0, **seconds), wide
    pt = np.array(res.params.path_times, copy=True)
    pt[idx] = np.asarray(part.params.path_times)
    return res._replace(
        solution=_merge(res.solution, part.solution, idx),
        status=_statuses(res.status, part.status, idx),
        params=res.params.replace(path_times=pt),
        terms=None if res.terms is None else _merge(res.terms, part.terms, idx),
        raw_terms=None if res.raw_terms is None else _merge(res.raw_terms, part.raw_terms, idx),
        **seconds), wide


def _statuses(total, part, idx):
    """total's status names, members idx replaced by part's."""
    out = list(total)
    for r, i in enumerate(idx):
        out[int(i)] = part[r]
    return tuple(out)
