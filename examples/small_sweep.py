"""A small weight sweep: 8 random weightings of the thesis' 10-parameter sitting trot
solved in one call of jrider.sweep (on a CPU, one worker per core, each solving the next
member; docs/sweep.md).

    python examples/small_sweep.py
"""
import numpy as np

import jrider
from jrider.sweep import log_uniform_weights, sweep

problem = jrider.sitting_trot(n_pieces=4)
W = log_uniform_weights(8, low=0.1, high=10.0, seed=0)       # factors on unit weights
res = sweep(problem, weights=W, progress=lambda done, B, s: print(f"{done}/{B} solved ({s:.1f} s)"))
feasible = np.asarray(res.feasible(1e-6))
for k in range(W.shape[0]):
    print(f"member {k}: {res.status[k]:15s} J* = {float(res.objective[k]):.6g}  feasible {feasible[k]}")
