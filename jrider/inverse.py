"""Inverse optimal control: the cost weights whose optimum best matches a measured or
given motion (``jrider.fit_weights``).

    target = jrider.inverse.target_from_csv("trajectory.csv")    # or Target(times, angles)
    fit = jrider.fit_weights(problem, target)
    fit.weights, fit.rms_deg, fit.identifiable

The weights are log-parameterised about the start w0 (default the problem's),
w = w0 exp(u - mean(u)): positive, and fixed in scale (the optimum does not depend on
J's scale, so only the 11 ratios can be fitted). The loss is the mean square angle error
over the target's times and joints, L(u) = mean((θ(a*(w(u)), t_k) - θ_k)^2), and its
gradient is exact, through the optimum (the implicit derivative of ``jrider.solve``);
every solve starts from the last solution. The search is L-BFGS (optax's
``scale_by_lbfgs`` direction) with a backtracking (Armijo) line search on the host: a
trial at which the solve does not converge is rejected like one that does not descend.

Identifiability: at the fitted weights, a re-solve per weight says how far the optimal
angles move when that weight's ratio to the others grows by 10 % (``leverage_deg``, RMS
over the target). A weight whose leverage is below ``angle_tol_deg`` (0.01°, the angle
tolerance of the limits) cannot be identified from these data: any value of it fits
them as well.
"""
from __future__ import annotations

import csv
import dataclasses
import math
import os
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

_DEG = math.pi / 180.0
#: the first step's length in log weights (the L-BFGS memory is empty): 0.5 = x1.65
FIRST_STEP = 0.5
#: trial step halvings before the line search gives up
LINE_SEARCH_HALVINGS = 12


class Target(NamedTuple):
    """A motion to match: times (K,) s and joint angles (K, 10) rad (JOINT_NAMES order)."""

    times: np.ndarray
    angles: np.ndarray


@dataclasses.dataclass(frozen=True)
class WeightFit:
    """The result of :func:`fit_weights`.

    weights (12,): the fitted weights (scaled so that their geometric mean is the
    start's); start (12,): w0; rms_deg: the fitted optimum's RMS angle error against the
    target; history: the loss's RMS in degrees after each accepted step (the start's
    first); steps: the accepted steps; converged: the search stopped on its tolerance
    (not on ``max_steps``); message; solution: the optimum at the fitted weights;
    leverage_deg (12,): the RMS angle change of a 10 % change of each weight's ratio to
    the others; identifiable (12,) bool: leverage above ``angle_tol_deg``.
    """

    weights: np.ndarray
    start: np.ndarray
    rms_deg: float
    history: tuple
    steps: int
    converged: bool
    message: str
    solution: object
    leverage_deg: np.ndarray
    identifiable: np.ndarray


def check_target(problem, target: Target) -> Target:
    """The target as float arrays, or ValueError naming what is wrong: the shapes, a NaN,
    a time outside [t0, tf]."""
    t = np.asarray(target.times, np.float64)
    th = np.asarray(target.angles, np.float64)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"target times must be a non-empty 1-D array, got shape {t.shape}")
    if th.shape != (t.size, 10):
        raise ValueError(f"target angles must have shape ({t.size}, 10) (times x joints), "
                         f"got {th.shape}")
    for name, arr in (("times", t), ("angles", th)):
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"target {name} has a non-finite value at index {tuple(int(i) for i in bad[0])}")
    outside = np.flatnonzero((t < problem.t0 - 1e-12) | (t > problem.tf + 1e-12))
    if outside.size:
        i = int(outside[0])
        raise ValueError(f"target time {t[i]:g} s (row {i}) is outside the problem's period "
                         f"[{problem.t0:g}, {problem.tf:g}] s")
    return Target(t, th)


def target_from_solution(problem, a, times=None) -> Target:
    """The angles of a design vector a (n,) of ``problem`` at ``times`` (default: the
    30 fps frames)."""
    ev = problem.evaluate(a, times=times)
    return Target(np.asarray(ev.t), np.asarray(ev.theta))


