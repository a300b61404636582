"""Time histories of a solved trajectory, as in seed chapter 7 (Figs 7.1-7.46).

Each joint's angle with its limits and mean (Figs 7.4-7.22 / 7.27-7.45), each joint's
torque with its limits, and the horse's force and moment on link 1 (Figs 7.1-7.3 /
7.24-7.26). As in the seed, limits are cyan square-dotted lines and angle means magenta
diamond-dotted lines; the dots are the 30 fps video frames the seed sampled, the line is a
1 ms grid; vertical grey ticks mark the grid where the solver imposed the limits.
"""
from __future__ import annotations

from typing import Optional

import jax
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jrider.physics.model import JOINT_NAMES

JOINT_TITLES = {
    "A": "hip A (θ12, thigh)", "B": "knee B (θ23)", "C": "ankle C (θ34)",
    "L5": "lumbar L5 (θ15, abdomen)", "T12": "trunk T12 (θ56)", "D": "shoulder D (θ67)",
    "E": "elbow E (θ78)", "F": "wrist F (θ89)", "T1": "neck T1 (θ6,10)",
    "CS1": "head CS1 (θ10,11)",
}
LIMIT_STYLE = dict(color="c", ls=":", marker="s", ms=3, markevery=0.1, lw=1.2)
MEAN_STYLE = dict(color="m", ls=":", marker="D", ms=3, markevery=0.1, lw=1.2)


def _new_figure(figsize) -> Figure:
    fig = Figure(figsize=figsize, constrained_layout=True)
    FigureCanvasAgg(fig)
    return fig


FPS = 30.0
DENSE_STEP = 1e-3
_CACHE: dict = {}


def _slice(ev, sl):
    base = type(ev.base)(*(np.asarray(f)[sl] for f in ev.base))
    return ev._replace(**{k: np.asarray(v)[sl] for k, v in ev._asdict().items() if k != "base"},
                       base=base)


def evaluations(problem, a) -> dict:
    """problem.evaluate on three grids at once (one compilation per problem, not three):
    "dense" (1 ms over [t0, tf]), "frames" (t0 + k/30 s) and "grid" (where the solver
    imposes the constraints). Values are numpy arrays; the last result is cached."""
    a = np.asarray(a, dtype=np.float64)
    key = (id(problem), a.tobytes())
    # the entry holds the problem itself, so that while it is cached no other problem can
    # take its id (and, at the same ``a``, get its values)
    if key in _CACHE:
        return _CACHE[key][1]
    n = int(round((problem.tf - problem.t0) / DENSE_STEP))
    td = np.linspace(problem.t0, problem.tf, n + 1)
    nf = int(np.floor((problem.tf - problem.t0) * FPS + 1e-9))
    tf_ = problem.t0 + np.arange(nf + 1) / FPS
    tg = np.asarray(problem.grid, dtype=np.float64)
    ev = jax.device_get(problem.evaluate(a, np.concatenate([td, tf_, tg])))
    i, j = td.size, td.size + tf_.size
    out = {"dense": _slice(ev, slice(0, i)), "frames": _slice(ev, slice(i, j)),
           "grid": _slice(ev, slice(j, None))}
    _CACHE.clear()
    _CACHE[key] = (problem, out)
    return out


def dense_evaluation(problem, a):
    """problem.evaluate on a 1 ms grid over [t0, tf], as numpy arrays."""
    return evaluations(problem, a)["dense"]


def frame_evaluation(problem, a):
    """problem.evaluate at the 30 fps video frames t0 + k / 30 <= tf, as numpy arrays."""
    return evaluations(problem, a)["frames"]


def _grid_ticks(ax, problem):
    # Where the limits/equalities are imposed (the grid of the problem).
    grid = np.asarray(problem.grid)
    if grid.size <= 40:
        for tg in grid:
            ax.axvline(tg, color="0.75", lw=0.6, zorder=0)


def _joint_axes(fig, n_cols=2):
    axes = fig.subplots(5, n_cols, sharex=True)
    return axes.T.ravel() if n_cols == 2 else axes.ravel()


