"""Multi-start benchmark: ``jrider.multistart`` (n starts in one sharded call) against the
same n starts solved one by one with CasADi + IPOPT (exact Hessian via JAX) and SciPy
SLSQP, on the sitting trot.

    python benchmarks/multistart.py                       # n_pieces 8 12, 16 starts
    python benchmarks/multistart.py --pieces 12 --starts 32 --peers ipopt --json out.json

The trot has several local optima (docs/solver.md, "Several local optima"), so which one
a solve from a = 0 reaches depends on the method's path; a multistart is how the lowest
one is found.
The starts are ``jrider.sweep.feasible_starts`` (start 0 is a = 0), the same for every
solver. jrider's time is the whole multistart call, warm (median of ``--repeats``; its
compile is reported apart); a peer's is the sum of its solves (its JAX functions are
compiled before the clock starts). Each solver's best is its lowest objective among its
feasible members (violation <= 1e-6, scaled as the NLP scales its constraints), its
distinct optima are clustered as ``multistart`` clusters its own (objectives within 1e-6
relative, parameters within 1e-3). "from a = 0" is start 0 alone. jrider's one solve from
a = 0 (jrider.solve, warm median) is timed too, and the multistart's time over it
printed. The results go to
benchmarks/results/multistart.json (or ``--json PATH``), with the command, the commit and
the machine.
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _peers
import jax
import numpy as np
from _timing import print_and_save, timed

import jrider
from jrider.solver import SolverOptions
from jrider.sweep import batch_mesh, multistart, use_cpu_devices
from jrider.sweep.multistart import best_member, cluster_optima

FEAS_TOL = 1e-6


def summary(name, J, V, success, seconds, iterations, params, compile_s=None):
    """One solver's row: best feasible objective, its member, from-zero objective, etc."""
    J, V = np.asarray(J, float), np.asarray(V, float)
    best, feas = best_member(J, V, feasibility_tol=FEAS_TOL)
    best = best if feas[best] else -1
    optima = cluster_optima(J, params, feas, np.asarray(success, bool), V)
    return dict(solver=name, seconds=float(seconds), compile_seconds=compile_s,
                feasible=int(feas.sum()), starts=int(J.size), distinct_optima=len(optima),
                best_objective=float(J[best]) if best >= 0 else float("nan"), best_member=best,
                zero_objective=float(J[0]), zero_violation=float(V[0]),
                least_violation=float(np.nanmin(V)) if np.isfinite(V).any() else float("nan"),
                iterations=[int(i) for i in iterations], objectives=[float(j) for j in J],
                violations=[float(v) for v in V])


def bench(n_pieces, *, starts, seed, spread, peers, repeats, mesh, dual_step="primal",
          schedule="auto", log=print) -> dict:
    problem = jrider.sitting_trot(n_pieces=n_pieces, limits="grid", formulation="thesis")
    log(f"\n== sitting trot, n_pieces = {n_pieces}: {problem.n_params} parameters; {starts} starts "
        f"(seed {seed}, spread {spread}) on {mesh.devices.size} device(s); interior_dual_step "
        f"{dual_step}; schedule {schedule} ==")
    opt = SolverOptions(interior_dual_step=dual_step)
    last = []                                  # the last call's result, for its members

    def run():
        last[:] = [multistart(problem, n=starts, seed=seed, spread=spread, mesh=mesh, options=opt,
                              schedule=schedule)]
        return last[0].solutions

    first, warm = timed(run, repeats)
    ms = last[0]
    sol = ms.solutions
    its = np.asarray(sol.inner_iterations)
    jr = summary("jrider multistart", np.asarray(sol.objective), np.asarray(sol.max_violation),
                 np.asarray(sol.converged), warm, its, np.asarray(sol.params),
                 compile_s=first - warm)
    jr["statuses"] = list(ms.status)
    one_first, one = timed(lambda: jrider.solve(problem, options=opt).params, repeats)
    jr["one_solve_seconds"], jr["one_solve_compile_seconds"] = one, one_first - one
    log(f"  jrider: one solve from a = 0 {one:.3f} s warm; the multistart is "
        f"{warm / one:.1f}x one solve")
    log(f"  jrider: first call {first:.1f} s, warm {jr['seconds']:.2f} s (median of {repeats}); "
        f"best J {jr['best_objective']:.8g} (member {jr['best_member']}), from a = 0 "
        f"{jr['zero_objective']:.8g}; {jr['feasible']}/{starts} feasible, "
        f"{jr['distinct_optima']} distinct optima, {int(its.sum())} iterations")
    rows = [jr]
    fns = _peers.jax_functions(problem.nlp, hessians="ipopt" in peers) if peers else None
    for name in peers:
        res = []
        for k, x0 in enumerate(ms.starts):
            try:
                res.append(_peers.PEERS[name](fns, problem.params, np.asarray(x0)))
            except Exception as e:                               # a peer failing is a result
                log(f"  {name} start {k}: FAILED ({type(e).__name__}: {e})")
                res.append(None)
        ok = [r for r in res if r is not None]
        pick = lambda f, d: [f(r) if r is not None else d for r in res]
        row = summary(name, pick(lambda r: r.objective, np.nan), pick(lambda r: r.max_violation, np.nan),
                      pick(lambda r: r.success, False), sum(r.seconds for r in ok),
                      pick(lambda r: r.iterations, -1),
                      np.stack(pick(lambda r: r.params, np.full(problem.n_params, np.nan))))
        row["statuses"] = pick(lambda r: r.status[:48], "error")
        row["seconds_each"] = pick(lambda r: r.seconds, float("nan"))
        rows.append(row)
        log(f"  {name}: {row['seconds']:.2f} s in all (median {np.nanmedian(row['seconds_each']):.2f} s a "
            f"start); best J {row['best_objective']:.8g} (start {row['best_member']}), from a = 0 "
            f"{row['zero_objective']:.8g}; {row['feasible']}/{starts} feasible, "
            f"{row['distinct_optima']} distinct optima")
    return dict(n_pieces=n_pieces, n_params=problem.n_params, starts=starts, seed=seed,
                spread=spread, devices=int(mesh.devices.size), dual_step=dual_step, schedule=schedule,
                rows=rows)


