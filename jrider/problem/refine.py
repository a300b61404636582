"""Limits at every instant: solve, check a dense grid, add the times where anything is
broken, solve again from the last solution, until the dense check holds.

The joint-angle limits of a problem built with ``limits="every_instant"`` hold at every
instant by construction (the Bernstein hull, :mod:`jrider.problem.bernstein`). The torque
limits and the riding conditions (:mod:`jrider.problem.conditions`) are nonlinear: they
are imposed on the constraint grid (the knots) and at the problem's *path times*
(``ProblemParams.path_times``, traced), the torque limits and the rein and gaze bands
exactly and the drift conditions (seat, stirrup) within ``position_band`` (0.25 mm).
:func:`refine` adds path times as GPOPS-II's mesh refinement adds mesh points: after each
solve it evaluates the solution every ``Tolerances.step`` (1 ms) and adds, for every limit
broken by more than its tolerance, the times of its local maxima there. The path times
live in a fixed number of slots, so a round that adds times recompiles nothing; a round
that needs more slots than the problem has doubles them once (one new compile).

It stops when the dense check holds (``holds``), when a solve gives no CONVERGED verdict
(INFEASIBLE: more constraints cannot restore feasibility; any other status: no verdict),
or after ``max_rounds`` solves (then ``holds`` is False, and says so).
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple, Optional

import jax
import numpy as np

from jrider.problem import conditions as _cd
from jrider.problem import trajectory as _tr
from jrider.solver import Solution, SolverOptions, Status, solve, warm_start_flag

__all__ = ["Tolerances", "Round", "Refined", "Check", "refine", "check", "dense_excess",
           "violating_times"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Tolerances:
    """How far the dense check lets each limit be passed, and how dense it is.

    angle: rad (default 0.01 deg; also the gaze band's excess); torque: N m (0.1);
    position: m (0.5 mm: the drift conditions' drift from their t0 values, and the rein
    band's excess); step: s, the dense grid (1 ms)."""

    angle: float = math.radians(0.01)
    torque: float = 0.1
    position: float = 0.5e-3
    step: float = 1e-3

    def __post_init__(self):
        for name in ("angle", "torque", "position", "step"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise TypeError(f"tolerance {name} must be a number, got {v!r}")
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"tolerance {name} must be finite and > 0, got {v!r}")


class Excess(NamedTuple):
    """The worst amount by which each kind of limit is passed on the dense grid, beyond
    nothing (not beyond the tolerance): angle [rad], torque [N m], position [m]; <= 0
    where it holds."""

    angle: float
    torque: float
    position: float


class Round(NamedTuple):
    """One solve of the refinement: the path times it had, its status and objective,
    the dense check's Excess after it, the times it added for the next round, and its
    wall time [s] (compilation included, when it compiled)."""

    path_times: int
    status: Status
    objective: float
    excess: Excess
    added: int
    seconds: float


class Refined(NamedTuple):
    """What :func:`refine` returns.

    solution: the last round's Solution; problem: the problem with its final path times
    (``problem.report(solution.params)`` is the dense check); rounds: one Round per solve;
    holds: the dense check holds within the tolerances after the last round."""

    solution: Solution
    problem: object
    rounds: tuple
    holds: bool
    tolerances: Tolerances

    @property
    def status(self) -> Status:
        return Status(int(self.solution.status))

    @property
    def converged(self) -> bool:
        """CONVERGED, and every limit held on the dense grid."""
        return self.status == Status.CONVERGED and self.holds


class _Dense(NamedTuple):
    t: np.ndarray
    torque: np.ndarray      # (T, 20) |T| - limit, + then - sides
    position: np.ndarray    # (T, n) |drift|, then the rein band's excess [m]
    angle: np.ndarray       # (T, 20 + n) theta - max, min - theta, then the gaze band's excess


def _dense(problem, a, step: float) -> _Dense:
    n = int(round((problem.tf - problem.t0) / step))
    t = np.linspace(problem.t0, problem.tf, n + 1)
    p = problem.params
    ev = jax.device_get(_tr.evaluate(problem.spec, t, a, p))
    T, tl = np.asarray(ev.torques), np.asarray(p.torque_limits)
    th, lim = np.asarray(ev.theta), np.asarray(p.angle_limits)
    cond = problem.conditions
    ex = _cd.excursions(cond, p.model, np.asarray(ev.base.angle), th, p)
    rein = [ex.band[:, [cond.bands.index("rein")]]] if cond.rein else []
    gaze = [ex.band[:, [cond.bands.index("gaze")]]] if cond.gaze else []
    return _Dense(t, np.concatenate([T - tl, -tl - T], axis=1),
                  np.concatenate([ex.drift] + rein, axis=1),
                  np.concatenate([th - lim[:, 1], lim[:, 0] - th] + gaze, axis=1))


def _excess(problem, d: _Dense) -> Excess:
    torque = float(d.torque.max()) if problem.torque_constraints else -np.inf
    return Excess(float(d.angle.max()), torque, float(d.position.max(initial=-np.inf)))


def dense_excess(problem, a, step: float = 1e-3) -> Excess:
    """The :class:`Excess` of ``a`` on the dense grid of ``step`` [s] (torques only where
    the problem constrains them)."""
    return _excess(problem, _dense(problem, a, step))


def _local_maxima(t, x, tol):
    """Times of the local maxima of each column of x (T, c) that exceed tol."""
    left = np.vstack([np.full((1, x.shape[1]), -np.inf), x[:-1]])
    right = np.vstack([x[1:], np.full((1, x.shape[1]), -np.inf)])
    peak = (x > tol) & (x >= left) & (x >= right)
    return t[np.flatnonzero(peak.any(axis=1))]


def _violating(problem, d: _Dense, tolerances: Tolerances) -> np.ndarray:
    out = [_local_maxima(d.t, d.position, tolerances.position)]
    if problem.conditions.gaze:
        out.append(_local_maxima(d.t, d.angle[:, 20:], tolerances.angle))
    if problem.torque_constraints:
        out.append(_local_maxima(d.t, d.torque, tolerances.torque))
    return np.unique(np.concatenate(out))


def violating_times(problem, a, tolerances: Tolerances = Tolerances()) -> np.ndarray:
    """The dense-grid times (sorted) where a torque limit (if constrained), a drift
    condition, the rein or the gaze band of ``a`` has a local maximum of its excess
    beyond its tolerance (the joint-angle limits hold through the hull)."""
    return _violating(problem, _dense(problem, a, tolerances.step), tolerances)


def _holds(problem, ex: Excess, tol: Tolerances) -> bool:
    return (ex.angle <= tol.angle and ex.position <= tol.position
            and (not problem.torque_constraints or ex.torque <= tol.torque))


class Check(NamedTuple):
    """The dense check of one solution: its Excess, whether it holds within the
    tolerances, and the violating times not yet among the problem's path times (none
    where it holds)."""

    excess: Excess
    holds: bool
    new: np.ndarray


#: the least time [s] between a time added to the path times and any other path time or
#: constraint grid time. Every limit is imposed at each, so two such times a few ms apart put rows
#: of one active limit at nearly the same point: a nearly dependent active set, on which
#: the interior point stalls (its multipliers unbounded) short of a verdict
MIN_SPACING = 0.01


def _spaced(new: np.ndarray, have: np.ndarray, spacing: float) -> np.ndarray:
    """The times of ``new`` (sorted) kept in order, each at least ``spacing`` from the
    times ``have`` and from those kept before it; all of ``new`` if none would be kept
    (the refinement then still adds times where limits are broken)."""
    kept = []
    for t in new:
        if np.all(np.abs(np.concatenate([have, kept]) - t) >= spacing):
            kept.append(t)
    return np.asarray(kept) if kept else new


def check(problem, a, tolerances: Tolerances = Tolerances()) -> Check:
    """:class:`Check` of ``a``: the dense grid evaluated once for the excess and the
    times to add (those not yet among the path times, spaced by :data:`MIN_SPACING` from
    them and from the constraint grid)."""
    d = _dense(problem, a, tolerances.step)
    ex = _excess(problem, d)
    if _holds(problem, ex, tolerances):
        return Check(ex, True, np.zeros(0))
    new = _violating(problem, d, tolerances)
    have = np.asarray(problem.path_times, np.float64)
    new = new[~np.isin(np.round(new, 9), np.round(have, 9))]
    # the constraint grid's times carry every limit too
    return Check(ex, False, _spaced(new, np.concatenate([have, np.asarray(problem.grid, np.float64)]),
                                    MIN_SPACING))


def refine(problem, *, x0=None, options: Optional[SolverOptions] = None,
           tolerances: Tolerances = Tolerances(), max_rounds: int = 8, log=None,
           warm_start: bool = False) -> Refined:
    """Solve ``problem`` with its limits refined until they hold on the dense grid (see
    the module docstring). x0: start of the first round (default a = 0); options:
    SolverOptions of every round; log: a callable given one line per round, or None;
    warm_start: the rounds after the first start warm from the last round's solution
    (:func:`jrider.solver.solve`; not faster on every problem, see docs/solver.md).
    The problem needs path slots (``limits="every_instant"``) to add times to; with none,
    it is built with PATH_SLOTS of them."""
    if not isinstance(tolerances, Tolerances):
        raise TypeError(f"tolerances must be a Tolerances, got {tolerances!r}")
    if isinstance(max_rounds, bool) or not isinstance(max_rounds, (int, np.integer)) or max_rounds < 1:
        raise ValueError(f"max_rounds must be an integer >= 1, got {max_rounds!r}")
    warm_start = warm_start_flag(warm_start)
    from jrider.problem.core import PATH_SLOTS
    prob = problem if problem.path_slots else problem.with_path_slots(PATH_SLOTS)
    a, rounds, holds = x0, [], False
    for _ in range(max_rounds):
        start = time.perf_counter()
        sol = solve(prob, x0=a, options=options, warm_start=warm_start and bool(rounds))
        status = Status(int(sol.status))
        chk = check(prob, sol.params, tolerances)
        ex, holds = chk.excess, chk.holds
        new = chk.new if status == Status.CONVERGED else np.zeros(0)
        rounds.append(Round(int(prob.path_times.size), status, float(sol.objective), ex,
                            int(new.size), time.perf_counter() - start))
        if log is not None:
            log(_round_line(len(rounds) - 1, rounds[-1]))
        if status != Status.CONVERGED or holds or new.size == 0:
            break
        prob = prob.with_path_times(np.concatenate([prob.path_times, new]))
        a = sol.params
    return Refined(sol, prob, tuple(rounds), bool(holds), tolerances)


def _round_line(k: int, r: Round) -> str:
    ex = r.excess
    return (f"round {k}: {r.path_times} path times, {r.status.name}, J = {r.objective:.6g}, "
            f"worst excess: angle {math.degrees(ex.angle):.3g} deg, torque {ex.torque:.3g} N m, "
            f"position {ex.position * 1e3:.3g} mm; +{r.added} times; {r.seconds:.2f} s")
