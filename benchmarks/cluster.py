"""The sweep's throughput through a Dask cluster against the local "processes" schedule,
side by side on the same machine, in one run.

    python benchmarks/cluster.py                           # 256 members, 3 repeats
    python benchmarks/cluster.py --size 64 --repeats 2 --json out.json

The problem: the thesis trot at 8 pieces with its limits on the grid (50 parameters);
the members: the normalised weights times log-uniform factors in [0.1, 10] (seed 0).
Engines, alternating within each repeat: ``schedule="processes"`` (one worker process
per core, pinned) and a ``LocalCluster`` of as many worker processes, one thread each
(``jrider.sweep.cluster.local_cluster``). The first call of each (compiling, starting the
workers and loading the program into them) is timed apart from the median of the warm
repeats. Also timed: the same Dask sweep with a store (``store=``, shards of 64 members),
to show what writing the members as they finish costs. Every member must equal the
processes schedule's, bit for bit. Results go to benchmarks/results/cluster.json (or
``--json PATH``) with the command, commit and machine.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _timing import print_and_save  # noqa: E402

import jrider  # noqa: E402
from jrider.problem.core import normalised_weights  # noqa: E402
from jrider.sweep import cluster, default_workers, log_uniform_weights, processes, sweep  # noqa: E402


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def run(size: int, repeats: int) -> dict:
    problem = jrider.sitting_trot(formulation="thesis", n_pieces=8, limits="grid")
    W = log_uniform_weights(size, low=0.1, high=10.0, seed=0, base=normalised_weights())
    n = default_workers()
    client = cluster.local_cluster(n)
    tmp = tempfile.mkdtemp()
    try:
        engines = {
            "processes": lambda k: sweep(problem, weights=W, schedule="processes"),
            "dask": lambda k: sweep(problem, weights=W, client=client),
            "dask_store": lambda k: sweep(problem, weights=W, client=client,
                                          store=os.path.join(tmp, f"s{k}")),
        }
        first, warm, ref = {}, {k: [] for k in engines}, None
        for k, fn in engines.items():
            first[k], res = _timed(lambda: fn("first"))
            ref = res if ref is None else ref
            np.testing.assert_array_equal(res.solution.params, ref.solution.params, err_msg=k)
            assert res.status == ref.status, k
        for r in range(repeats):
            for k, fn in engines.items():
                dt, res = _timed(lambda: fn(r))
                warm[k].append(dt)
                np.testing.assert_array_equal(res.solution.params, ref.solution.params, err_msg=k)
        med = {k: statistics.median(v) for k, v in warm.items()}
        return {"size": size, "repeats": repeats, "workers": n, "n_params": problem.n_params,
                "task_members": cluster.task_size(size, n),
                "converged": int(np.sum(ref.converged)), "first_s": first, "warm_s": warm,
                "median_s": med,
                "members_per_s": {k: size / v for k, v in med.items()},
                "overhead": {k: med[k] / med["processes"] - 1.0 for k in ("dask", "dask_store")},
                "equal_bit_for_bit": True}
    finally:
        client.close()
        client.cluster.close()
        processes.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)


def table(r) -> str:
    rows = [f"{r['size']} members, {r['n_params']} parameters, {r['workers']} workers "
            f"({r['converged']} converged; Dask tasks of {r['task_members']} members)",
            f"{'engine':<12} {'first call [s]':>15} {'warm median [s]':>16} {'members/s':>10} {'vs processes':>13}"]
    for k in ("processes", "dask", "dask_store"):
        over = "" if k == "processes" else f"{100 * r['overhead'][k]:+.1f} %"
        rows.append(f"{k:<12} {r['first_s'][k]:>15.1f} {r['median_s'][k]:>16.2f} "
                    f"{r['members_per_s'][k]:>10.1f} {over:>13}")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/cluster.json)")
    args = ap.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores")
    return print_and_save(run(args.size, args.repeats), table, args.json)


if __name__ == "__main__":
    sys.exit(main())
