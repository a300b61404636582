"""Change the cost weights without recompiling: the weights are a traced parameter, so
solving the same problem with other ``params`` reuses the compiled solver (only the first
solve compiles).

    python examples/change_weights.py

Weights are ordered T_A, T_B, T_C, T_L5, T_T12, T_D, T_E, T_F, T_T1, T_CS1, M_horse,
F_horse (jrider.problem.core.TERM_NAMES).
"""
import time

import jax.numpy as jnp
import numpy as np

import jrider
from jrider.problem.core import TERM_NAMES, normalised_weights

problem = jrider.sitting_trot(n_pieces=8)
w_spine = np.ones(12)
w_spine[[3, 4]] = 10.0                       # spare the lumbar spine: L5 and T12 x 10
weightings = {"unit": np.ones(12), "normalised": normalised_weights(), "spare the spine": w_spine}

for name, w in weightings.items():
    t0 = time.perf_counter()
    params = problem.params.replace(weights=jnp.asarray(w))
    sol = jrider.solve(problem, params=params)
    terms = np.asarray(problem.cost_terms(sol.params, params))
    big = TERM_NAMES[int(np.argmax(terms))]
    print(f"{name:16s} {sol.status_name:15s} J* = {float(sol.objective):.6g}  largest term "
          f"{big}  ({time.perf_counter() - t0:.1f} s)")
