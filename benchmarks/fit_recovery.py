"""Inverse optimal control validated by recovery: the optimum of the 10-parameter trot
(the thesis' 4 pieces, its limits on the grid, without the position conditions) with
known weights is the target (37 times over the period), and ``jrider.fit_weights`` fits
the weights from unit weights.

    python benchmarks/fit_recovery.py
    python benchmarks/fit_recovery.py --steps 30 --json out.json

Prints, weight by weight, the target's and the fitted ratio (each weight over the
geometric mean of the identifiable ones), the leverage (RMS angle change of a 10 %
change of that ratio, degrees) and whether the data identify it; and the RMS angle
error before and after. Results go to benchmarks/results/fit_recovery.json (or
``--json PATH``) with the command, commit and machine.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
from _timing import print_and_save  # noqa: E402

import jrider  # noqa: E402
from jrider import Conditions  # noqa: E402
from jrider.inverse import target_from_solution  # noqa: E402
from jrider.problem.core import TERM_NAMES  # noqa: E402

#: the target's weights: unit weights with four changed
TRUE = np.ones(12)
TRUE[[3, 4, 6, 10]] = [4.0, 0.25, 3.0, 0.5]


def run(steps):
    free = Conditions(seat=False, stirrup="off", rein=False, gaze=False)
    problem = jrider.sitting_trot(formulation="thesis", limits="grid", conditions=free)
    truth = jrider.solve(problem, params=problem.params.replace(weights=TRUE))
    target = target_from_solution(problem, truth.params, times=np.linspace(0.0, 1.2, 37))
    t0 = time.perf_counter()
    fit = jrider.fit_weights(problem, target, max_steps=steps, log=print)
    seconds = time.perf_counter() - t0
    ok = fit.identifiable
    ratio = lambda w: w / np.exp(np.mean(np.log(w[ok])))
    return dict(n_params=problem.n_params, truth_status=truth.status_name, steps=fit.steps,
                seconds=seconds, message=fit.message, rms_before_deg=fit.history[0],
                rms_after_deg=fit.rms_deg, names=list(TERM_NAMES), true=TRUE.tolist(),
                fitted=fit.weights.tolist(), true_ratio=ratio(TRUE).tolist(),
                fitted_ratio=ratio(fit.weights).tolist(), leverage_deg=fit.leverage_deg.tolist(),
                identifiable=ok.tolist())


def table(r) -> str:
    lines = [f"RMS angle error {r['rms_before_deg']:.3f} deg (unit weights) -> "
             f"{r['rms_after_deg']:.4f} deg after {r['steps']} steps ({r['seconds']:.0f} s, "
             f"{r['message']})", "",
             "| weight | target | fitted | ratio error | leverage [deg / 10 %] | identified |",
             "|---|---|---|---|---|---|"]
    for i, n in enumerate(r["names"]):
        t, f = r["true_ratio"][i], r["fitted_ratio"][i]
        lines.append(f"| {n} | {t:.3f} | {f:.3f} | {100 * (f / t - 1):+.1f} % | "
                     f"{r['leverage_deg'][i]:.3f} | {'yes' if r['identifiable'][i] else 'no'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/fit_recovery.json)")
    args = ap.parse_args(argv)
    return print_and_save(run(args.steps), table, args.json)


if __name__ == "__main__":
    sys.exit(main())
