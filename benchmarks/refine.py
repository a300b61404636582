"""Limits at every instant: jrider.refine against the same refinement driven by CasADi +
IPOPT (exact Hessian) and SciPy SLSQP, on the sitting trot (limits="every_instant",
periodic boundary) of the given formulation (default riding, the library's default; with
--formulation thesis, 5 pieces are 50 parameters, 9 are 90) at the given numbers of
pieces.

Every solver runs the same loop on the same functions: solve from a = 0, check the 1 ms
grid, add the times where a torque limit or position condition is broken beyond its
tolerance (jrider.problem.refine.violating_times), solve again from the last solution,
until the check holds or a solve fails (at most --max-rounds solves). jrider's time is
jrider.refine's wall time, refinement rounds included: cold (compilation included) and
the median of warm repeats; with --warm-start, jrider.refine(..., warm_start=True) too
(row "jrider warm": the rounds after the first start their multipliers warm). The peers' time is the sum of their solve times, their JAX
functions compiled beforehand (reported apart).

    python benchmarks/refine.py --pieces 4 8                        # the riding trot
    python benchmarks/refine.py --formulation thesis --pieces 5 9
"""
import argparse
import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _peers  # noqa: E402
from _timing import print_and_save  # noqa: E402

import jrider  # noqa: E402
from jrider.problem.refine import Tolerances, check  # noqa: E402
from jrider.sweep import slot_bucket  # noqa: E402


def _in_bucket(problem, times):
    """problem with the path times ``times`` in the fewest slots of SLOT_BUCKETS that hold
    them, as jrider.sweep.refine_sweep solves a member."""
    prob = problem.with_path_slots(slot_bucket(len(times)))
    pt = np.full(prob.path_slots, prob.t0)
    pt[:len(times)] = np.sort(times)
    return prob.with_params(path_times=pt)


_PEER_FUNCTIONS: dict = {}


def _peer_functions(name, prob):
    """(the peer's compiled JAX functions of prob's structure, seconds compiling them now:
    0 if an earlier member compiled them; the params are an argument of each)."""
    key = (name == "ipopt", id(prob.nlp.stacked))
    hit = _PEER_FUNCTIONS.get(key)
    if hit is not None and hit.nlp.stacked is prob.nlp.stacked:
        return hit, 0.0
    fns = _PEER_FUNCTIONS[key] = _peers.jax_functions(prob.nlp, prob.params, hessians=key[0])
    return fns, fns.compile_seconds + (fns.timing["hessian_compile_seconds"] or 0.0)


def peer_refine(name, problem, *, max_rounds, tol, buckets=False):
    """The refinement loop with a peer solver: its rounds, total solve seconds, the JAX
    functions' compile seconds, and the last round's result. buckets: each round in the
    fewest path slots that hold its times (as refine_sweep(slot_buckets=True))."""
    solver = _peers.PEERS[name]
    prob = _in_bucket(problem, []) if buckets else problem
    x, rounds, solve_s, compile_s = np.zeros(problem.n_params), [], 0.0, 0.0
    for _ in range(max_rounds):
        fns, dt = _peer_functions(name, prob)
        compile_s += dt
        r = solver(fns, prob.params, x)
        solve_s += r.seconds
        chk = check(prob, r.params, tol)
        ex, holds = chk.excess, chk.holds
        new = chk.new if r.success else np.zeros(0)
        rounds.append(dict(path_times=int(prob.path_times.size), status=r.status,
                           objective=r.objective, max_violation=r.max_violation,
                           position_excess_m=ex.position, torque_excess_Nm=ex.torque,
                           iterations=r.iterations, seconds=r.seconds, added=int(new.size)))
        x = r.params
        if not r.success or holds or new.size == 0:
            break
        times = np.concatenate([prob.path_times, new])
        prob = _in_bucket(problem, times) if buckets else prob.with_path_times(times)
    return dict(name=name, rounds=rounds, holds=bool(holds), success=bool(r.success),
                objective=float(r.objective), solve_s=solve_s, compile_s=compile_s)


def jrider_refine(problem, *, max_rounds, tol, repeats, warm_start=False):
    def once():
        return jrider.refine(problem, tolerances=tol, max_rounds=max_rounds, warm_start=warm_start)
    t0 = time.perf_counter()
    res = once()
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = once()
        warm.append(time.perf_counter() - t0)
    rounds = [dict(path_times=r.path_times, status=r.status.name, objective=r.objective,
                   position_excess_m=r.excess.position, torque_excess_Nm=r.excess.torque,
                   seconds=r.seconds, added=r.added) for r in res.rounds]
    return dict(name="jrider warm" if warm_start else "jrider", rounds=rounds, holds=res.holds, success=res.converged,
                objective=float(res.solution.objective),
                max_violation=float(res.solution.max_violation), cold_s=cold,
                solve_s=float(np.median(warm)) if warm else cold)


def bench(n_pieces, *, formulation, peers, max_rounds, repeats, tol, warm):
    problem = jrider.sitting_trot(n_pieces, formulation=formulation)
    print(f"== {formulation}, {n_pieces} pieces, {problem.n_params} parameters", flush=True)
    out = {"formulation": formulation, "n_pieces": n_pieces, "n_params": problem.n_params,
           "jrider": jrider_refine(problem, max_rounds=max_rounds, tol=tol, repeats=repeats)}
    print("  jrider", out["jrider"], flush=True)
    if warm:
        out["jrider warm"] = jrider_refine(problem, max_rounds=max_rounds, tol=tol,
                                           repeats=repeats, warm_start=True)
        print("  jrider warm", out["jrider warm"], flush=True)
    for name in peers:
        out[name] = peer_refine(name, problem, max_rounds=max_rounds, tol=tol)
        print(f"  {name}", out[name], flush=True)
    return out


def table(results) -> str:
    lines = [f"{'params':>6} {'solver':>11} {'rounds':>6} {'holds':>5} {'ok':>5} {'J*':>12} "
             f"{'viol':>8} {'time s':>8} {'compile s':>9} {'x jrider':>8}"]
    for r in results:
        jr = r["jrider"]["solve_s"]
        for name in ["jrider"] + [k for k in r if k not in ("formulation", "n_pieces", "n_params", "jrider")]:
            e = r[name]
            comp = max(0.0, e["cold_s"] - e["solve_s"]) if "cold_s" in e else e["compile_s"]
            viol = e.get("max_violation", e["rounds"][-1].get("max_violation", float("nan")))
            lines.append(f"{r['n_params']:>6} {name:>11} {len(e['rounds']):>6} {str(e['holds']):>5} "
                         f"{str(e['success']):>5} {e['objective']:>12.6g} {viol:>8.2g} {e['solve_s']:>8.2f} "
                         f"{comp:>9.1f} {e['solve_s'] / jr:>8.2f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pieces", type=int, nargs="+", default=[4, 8])
    ap.add_argument("--formulation", default="riding", choices=["riding", "thesis"])
    ap.add_argument("--peers", nargs="*", default=["ipopt", "slsqp"], choices=["ipopt", "slsqp"])
    ap.add_argument("--max-rounds", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=1, help="warm repeats of jrider.refine")
    ap.add_argument("--warm-start", action="store_true",
                    help="also time jrider.refine(..., warm_start=True) (row 'jrider warm')")
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/refine.json)")
    args = ap.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores")
    tol = Tolerances()
    results = [bench(k, formulation=args.formulation, peers=args.peers, max_rounds=args.max_rounds,
                     repeats=args.repeats, tol=tol, warm=args.warm_start) for k in args.pieces]
    return print_and_save(results, table, args.json)


if __name__ == "__main__":
    sys.exit(main())
