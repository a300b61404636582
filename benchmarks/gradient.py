"""The derivative of the optimum against the solve: dJ*/dparams (every ProblemParams
leaf) of one solution, and of every member of a sweep.

    python benchmarks/gradient.py                          # both problems, a 1024-member sweep
    python benchmarks/gradient.py --size 64 --repeats 3 --json out.json

Problems: the thesis trot at 8 pieces with its limits on the grid (50 parameters) and
the default riding trot (4 pieces, limits at every instant, its first round: 40
parameters). For each, warm medians of ``--repeats`` calls, compile (first call) apart:

- solve: ``jrider.solve`` from a = 0; a Newton iteration's time is the solve's divided
  by its iterations (the interior point's: line searches and restoration included);
- envelope: ``jrider.objective_gradient`` (the gradient of the Lagrangian in the
  parameters at the optimum), given the solution;
- through the solve: ``jax.grad`` of ``solve(...).objective`` (solve, factorisation and
  the transposed tangent) minus the solve;
- one tangent: ``jax.jvp`` of ``solve(...).params`` along one direction (the saddle's
  vertical range) minus the solve: da*/dθ for one θ.

Each is also given in Newton iterations (its time over one iteration's). The batch: a
sweep of ``--size`` weightings (the normalised weights times log-uniform factors in
[0.1, 10], seed 0) of the 50-parameter problem on the default schedule, then
``jrider.sweep.gradients`` of all members, timed against the sweep. Results go to
benchmarks/results/gradient.json (or ``--json PATH``) with the command, commit and
machine.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _timing import print_and_save, timed  # noqa: E402

import jrider  # noqa: E402
from jrider.sweep import gradients, log_uniform_weights  # noqa: E402

PROBLEMS = {
    "thesis_50": lambda: jrider.sitting_trot(formulation="thesis", n_pieces=8, limits="grid"),
    "riding_40": lambda: jrider.sitting_trot(),
}


def _vertical(p):
    """A direction in params: the saddle's vertical oscillation scaled."""
    z = jax.tree_util.tree_map(jnp.zeros_like, p)
    params = dict(z.saddle.params, cos=z.saddle.params["cos"].at[1].set(p.saddle.params["cos"][1]))
    return z.replace(saddle=dataclasses.replace(p.saddle, params=params))


def one(name, repeats):
    problem = PROBLEMS[name]()
    p = problem.params
    solve = lambda q=p: jrider.solve(problem, params=q)
    first_s, solve_s = timed(solve, repeats)
    sol = solve()
    iters = int(sol.inner_iterations)
    newton_s = solve_s / max(iters, 1)
    env_first, env_s = timed(lambda: jrider.objective_gradient(problem, sol), repeats)
    grad = lambda: jax.grad(lambda q: solve(q).objective)(p)
    grad_first, grad_s = timed(grad, repeats)
    d = _vertical(p)
    jvp = lambda: jax.jvp(lambda q: solve(q).params, (p,), (d,))[1]
    jvp_first, jvp_s = timed(jvp, repeats)
    through = max(grad_s - solve_s, 0.0)
    tangent = max(jvp_s - solve_s, 0.0)
    g_env, g_thr = jrider.objective_gradient(problem, sol), grad()
    agree = max(float(jnp.max(jnp.abs(a - b)) / (jnp.max(jnp.abs(b)) + 1e-300))
                for a, b in zip(jax.tree_util.tree_leaves(g_env), jax.tree_util.tree_leaves(g_thr))
                if np.size(b))
    out = dict(problem=name, n_params=problem.n_params, status=sol.status_name,
               objective=float(sol.objective), newton_iterations=iters,
               n_problem_parameters=int(sum(np.size(x) for x in jax.tree_util.tree_leaves(p))),
               solve=dict(first_s=first_s, warm_s=solve_s, newton_s=newton_s),
               envelope=dict(first_s=env_first, warm_s=env_s, newton_iterations=env_s / newton_s),
               through_solve=dict(first_s=grad_first, warm_total_s=grad_s, warm_s=through,
                                  newton_iterations=through / newton_s),
               one_tangent=dict(first_s=jvp_first, warm_total_s=jvp_s, warm_s=tangent,
                                newton_iterations=tangent / newton_s),
               max_relative_difference_envelope_vs_through=agree)
    print(" ", out, flush=True)
    return out


def batch(size):
    problem = PROBLEMS["thesis_50"]()
    W = np.asarray(problem.params.weights)[None] * log_uniform_weights(size, low=0.1, high=10.0, seed=0)
    jrider.sweep(problem, weights=W[:2])                       # compiles
    t0 = time.perf_counter()
    res = jrider.sweep(problem, weights=W)
    sweep_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    g = gradients(problem, res)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    gradients(problem, res)
    grad_s = time.perf_counter() - t0
    ok = np.asarray(res.converged)
    out = dict(size=size, schedule=res.schedule, converged=int(ok.sum()), sweep_s=sweep_s,
               gradients_first_s=first_s, gradients_s=grad_s, ratio_to_sweep=grad_s / sweep_s,
               finite_where_converged=bool(np.all(np.isfinite(g.weights[ok]))),
               nan_where_not=bool(np.all(np.isnan(g.weights[~ok]))))
    print(" ", out, flush=True)
    return out


def table(results) -> str:
    lines = [f"{'problem':<10} {'n':>3} {'iters':>5} {'solve':>8} {'1 Newton':>9} "
             f"{'envelope':>16} {'grad through':>16} {'1 tangent':>16} {'compile env/grad':>17}"]
    for r in results["single"]:
        s = r["solve"]
        cell = lambda k: f"{r[k]['warm_s'] * 1e3:7.1f} ms {r[k]['newton_iterations']:4.1f} it"
        lines.append(f"{r['problem']:<10} {r['n_params']:>3} {r['newton_iterations']:>5} "
                     f"{s['warm_s'] * 1e3:6.1f}ms {s['newton_s'] * 1e3:7.2f}ms "
                     f"{cell('envelope'):>16} {cell('through_solve'):>16} {cell('one_tangent'):>16} "
                     f"{r['envelope']['first_s']:7.1f}/{r['through_solve']['first_s']:5.1f} s")
    b = results.get("batch")
    if b:
        lines.append(f"\nsweep of {b['size']} ({b['schedule']}, {b['converged']} converged): "
                     f"{b['sweep_s']:.1f} s; gradients of all members {b['gradients_s']:.2f} s "
                     f"({100 * b['ratio_to_sweep']:.1f} % of the sweep; first call "
                     f"{b['gradients_first_s']:.1f} s)")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--problems", nargs="+", default=list(PROBLEMS), choices=list(PROBLEMS))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--size", type=int, default=1024, help="sweep members (0: no batch)")
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/gradient.json)")
    args = ap.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores")
    results = dict(single=[one(n, args.repeats) for n in args.problems])
    if args.size:
        results["batch"] = batch(args.size)
    return print_and_save(results, table, args.json)


if __name__ == "__main__":
    sys.exit(main())
