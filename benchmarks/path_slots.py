"""What unused path slots cost: one solve of the default problem (the riding trot, limits
at every instant, 4 pieces) from a = 0 with K path slots, all void (every slot at t0,
its rows masked), so that each K solves the same problem in the same iterations and
only the cost of an iteration differs. ``jrider.refine`` and ``refine_sweep`` solve
their first round so (with 16 and 32 slots by default).

    python benchmarks/path_slots.py                      # K = 0 16 32 64
    python benchmarks/path_slots.py --slots 0 32 --repeats 5 --json out.json

Warm medians of ``jrider.solve``, compilation apart. The results go to
benchmarks/results/path_slots.json (or ``--json PATH``), with the command, the commit and
the machine.
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
from _timing import print_and_save, timed  # noqa: E402

import jrider  # noqa: E402


def bench(slots, pieces, repeats) -> list:
    base = jrider.sitting_trot(pieces)
    rows = []
    for K in slots:
        problem = base.with_path_slots(K)
        last = []

        def run():
            last[:] = [jrider.solve(problem)]
            return last[0].objective

        first, warm = timed(run, repeats)
        sol = last[0]
        its = int(sol.inner_iterations)
        rows.append(dict(slots=K, n_params=problem.n_params, status=sol.status_name,
                         objective=float(sol.objective), iterations=its, solve_s=warm,
                         compile_s=first - warm, per_iteration_ms=1e3 * warm / max(its, 1)))
        print(f"  K = {K}: {rows[-1]}", flush=True)
    return rows


def table(rows) -> str:
    lines = [f"{'slots':>5} {'status':>10} {'J*':>12} {'iters':>5} {'solve s':>8} "
             f"{'ms/iter':>8} {'compile s':>9}"]
    for r in rows:
        lines.append(f"{r['slots']:>5} {r['status']:>10} {r['objective']:>12.8g} {r['iterations']:>5} "
                     f"{r['solve_s']:>8.3f} {r['per_iteration_ms']:>8.2f} {r['compile_s']:>9.1f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--slots", type=int, nargs="+", default=[0, 16, 32, 64])
    ap.add_argument("--pieces", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/path_slots.json)")
    args = ap.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores")
    return print_and_save(bench(args.slots, args.pieces, args.repeats), table, args.json)


if __name__ == "__main__":
    sys.exit(main())
