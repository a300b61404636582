"""Compile and run time with XLA's CPU fusion emitters on (XLA's default) and off
(:data:`jrider._config.FAST_CPU_COMPILE_FLAG`, what the ``jrider`` command and the test
suite use), side by side: each case in a fresh process, the two settings alternating
within each repeat; medians over the repeats.

    python benchmarks/compile_flags.py                 # the default refined trot
    python benchmarks/compile_flags.py --repeats 5

Cases: ``refine`` (jrider.refine(jrider.sitting_trot()): the first call, compilation
included, then the median of 3 warm calls) and ``toy`` (the interior point on a 4-unknown
NLP with one equality and one inequality, HS071: compile time of the jitted solve). The
first call minus the warm call is the compile time. The results go to
benchmarks/results/compile_flags.json (or ``--json PATH``).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import save_results  # noqa: E402

_CASE = r'''
import json, statistics, time
import jax
import jax.numpy as jnp
import numpy as np
import jrider
from jrider.solver import NLP, SolverOptions, Status, solve

def refine():
    prob = jrider.sitting_trot()
    t = time.perf_counter(); r = jrider.refine(prob); first = time.perf_counter() - t
    warm = []
    for _ in range(3):
        t = time.perf_counter(); jrider.refine(prob); warm.append(time.perf_counter() - t)
    return dict(first_s=first, warm_s=statistics.median(warm), status=Status(int(r.solution.status)).name,
                objective=float(r.solution.objective))

def toy():
    A = np.concatenate([np.eye(4), -np.eye(4)])               # 1 <= a <= 5
    nlp = NLP(n_params=4, residual=lambda a, p: jnp.sqrt(a[0] * a[3] * (a[0] + a[1] + a[2]) + a[2])[None],
              equality=lambda a, p: jnp.array([a @ a - 40.0]),
              inequality=lambda a, p: jnp.array([25.0 - jnp.prod(a)]),
              linear_A=A, linear_b=lambda p: jnp.concatenate([5.0 * jnp.ones(4), -jnp.ones(4)]))
    f = jax.jit(lambda x0: solve(nlp, x0=x0, options=SolverOptions(method="interior")))
    x = jnp.array([1.0, 5.0, 5.0, 1.0])
    t = time.perf_counter(); exe = f.lower(x).compile(); c = time.perf_counter() - t
    warm = []
    for _ in range(5):
        t = time.perf_counter(); jax.block_until_ready(exe(x)); warm.append(time.perf_counter() - t)
    return dict(first_s=c + statistics.median(warm), warm_s=statistics.median(warm),
                status=Status(int(exe(x).status)).name, objective=float(exe(x).objective))

print("RESULT" + json.dumps({"refine": refine, "toy": toy}[CASE]()))
'''

SETTINGS = {"fusion emitters on (XLA's default)": "--xla_cpu_use_fusion_emitters=true",
            "fusion emitters off (jrider's)": "--xla_cpu_use_fusion_emitters=false"}


def run_case(case: str, flag: str) -> dict:
    env = dict(os.environ, XLA_FLAGS=flag)
    out = subprocess.run([sys.executable, "-c", f"CASE = {case!r}\n" + _CASE], env=env, capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out.split("RESULT", 1)[1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=["refine", "toy"], choices=["refine", "toy"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    results = []
    for case in args.cases:
        runs = {name: [] for name in SETTINGS}
        for _ in range(args.repeats):
            for name, flag in SETTINGS.items():
                runs[name].append(run_case(case, flag))
        row = {"case": case}
        for name, rs in runs.items():
            first = statistics.median(r["first_s"] for r in rs)
            warm = statistics.median(r["warm_s"] for r in rs)
            row[name] = dict(compile_s=first - warm, first_s=first, warm_s=warm, status=rs[0]["status"],
                             objective=rs[0]["objective"], repeats=rs)
        on, off = (row[n]["compile_s"] for n in SETTINGS)
        row["compile_ratio_on_over_off"] = on / off
        results.append(row)
        print(f"{case}: " + "; ".join(f"{n}: compile {row[n]['compile_s']:.2f} s, run {row[n]['warm_s']:.3f} s, "
                                     f"J {row[n]['objective']:.10g}" for n in SETTINGS)
              + f"; compile on/off {row['compile_ratio_on_over_off']:.2f}x", flush=True)
    save_results(results, args.json)


if __name__ == "__main__":
    main()