def plot_angles(problem, a, *, title: Optional[str] = None, figsize=(11.0, 12.0)) -> Figure:
    """Each joint angle [deg] over [t0, tf] with its limits (cyan) and mean (magenta).

    problem: a :class:`jrider.Problem`; a: (n_params,) design vector. One panel per joint,
    in the order A, B, C, L5, T12 (left column), D, E, F, T1, CS1 (right column)."""
    ev, fr = dense_evaluation(problem, a), frame_evaluation(problem, a)
    lim = np.rad2deg(np.asarray(problem.params.angle_limits))
    fig = _new_figure(figsize)
    axes = _joint_axes(fig)
    for j, ax in enumerate(axes):
        th = np.rad2deg(ev.theta[:, j])
        _grid_ticks(ax, problem)
        ax.plot(ev.t, th, color="tab:blue", lw=1.5, label="θ")
        ax.plot(fr.t, np.rad2deg(fr.theta[:, j]), ".", color="tab:blue", ms=4)
        ax.plot(ev.t, np.full_like(ev.t, lim[j, 0]), label="limits", **LIMIT_STYLE)
        ax.plot(ev.t, np.full_like(ev.t, lim[j, 1]), **LIMIT_STYLE)
        ax.plot(ev.t, np.full_like(ev.t, th.mean()), label="mean", **MEAN_STYLE)
        ax.set_ylabel(f"θ_{JOINT_NAMES[j]} [deg]")
        ax.set_title(JOINT_TITLES[JOINT_NAMES[j]], fontsize=9)
        ax.grid(True, alpha=0.3)
        # Always show both limits and the whole trajectory: how close it comes is the point.
        lo, hi = min(th.min(), lim[j, 0]), max(th.max(), lim[j, 1])
        pad = 0.05 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)
    axes[0].legend(fontsize=7, loc="best")
    for ax in (axes[4], axes[9]):
        ax.set_xlabel("time t [s]")
    fig.suptitle(title or f"Joint angles ({problem.name.replace('_', ' ')}); "
                 "cyan: limits (Table A.13), magenta: mean")
    return fig


def plot_torques(problem, a, *, title: Optional[str] = None, figsize=(11.0, 12.0)) -> Figure:
    """Each joint torque [N m] (parent on child, +z) with its limits ±T_max (cyan); the
    parts beyond a limit are shaded red."""
    ev, fr = dense_evaluation(problem, a), frame_evaluation(problem, a)
    tl = np.asarray(problem.params.torque_limits)
    fig = _new_figure(figsize)
    axes = _joint_axes(fig)
    for j, ax in enumerate(axes):
        T = ev.torques[:, j]
        _grid_ticks(ax, problem)
        ax.plot(ev.t, T, color="tab:orange", lw=1.5, label="T")
        ax.plot(fr.t, fr.torques[:, j], ".", color="tab:orange", ms=4)
        ax.plot(ev.t, np.full_like(ev.t, tl[j]), label="limits", **LIMIT_STYLE)
        ax.plot(ev.t, np.full_like(ev.t, -tl[j]), **LIMIT_STYLE)
        over = np.abs(T) > tl[j]
        if over.any():
            ax.fill_between(ev.t, np.clip(T, -tl[j], tl[j]), T, where=over, color="red",
                            alpha=0.3, label="beyond limit")
        ax.set_ylabel(f"T_{JOINT_NAMES[j]} [N m]")
        ax.set_title(JOINT_TITLES[JOINT_NAMES[j]] + f", |T| ≤ {tl[j]:g} N m", fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    for ax in (axes[4], axes[9]):
        ax.set_xlabel("time t [s]")
    fig.suptitle(title or f"Joint torques ({problem.name.replace('_', ' ')}); "
                 "cyan: limits (Table A.12)")
    return fig


def plot_horse_wrench(problem, a, *, title: Optional[str] = None, figsize=(8.0, 8.0)) -> Figure:
    """The force and moment the horse applies to link 1 (seed Figs 7.1-7.3): F_x forward,
    F vertical drawn up = -F_y (world y is down), and M_horse about M4, +z (front down)."""
    ev, fr = dense_evaluation(problem, a), frame_evaluation(problem, a)
    fig = _new_figure(figsize)
    axes = fig.subplots(3, 1, sharex=True)
    weight = float(np.sum(np.asarray(problem.params.model.mass))
                   + np.asarray(problem.params.model.saddle_mass)) * float(
        np.linalg.norm(np.asarray(problem.params.model.gravity)))
    rows = [(ev.horse_force[:, 0], fr.horse_force[:, 0], "F_x (forward) [N]"),
            (-ev.horse_force[:, 1], -fr.horse_force[:, 1], "F up = −F_y [N]"),
            (ev.horse_moment, fr.horse_moment, "M_horse (+z, front down) [N m]")]
    for ax, (v, vf, label) in zip(axes, rows):
        ax.plot(ev.t, v, color="tab:green", lw=1.5)
        ax.plot(fr.t, vf, ".", color="tab:green", ms=4)
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[1].axhline(weight, color="0.4", ls="--", lw=0.9, label=f"static weight {weight:.0f} N")
    axes[1].legend(fontsize=7, loc="best")
    axes[2].set_xlabel("time t [s]")
    fig.suptitle(title or f"Horse on saddle: force and moment ({problem.name.replace('_', ' ')})")
    return fig
