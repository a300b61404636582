"""The derivative of the optimum against the solve: dJ*/dparams (every ProblemParams
leaf) of one solution, and of every member of a sweep.

    python benchmarks/gradient.py                          # both problems, a 1024-member sweep
    python benchmarks/gradient.py --size 64 --repeats 3 --json out.json

Problems: the thesis trot at 8 pieces with its limits on the grid (50 parameters) and
the default riding trot (4 pieces, limits at every instant, its first round: 40
parameters). For each, warm medians of ``--repeats`` calls, compile (first call) apart:

- solve: ``jrider.solve`` from a = 0; a Newton iteration's time is the solve's divided
  by its iterations (the interior point's: line searches and restoration included);
- envelope: ``jrider.objective_gradient``, dJ*/dp for every parameter (what the
  gradient of ``solve(...).objective`` computes), given the solution;
- tangent: the tangent program of ``solve`` (Hessian, SVD, reduced Hessian and one
  direction, the saddle's vertical range): da*/dθ for one θ, given the solution;
- transposed: its transpose, the gradient of a function of a* (sum(a*)) in every
  parameter, given the solution;
- ``jax.jit(jax.grad(J* through solve))`` against ``jax.jit(solve)``: end to end.

The first three are also given in Newton iterations (their time over one iteration's). The batch: a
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
from jrider import solver as _solver  # noqa: E402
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


def _programs(problem, sol, d):
    """The derivative's own programs at a solution (the solve excluded): the tangent of
    a* along d (factorisation included) and its transpose (the gradient of a function
    of a*, here sum(a*))."""
    h, p = _solver._Structure(problem.nlp), problem.params
    tangent = jax.jit(lambda s, q, dq: _solver._tangent(h, s, q, dq).params)
    zero = jax.tree_util.tree_map(jnp.zeros_like, p)
    transposed = jax.jit(lambda s, q: jax.linear_transpose(
        lambda dq: _solver._tangent(h, s, q, dq).params, zero)(jnp.ones(problem.n_params)))
    return (lambda: tangent(sol, p, d)), (lambda: transposed(sol, p))


def one(name, repeats):
    problem = PROBLEMS[name]()
    p = problem.params
    solve = lambda q=p: jrider.solve(problem, params=q)
    first_s, solve_s = timed(solve, repeats)
    sol = solve()
    iters = int(sol.inner_iterations)
    newton_s = solve_s / max(iters, 1)
    cell = lambda first, warm: dict(first_s=first, warm_s=warm, newton_iterations=warm / newton_s)
    out = dict(problem=name, n_params=problem.n_params, status=sol.status_name,
               objective=float(sol.objective), newton_iterations=iters,
               n_problem_parameters=int(sum(np.size(x) for x in jax.tree_util.tree_leaves(p))),
               solve=dict(first_s=first_s, warm_s=solve_s, newton_s=newton_s))
    out["envelope"] = cell(*timed(lambda: jrider.objective_gradient(problem, sol), repeats))
    tangent, transposed = _programs(problem, sol, _vertical(p))
    out["tangent"] = cell(*timed(tangent, repeats))
    out["transposed"] = cell(*timed(transposed, repeats))
    grad = jax.jit(jax.grad(lambda q: jrider.solve(problem, params=q).objective))
    g_first, g_warm = timed(lambda: grad(p), repeats)
    solve_jit = jax.jit(lambda q: jrider.solve(problem, params=q).objective)
    s_first, s_warm = timed(lambda: solve_jit(p), repeats)
    out["jit_grad_vs_jit_solve"] = dict(grad_first_s=g_first, grad_s=g_warm, solve_first_s=s_first,
                                        solve_s=s_warm, ratio=g_warm / s_warm)
    g_env = jrider.objective_gradient(problem, sol)
    out["max_relative_difference_envelope_vs_through"] = max(
        float(jnp.max(jnp.abs(a - b)) / (jnp.max(jnp.abs(b)) + 1e-300))
        for a, b in zip(jax.tree_util.tree_leaves(g_env), jax.tree_util.tree_leaves(grad(p)))
        if np.size(b))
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
             f"{'dJ*/dp envelope':>17} {'da*/dθ tangent':>17} {'transposed':>17} "
             f"{'jit(grad J*) / jit(solve)':>26}"]
    for r in results["single"]:
        s, g = r["solve"], r["jit_grad_vs_jit_solve"]
        cell = lambda k: f"{r[k]['warm_s'] * 1e3:6.2f} ms {r[k]['newton_iterations']:4.2f} it"
        lines.append(f"{r['problem']:<10} {r['n_params']:>3} {r['newton_iterations']:>5} "
                     f"{s['warm_s'] * 1e3:6.1f}ms {s['newton_s'] * 1e3:7.2f}ms "
                     f"{cell('envelope'):>17} {cell('tangent'):>17} {cell('transposed'):>17} "
                     f"{g['grad_s'] * 1e3:7.1f}/{g['solve_s'] * 1e3:6.1f} ms = {g['ratio']:4.2f}")
    lines.append("compile (first call) s: " + "; ".join(
        f"{r['problem']}: solve {r['solve']['first_s']:.1f}, envelope {r['envelope']['first_s']:.1f}, "
        f"tangent {r['tangent']['first_s']:.1f}, transposed {r['transposed']['first_s']:.1f}, "
        f"jit(grad) {r['jit_grad_vs_jit_solve']['grad_first_s']:.1f} vs jit(solve) "
        f"{r['jit_grad_vs_jit_solve']['solve_first_s']:.1f}" for r in results["single"]))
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