def table(results) -> str:
    head = (f"{'n':>4} {'solver':<18} {'starts':>6} {'time s':>8} {'compile s':>9} {'best J':>12} "
            f"{'J from 0':>12} {'feasible':>8} {'min viol':>8} {'optima':>6} {'t/t_jrider':>10}")
    lines = [head, "-" * len(head)]
    for res in results:
        t_jr = res["rows"][0]["seconds"]
        for r in res["rows"]:
            c = "" if r["compile_seconds"] is None else f"{r['compile_seconds']:.1f}"
            lines.append(f"{res['n_params']:>4} {r['solver']:<18} {r['starts']:>6} {r['seconds']:>8.2f} "
                         f"{c:>9} {r['best_objective']:>12.8g} {r['zero_objective']:>12.8g} "
                         f"{r['feasible']:>4}/{r['starts']:<3} {r['least_violation']:>8.1e} {r['distinct_optima']:>6} "
                         f"{r['seconds'] / t_jr:>10.2f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pieces", type=int, nargs="+", default=[8, 12])
    ap.add_argument("--starts", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--spread", type=float, default=0.5)
    ap.add_argument("--peers", nargs="*", default=["ipopt"], choices=sorted(_peers.PEERS))
    ap.add_argument("--repeats", type=int, default=1, help="warm repeats of the multistart call")
    ap.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                    help="split the CPU into N JAX devices (default: one per core)")
    ap.add_argument("--dual-step", choices=("primal", "full"), default="primal",
                    help="jrider's SolverOptions.interior_dual_step (default: solve's default)")
    ap.add_argument("--schedule", choices=("auto", "queue", "processes"), default="auto",
                    help="jrider's sweep schedule for the starts (default: multistart's default)")
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/multistart.json)")
    args = ap.parse_args(argv)
    if args.starts < 1 or args.repeats < 1:
        ap.error(f"--starts and --repeats must be >= 1, got {args.starts} and {args.repeats}")
    n_dev = args.cpu_devices or os.cpu_count() or 1
    if n_dev < 1:
        ap.error(f"--cpu-devices must be >= 1, got {n_dev}")
    use_cpu_devices(n_dev)                       # before JAX's first computation
    mesh = batch_mesh(jax.devices("cpu"))
    print(f"jax {jax.__version__} on {mesh.devices.size} CPU device(s), {os.cpu_count()} CPU cores")
    results = [bench(k, starts=args.starts, seed=args.seed, spread=args.spread, peers=args.peers,
                     repeats=args.repeats, mesh=mesh, dual_step=args.dual_step, schedule=args.schedule)
               for k in args.pieces]
    return print_and_save(results, table, args.json)


if __name__ == "__main__":
    sys.exit(main())