def target_from_csv(path: str) -> Target:
    """A target from a CSV with a ``time_s`` column and one ``theta_<joint>_deg`` column
    per joint (trajectory.csv of ``jrider trot`` has them); other columns are ignored."""
    from jrider.physics.data import JOINT_NAMES
    if not os.path.isfile(path):
        raise FileNotFoundError(f"target file not found: {path}")
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    need = ["time_s"] + [f"theta_{j}_deg" for j in JOINT_NAMES]
    missing = [c for c in need if c not in header]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
    cols = [header.index(c) for c in need]
    data = np.empty((len(rows) - 1, len(need)))
    for r, row in enumerate(rows[1:], start=2):
        try:
            data[r - 2] = [float(row[c]) for c in cols]
        except (ValueError, IndexError):
            raise ValueError(f"{path}: row {r} is not a row of numbers in the columns "
                             f"{', '.join(need)}") from None
    return Target(data[:, 0], data[:, 1:] * _DEG)


def check_start(w0) -> np.ndarray:
    """The start weights (12,) as floats, or ValueError naming one that is not > 0."""
    w0 = np.asarray(w0, np.float64)
    if w0.shape != (12,):
        raise ValueError(f"initial weights must have shape (12,), got {w0.shape}")
    bad = np.flatnonzero(~(w0 > 0) | ~np.isfinite(w0))
    if bad.size:
        from jrider.problem.core import TERM_NAMES
        i = int(bad[0])
        raise ValueError(f"initial weight {TERM_NAMES[i]} (index {i}) must be positive and "
                         f"finite, got {w0[i]!r}: the weights are fitted in log space")
    return w0


class _Model(NamedTuple):
    """The fit's functions of u (12,), given the start of the next solve."""

    weights: Callable        # u -> w (12,)
    errors: Callable         # (u, x0) -> (angle errors (K*10,), Solution)


def _model(problem, target: Target, w0, options) -> _Model:
    from jrider.problem.parameterisation import boundary_values
    from jrider.solver import solve
    maps = problem.spec.design_matrices(target.times)
    goal = jnp.asarray(target.angles)

    def weights(u):
        return jnp.asarray(w0) * jnp.exp(u - jnp.mean(u))

    def errors(u, x0):
        p = problem.params.replace(weights=weights(u))
        sol = solve(problem.nlp, params=p, x0=x0, options=options)
        b = boundary_values(p.posture, p.rate, p.acceleration)
        return jnp.ravel(maps[0](sol.params, b) - goal), sol

    return _Model(weights, errors)


def _leverage(model: _Model, u, x0) -> np.ndarray:
    """(12,) RMS change [deg] of the optimal angles when each weight's ratio to the others
    grows by 10 %: a re-solve per weight from the fitted optimum (the change itself, as
    the definition reads, not its linearisation; NaN where that solve does not converge)."""
    base = model.errors(u, x0)[0]
    out = []
    for i in range(12):
        e, sol = model.errors(u + jnp.zeros(12).at[i].set(math.log(1.1)), x0)
        rms = float(jnp.sqrt(jnp.mean((e - base) ** 2))) / _DEG
        out.append(rms if bool(sol.converged) else float("nan"))
    return np.asarray(out)


def _refined_at_start(problem, w0, options, log):
    """A problem with limits at every instant (path slots) and no path times yet, refined
    at the start weights (:func:`jrider.refine`): the fit then runs on the refined
    problem, its path times fixed, so that the optimum it fits is the one ``jrider trot``
    reports (a single solve imposes the torques and positions on the grid alone, and on
    the riding trot reaches another optimum, 28 deg RMS from the refined one). Returns
    (problem, the first solve's start): the refined problem and its solution (from a = 0
    the refined problem's solve need not reach it: on the riding trot it ends
    INFEASIBLE), or the problem as it is and None."""
    if not getattr(problem, "path_slots", 0) or np.asarray(problem.path_times).size:
        return problem, None
    from jrider.problem.refine import refine
    ref = refine(problem.with_params(weights=w0), options=options)
    if not ref.converged:
        raise RuntimeError(f"the refinement at the start weights ended {ref.rounds[-1].status.name}: "
                           f"no optimum to fit")
    log(f"refined at the start weights: {ref.problem.path_times.size} path times, "
        f"{len(ref.rounds)} rounds, limits {'held' if ref.holds else 'not held'} on the 1 ms grid")
    return ref.problem.with_params(weights=problem.params.weights), jnp.asarray(ref.solution.params)


