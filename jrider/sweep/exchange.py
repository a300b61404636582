"""Exchange of solutions between the members of a sweep over weightings.

Members that differ only in their weights share every constraint, and each one's
objective is linear in its weights: J_j(a) = w_j . c(a), with c(a) the 12 unweighted
integrals (``SweepResult.raw_terms``). So every member's solution a_k is a feasible point
of every other member's problem, and its objective there, w_j . c(a_k), costs one
multiply-add of two (B, 12) arrays. A member whose own local optimum is higher than some
other member's solution under its weights has not reached the best optimum the sweep
found; it is solved again from that solution (the donor), and keeps the new result only
if it CONVERGED, is feasible and is lower by more than ``rtol`` (relative; EXCHANGE_RTOL). A member that is not converged and feasible
itself (e.g. an INFEASIBLE verdict, which another member's feasible point disproves, as
the constraints are the same) is solved again from the best donor in any case. Rounds
repeat while some member can still improve; a member is not solved again from a donor
whose solution has not changed since it tried it.

Which local optimum a path from a = 0 reaches changes with the weighting in no monotone
way, so the members of one sweep end at different optima; a member re-solved from a
better donor starts at a feasible, near-optimal point and needs fewer iterations than
from a = 0.
A lower optimum that no member found stays unfound.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from jrider.sweep import members as _members

#: a donor must lower a member's objective by more than this (relative) to be tried
EXCHANGE_RTOL = 1e-6
#: rounds of ``exchange=True``
DEFAULT_ROUNDS = 3


class ExchangeReport(NamedTuple):
    """What the exchange stage of :func:`jrider.sweep.sweep` did (host numpy).

    donors:           (B,) int: the member whose solution started the re-solve this
                      member kept; -1 where it kept its first solution.
    donor_round:      (B,) int: the round (1, 2, ...) of that re-solve, 0 for none; from
                      round 2 on, the donor's solution may itself be a re-solve.
    first_objective:  (B,) the objectives before the exchange.
    first_status:     (B,) status names before the exchange.
    first_max_violation: (B,) the constraint violations before the exchange.
    first_iterations: (B,) Newton iterations of the first solve.
    tried, accepted:  (rounds run,) members re-solved in each round, and those that kept
                      the re-solve.
    iterations:       (B,) Newton iterations of all of this member's re-solves.
    compile_seconds, solve_seconds: of the exchange stage alone.
    """

    donors: np.ndarray
    donor_round: np.ndarray
    first_objective: np.ndarray
    first_status: tuple
    first_max_violation: np.ndarray
    first_iterations: np.ndarray
    tried: np.ndarray
    accepted: np.ndarray
    iterations: np.ndarray
    compile_seconds: float
    solve_seconds: float

    @property
    def n_improved(self) -> int:
        return int(np.sum(self.donors >= 0))


def rounds_of(exchange) -> int:
    """The rounds that ``sweep(exchange=...)`` asks for: False 0, True DEFAULT_ROUNDS, or an int >= 0."""
    if isinstance(exchange, (bool, np.bool_)):
        return DEFAULT_ROUNDS if exchange else 0
    if isinstance(exchange, (int, np.integer)) and exchange >= 0:
        return int(exchange)
    raise ValueError(f"exchange must be True, False or a number of rounds >= 0, got {exchange!r}")


def best_donors(weights, raw_terms, objective, usable, *, rest=None, rtol: float = EXCHANGE_RTOL):
    """For each member j, the usable member k whose solution is lowest under j's weights.

    weights (B, 12) or (12,); raw_terms (B, 12) unweighted integrals; objective (B,) each
    member's own; usable (B,) bool (converged and feasible: fit to donate, and to be
    kept); rest (B,): the part of each member's objective at its own solution outside
    the 12 weighted terms (the smoothing term: a function of a alone, since the members
    differ only in their weights; default 0). Returns (donor (B,) int, predicted (B,)
    w_j . raw_k + rest_k, better (B,) bool: a donor exists, and the member is not usable
    itself or the donor's point is below its own objective by more than rtol relative)."""
    raw = np.asarray(raw_terms, np.float64)
    B = raw.shape[0]
    W = np.broadcast_to(np.asarray(weights, np.float64), raw.shape)
    usable = np.asarray(usable, bool)
    rest = np.zeros(B) if rest is None else np.broadcast_to(np.asarray(rest, np.float64), (B,))
    if not usable.any():
        return np.full(B, -1), np.full(B, np.inf), np.zeros(B, bool)
    cost = W @ raw[usable].T + rest[usable][None, :]   # (B, usable): member j's objective at a_k
    pick = np.argmin(cost, axis=1)
    donor = np.flatnonzero(usable)[pick]
    predicted = cost[np.arange(B), pick]
    J = np.asarray(objective, np.float64)
    better = ~usable | (np.isfinite(J) & (predicted < J - rtol * np.abs(J)))
    return donor, predicted, better


def exchange(weights, sol, terms, raw, *, rounds: int, resolve: Callable,
             usable: Callable[[object], np.ndarray], status_names: Callable,
             rtol: float = EXCHANGE_RTOL):
    """Run up to ``rounds`` rounds of the exchange on a finished sweep.

    sol: batched Solution (host numpy); terms, raw (B, 12). resolve(members (m,) int,
    starts (m, n)) -> (Solution, terms, raw, compile_s, solve_s) of those members solved
    from those starts; usable(sol) -> (B,) bool of members fit to be donors and to be
    kept (converged and feasible). Returns (sol, terms, raw, ExchangeReport)."""
    B = raw.shape[0]
    report = dict(donors=np.full(B, -1), donor_round=np.zeros(B, int),
                  first_objective=np.asarray(sol.objective).copy(),
                  first_status=status_names(sol.status),
                  first_max_violation=np.asarray(sol.max_violation).copy(),
                  first_iterations=np.asarray(sol.inner_iterations).copy(),
                  iterations=np.zeros(B, int))
    tried, accepted, c_s, s_s = [], [], 0.0, 0.0
    # (member, donor, the donor's version) solved already: the same start gives the same
    # result; a donor's version counts the re-solves it kept
    seen, version = set(), np.zeros(B, int)
    for round_ in range(1, rounds + 1):
        ok = usable(sol)
        rest = np.asarray(sol.objective) - np.sum(np.asarray(terms), axis=1)   # the smoothing term
        donor, _, better = best_donors(weights, raw, sol.objective, ok, rest=rest, rtol=rtol)
        members = np.array([j for j in np.flatnonzero(better)
                            if (j, donor[j], version[donor[j]]) not in seen], int)
        if not members.size:
            break
        seen.update((j, donor[j], version[donor[j]]) for j in members.tolist())
        new, new_terms, new_raw, c, s = resolve(members, np.asarray(sol.params)[donor[members]])
        c_s, s_s = c_s + c, s_s + s
        report["iterations"][members] += np.asarray(new.inner_iterations)
        own_ok = ok[members]
        old = np.asarray(sol.objective)[members]
        # lower by more than rtol, as the donor was chosen: a re-solve that lands on the
        # member's own optimum again is no improvement, whatever its last digits
        keep = usable(new) & (~own_ok | (np.asarray(new.objective) < old - rtol * np.abs(old)))
        tried.append(members.size)
        accepted.append(int(keep.sum()))
        if not keep.any():
            break
        idx, donor_kept = members[keep], donor[members][keep]
        report["donors"][idx] = donor_kept
        report["donor_round"][idx] = round_
        version[idx] += 1
        kept = _members.take((new, new_terms, new_raw), keep)
        sol, terms, raw = _members.put((sol, terms, raw), idx, kept)
    return sol, terms, raw, ExchangeReport(tried=np.asarray(tried, int), accepted=np.asarray(accepted, int),
                                           compile_seconds=c_s, solve_seconds=s_s, **report)

