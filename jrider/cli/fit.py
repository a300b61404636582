"""``jrider fit TARGET.csv``: the cost weights whose optimal sitting trot best matches a
given motion (inverse optimal control, :func:`jrider.fit_weights`).

TARGET.csv has a ``time_s`` column and one ``theta_<joint>_deg`` column per joint (a
``trajectory.csv`` of ``jrider trot`` has them), times within the problem's period. The
problem is built from the same options as ``jrider trot`` (its --weights are the
start); each step solves it once, from the last solution, without refinement rounds.
Writes to --out (default results/fit/): fit.json (the fitted weights, the RMS angle error
per step, the identifiability of each weight), fit.png and trajectory.csv of the fitted
optimum. Exit status: 0 the search stopped on its tolerance, 1 it did not (max steps),
2 bad input (nothing written).
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile

from jrider.cli import solve as _solve
from jrider.cli.common import Progress, UsageError


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``fit`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser("fit", help="fit the cost weights to a target motion (inverse "
                              "optimal control)", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", metavar="TARGET.csv", help="the motion to match (time_s, theta_<joint>_deg)")
    p.add_argument("--steps", type=int, default=30, metavar="N",
                   help="L-BFGS steps at most (default 30)")
    _solve.add_arguments(p, "trot")
    p.set_defaults(handler=run)
    return p


def _figure(problem, target, fit):
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from jrider.physics.data import JOINT_NAMES
    fig = Figure(figsize=(12.0, 7.0), constrained_layout=True)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 5)
    ax = fig.add_subplot(grid[0, :2])
    ax.semilogy(np.arange(len(fit.history)), fit.history, "o-")
    ax.set_xlabel("step")
    ax.set_ylabel("RMS angle error [deg]")
    ev = problem.evaluate(fit.solution.params, times=target.times)
    fitted = np.degrees(np.asarray(ev.theta))
    for j, name in enumerate(JOINT_NAMES):
        a = fig.add_subplot(grid[1 + j // 5, j % 5])
        a.plot(target.times, np.degrees(target.angles[:, j]), "k.", ms=3, label="target")
        a.plot(target.times, fitted[:, j], "tab:red", label="fitted optimum")
        a.set_title(f"θ_{name} [deg]", fontsize=9)
    a.legend(fontsize=7)
    ax2 = fig.add_subplot(grid[0, 2:])
    from jrider.problem.core import TERM_NAMES
    ratio = np.log10(fit.weights / fit.start)
    ax2.bar(np.arange(12), ratio, color=["tab:green" if i else "tab:gray" for i in fit.identifiable])
    ax2.set_xticks(np.arange(12), TERM_NAMES, rotation=60, fontsize=8)
    ax2.set_ylabel("log10(fitted / start)")
    ax2.set_title("weights (grey: not identifiable from the target)", fontsize=9)
    return fig


def _record(problem, fit, args) -> dict:
    from jrider.problem.core import TERM_NAMES
    return dict(
        target=os.path.abspath(args.target), formulation=args.formulation, pieces=args.pieces,
        n_params=problem.n_params, status=fit.solution.status_name, converged=fit.converged,
        message=fit.message, steps=fit.steps, rms_deg=fit.rms_deg, history_rms_deg=list(fit.history),
        weights={n: float(w) for n, w in zip(TERM_NAMES, fit.weights)},
        start={n: float(w) for n, w in zip(TERM_NAMES, fit.start)},
        leverage_deg={n: float(v) for n, v in zip(TERM_NAMES, fit.leverage_deg)},
        identifiable={n: bool(v) for n, v in zip(TERM_NAMES, fit.identifiable)},
        objective=float(fit.solution.objective))


def run(args) -> int:
    from jrider import inverse
    from jrider.report import summary as _summary
    if args.steps < 1:
        raise UsageError(f"--steps must be >= 1, got {args.steps}")
    if not os.path.isfile(args.target):
        raise UsageError(f"target file not found: {args.target}")
    args.case = "trot"
    args.out = args.out or os.path.join("results", "fit")
    settings = _solve.validate(args)
    try:
        target = inverse.target_from_csv(args.target)
    except ValueError as e:
        raise UsageError(str(e)) from None
    problem = _solve.build_problem(args, settings)
    try:
        target = inverse.check_target(problem, target)
        inverse.check_start(problem.params.weights)
    except ValueError as e:
        raise UsageError(f"{args.target}: {e}") from None
    progress = Progress(args.quiet)
    progress(f"fitting the 12 weights of the {problem.n_params}-parameter trot to "
             f"{target.times.size} frames of {args.target}")
    fit = inverse.fit_weights(problem, target, max_steps=args.steps, log=progress)
    out = settings["out"]
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(out)}.partial-", dir=os.path.dirname(out))
    try:
        _summary.write_json(os.path.join(tmp, "fit.json"), _record(problem, fit, args))
        _summary.write_trajectory_csv(os.path.join(tmp, "trajectory.csv"), problem,
                                      fit.solution.params, fps=args.fps)
        if not args.no_figures:
            _figure(problem, target, fit).savefig(os.path.join(tmp, "fit.png"), dpi=110)
        _solve._replace_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"Fitted weights: RMS angle error {fit.rms_deg:.4f} deg after {fit.steps} steps "
          f"({fit.message}); {int(fit.identifiable.sum())} of 12 weights identifiable.")
    print(f"Results: {out}")
    return 0 if fit.converged else 1