def fit_weights(problem, target: Target, *, init=None, max_steps: int = 30, tol: float = 1e-8,
                angle_tol_deg: float = 0.01, options=None,
                log: Optional[Callable[[str], None]] = None) -> WeightFit:
    """Fit the cost weights of ``problem`` to ``target`` (see the module docstring).

    init (12,) > 0: the start w0 (default the problem's weights); max_steps: L-BFGS steps;
    tol: stop when a step lowers the loss by less than tol relative, or the gradient's
    norm is below tol times the loss; options: the solver's; log: called with a line per
    step. Bad input (the target's shape, NaN, times outside the period; a weight <= 0)
    raises ValueError before any solve."""
    import optax
    target = check_target(problem, target)
    w0 = check_start(problem.params.weights if init is None else init)
    log = log or (lambda s: None)
    problem, x_start = _refined_at_start(problem, w0, options, log)
    model = _model(problem, target, w0, options)

    def loss_and_solution(u, x0):
        e, sol = model.errors(u, x0)
        return jnp.mean(e ** 2), sol

    value_and_grad = jax.value_and_grad(loss_and_solution, has_aux=True)
    opt = optax.scale_by_lbfgs()
    u = jnp.zeros(12)
    (loss, sol), grad = value_and_grad(u, x_start)
    if not bool(sol.converged):
        raise RuntimeError(f"the solve at the start weights ended {sol.status_name}: no optimum to fit")
    state = opt.init(u)
    history = [math.sqrt(float(loss)) / _DEG]
    log(f"step 0: RMS angle error {history[-1]:.4f} deg")
    converged, message, steps = False, "max_steps reached", 0
    for step in range(1, max_steps + 1):
        if float(jnp.linalg.norm(grad)) <= tol * max(float(loss), 1e-300):
            converged, message = True, "gradient below tolerance"
            break
        # scale_by_lbfgs gives H grad, H from the memory of accepted steps (it records
        # the step from the last call's params and gradient); the first step, with an
        # empty memory, is a steepest-descent one of length FIRST_STEP in log weights
        precond, state = opt.update(grad, state, u)
        direction = -precond
        if step == 1:
            direction = -FIRST_STEP * grad / jnp.linalg.norm(grad)
        slope = float(jnp.dot(grad, direction))
        if not slope < 0:              # not a descent direction: steepest descent instead
            direction = -FIRST_STEP * grad / jnp.linalg.norm(grad)
            slope = float(jnp.dot(grad, direction))
        alpha, accepted = 1.0, None
        for _ in range(LINE_SEARCH_HALVINGS):
            trial = u + alpha * direction
            t_loss, t_sol = loss_and_solution(trial, sol.params)     # no derivative yet
            if bool(t_sol.converged) and float(t_loss) <= float(loss) + 1e-4 * alpha * slope:
                accepted = trial
                break
            alpha *= 0.5
        if accepted is None:
            converged, message = True, "no descent along the search direction (line search)"
            break
        # the gradient at the accepted point: its solve again, from its own optimum
        (t_loss, t_sol), t_grad = value_and_grad(accepted, t_sol.params)
        trial = accepted
        drop = (float(loss) - float(t_loss)) / max(float(loss), 1e-300)
        u, loss, sol, grad, steps = trial, t_loss, t_sol, t_grad, step
        history.append(math.sqrt(float(loss)) / _DEG)
        log(f"step {step}: RMS angle error {history[-1]:.4f} deg (step length {alpha:g})")
        if drop < tol:
            converged, message = True, "relative decrease below tolerance"
            break
    leverage = _leverage(model, u, sol.params)
    return WeightFit(weights=np.asarray(model.weights(u)), start=w0, rms_deg=history[-1],
                     history=tuple(history), steps=steps, converged=converged, message=message,
                     solution=sol, leverage_deg=leverage, identifiable=leverage > angle_tol_deg)
