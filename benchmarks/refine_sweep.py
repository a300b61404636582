"""Sweep with limits at every instant: B weightings of the default problem (the riding
trot, limits at every instant) refined member by member in one call of
``jrider.sweep.refine_sweep``, against the same refinement loop run member after member
with CasADi + IPOPT (exact Hessian) on the same jrider functions
(``benchmarks/refine.py``'s ``peer_refine``).

    python benchmarks/refine_sweep.py --size 1024 --serial 16
    python benchmarks/refine_sweep.py --size 32 --serial 4 --json out.json

Weightings: the normalised weights times log-uniform factors in [0.1, 10] (seed 0). Both
start every member from a = 0 and solve each round in the fewest path slots of
``jrider.sweep.SLOT_BUCKETS`` that hold its path times (the first round in none); with
``--no-buckets``, every round in room for ``--slots`` path times (32), doubled where a
member needs more. jrider's time is the wall time of the whole call, every round and
dense check included (and the compile of a structure not compiled before, reported as
compile_in_call_s), the median of ``--repeats`` calls (each call's time is kept); the
programs are compiled before it, by a first call on 2 members and a sweep of those 2 in
every bucket, reported apart. IPOPT solves the first ``--serial`` members; its solutions
per second are extrapolated from its mean time per member (linear in B). Agreement, member by member on
that subset: both CONVERGED with the dense check holding, and jrider's objective no
higher than IPOPT's + 1e-6 relative. ``--warm-start``: jrider's later rounds start warm
(IPOPT's stay cold). The results go to benchmarks/results/refine_sweep.json
(or ``--json PATH``), with the command, the commit and the machine.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _timing import print_and_save  # noqa: E402
from refine import peer_refine  # noqa: E402

import jrider  # noqa: E402
from jrider.problem.refine import Tolerances  # noqa: E402
from jrider.sweep import SLOT_BUCKETS, log_uniform_weights, refine_sweep, sweep  # noqa: E402

REL_TOL = 1e-6


def bench(size, serial, pieces, max_rounds, schedule, slots, warm_start=False, buckets=True,
          repeats=1):
    # --no-buckets: room for `slots` path times from the start; a member that needs more
    # doubles them (another structure: compiled on its first use, then kept per structure)
    problem = jrider.sitting_trot(pieces).with_path_slots(slots)
    base = np.asarray(problem.params.weights)
    W = base[None] * log_uniform_weights(size, low=0.1, high=10.0, seed=0)
    tol = Tolerances()
    t0 = time.perf_counter()
    refine_sweep(problem, weights=W[:2], max_rounds=max_rounds, schedule=schedule,   # compiles
                 warm_start=warm_start, slot_buckets=buckets)
    if buckets:                     # every bucket's program, whichever the 2 members used
        for K in SLOT_BUCKETS:
            sweep(problem.with_path_slots(K), weights=W[:2], schedule=schedule,
                  overrides={"path_times": np.full((2, K), problem.t0)})
    warmup = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = refine_sweep(problem, weights=W, max_rounds=max_rounds, schedule=schedule,
                           warm_start=warm_start, slot_buckets=buckets)
        walls.append(time.perf_counter() - t0)
    wall = float(np.median(walls))
    status = np.asarray(res.sweep.status)
    jr = dict(wall_s=wall, walls_s=walls, warmup_2_members_s=warmup, rate=size / wall,
              compile_in_call_s=float(res.sweep.compile_seconds), slot_buckets=buckets,
              converged_and_holds=int(res.converged.sum()), holds=int(res.holds.sum()),
              statuses={s: int(np.sum(status == s)) for s in sorted(set(status))},
              rounds={int(k): int(np.sum(res.rounds == k)) for k in sorted(set(res.rounds))},
              schedule=res.sweep.schedule, warm_start=warm_start)
    print("  jrider", jr, flush=True)
    peers, seconds, compile_s = [], [], 0.0
    for i in range(serial):
        r = peer_refine("ipopt", problem.with_params(weights=W[i]), max_rounds=max_rounds, tol=tol,
                        buckets=buckets)
        peers.append(r)
        seconds.append(r["solve_s"])
        compile_s += r["compile_s"]
    agree = []
    for i, r in enumerate(peers):
        j = float(res.sweep.solution.objective[i])
        agree.append(dict(member=i, jrider=j, ipopt=r["objective"], ipopt_holds=r["holds"],
                          jrider_holds=bool(res.converged[i]),
                          no_higher=bool(j <= r["objective"] * (1 + REL_TOL))))
    ip_rate = 1.0 / float(np.mean(seconds))
    out = dict(size=size, pieces=pieces, n_params=problem.n_params, slots=slots,
               final_slots=res.problem.path_slots, jrider=jr,
               ipopt=dict(serial=serial, mean_s=float(np.mean(seconds)),
                          median_s=float(np.median(seconds)), rate=ip_rate,
                          compile_s=compile_s, holds=int(sum(r["holds"] for r in peers))),
               agreement=agree, ratio=jr["rate"] / ip_rate)
    print("  ipopt", out["ipopt"], flush=True)
    return out


def table(results) -> str:
    lines = [f"{'B':>5} {'params':>6} {'jrider /s':>10} {'held':>9} {'IPOPT /s':>9} {'ratio':>7} "
             f"{'no higher':>9} {'IPOPT held':>10}"]
    for r in results:
        jr, ip = r["jrider"], r["ipopt"]
        nh = sum(a["no_higher"] for a in r["agreement"])
        lines.append(f"{r['size']:>5} {r['n_params']:>6} {jr['rate']:>10.3f} "
                     f"{jr['converged_and_holds']:>4}/{r['size']:<4} {ip['rate']:>9.3f} "
                     f"{r['ratio']:>6.1f}x {nh:>4}/{ip['serial']:<4} {ip['holds']:>5}/{ip['serial']:<4}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--serial", type=int, default=16)
    ap.add_argument("--pieces", type=int, default=4)
    ap.add_argument("--max-rounds", type=int, default=8)
    ap.add_argument("--schedule", default="processes")
    ap.add_argument("--slots", type=int, default=32,
                    help="with --no-buckets: path slots to start with (default 32)")
    ap.add_argument("--no-buckets", action="store_true",
                    help="every member in the same path slots (refine_sweep(slot_buckets=False))")
    ap.add_argument("--warm-start", action="store_true",
                    help="jrider's rounds after the first start warm (refine_sweep(warm_start=True))")
    ap.add_argument("--repeats", type=int, default=1,
                    help="timed calls of jrider's refined sweep; its time is their median")
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/refine_sweep.json)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores")
    results = [bench(args.size, args.serial, args.pieces, args.max_rounds, args.schedule, args.slots,
                     warm_start=args.warm_start, buckets=not args.no_buckets, repeats=args.repeats)]
    return print_and_save(results, table, args.json)


if __name__ == "__main__":
    sys.exit(main())
