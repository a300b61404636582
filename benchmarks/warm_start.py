"""Warm-started refinement rounds against cold ones: jrider.refine(problem,
warm_start=True) and jrider.refine(problem) (every round from the last round's solution,
the multipliers warm or on the central path) on the default riding trot and on the first
--members weightings of benchmarks/refine_sweep.py (the normalised weights times
log-uniform factors in [0.1, 10], seed 0; 32 path slots), member after member, after a
first call that compiles.

    python benchmarks/warm_start.py
    python benchmarks/warm_start.py --members 32 --repeats 5

For each case and setting: the median wall time over --repeats, the iterations of every
round (jrider.solver.solve's inner_iterations of the rounds after the first; the first is
cold in both), the status and the objective. Results go to
benchmarks/results/warm_start.json (or --json PATH).
"""
from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _timing import print_and_save  # noqa: E402

import jrider  # noqa: E402
from jrider._config import use_fast_cpu_compile  # noqa: E402
from jrider.sweep import log_uniform_weights  # noqa: E402

_refine_module = importlib.import_module("jrider.problem.refine")


def _counted_refine(problem, warm):
    """jrider.refine with the inner iterations of each round's solve recorded."""
    its, solve = [], _refine_module.solve

    def counting(*a, **k):
        sol = solve(*a, **k)
        its.append(int(sol.inner_iterations))
        return sol
    _refine_module.solve = counting
    try:
        res = jrider.refine(problem, warm_start=warm)
    finally:
        _refine_module.solve = solve
    return res, its


def case(name, problems, repeats):
    jrider.refine(problems[0])                       # compiles the structure
    out = dict(case=name, members=len(problems))
    for warm in (False, True):
        walls, members = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            members = [_counted_refine(p, warm) for p in problems]
            walls.append(time.perf_counter() - t0)
        key = "warm" if warm else "cold"
        out[key] = dict(
            wall_s=statistics.median(walls),
            iterations=[its for _, its in members],
            total_iterations=int(sum(sum(its) for _, its in members)),
            converged=int(sum(r.converged for r, _ in members)),
            objective=[float(r.solution.objective) for r, _ in members])
    diff = np.abs(np.subtract(out["warm"]["objective"], out["cold"]["objective"]))
    out["fewer_iterations"] = int(sum(sum(w) < sum(c) for w, c in zip(out["warm"]["iterations"],
                                                                       out["cold"]["iterations"])))
    out["max_objective_difference_rel"] = float(np.max(diff / np.abs(out["cold"]["objective"])))
    print(f"  {out}", flush=True)
    return out


def table(results) -> str:
    lines = [f"{'case':>22} {'members':>7} {'cold s':>7} {'warm s':>7} {'cold it':>7} "
             f"{'warm it':>7} {'warm fewer':>10} {'max dJ rel':>10}"]
    for r in results:
        c, w = r["cold"], r["warm"]
        lines.append(f"{r['case']:>22} {r['members']:>7} {c['wall_s']:>7.2f} {w['wall_s']:>7.2f} "
                     f"{c['total_iterations']:>7} {w['total_iterations']:>7} "
                     f"{r['fewer_iterations']:>4}/{r['members']:<5} {r['max_objective_difference_rel']:>10.1e}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--members", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/warm_start.json)")
    args = ap.parse_args(argv)
    use_fast_cpu_compile()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores")
    trot = jrider.sitting_trot()
    sweep_problem = jrider.sitting_trot(4).with_path_slots(32)
    base = np.asarray(sweep_problem.params.weights)
    W = base[None] * log_uniform_weights(args.members, low=0.1, high=10.0, seed=0)
    results = [case("default riding trot", [trot], args.repeats),
               case("weightings (slots 32)", [sweep_problem.with_params(weights=w) for w in W],
                    args.repeats)]
    return print_and_save(results, table, args.json)


if __name__ == "__main__":
    sys.exit(main())
