"""Solve the sitting trot (seed §7.1) and save its figures.

    python examples/solve_trot.py [out_dir]

8 pieces of C2 cubics per joint (50 parameters): the thesis' 4 pieces (10 parameters)
have no feasible point with this model's data. The first solve compiles the solver
(10-60 s on 2 CPU cores); later solves of the same structure reuse it.
"""
import os
import sys

import numpy as np

import jrider
from jrider import plotting
from jrider.report import limit_findings, trot_verdict

out = sys.argv[1] if len(sys.argv) > 1 else "trot_example"
os.makedirs(out, exist_ok=True)

problem = jrider.sitting_trot(n_pieces=8)
sol = jrider.solve(problem)
print(sol.status_name, "J* =", float(sol.objective), "max violation", float(sol.max_violation))

a = np.asarray(sol.params)
print(trot_verdict(problem, sol, limit_findings(problem, a))["text"])
plotting.plot_angles(problem, a).savefig(os.path.join(out, "angles.png"), dpi=110)
plotting.plot_torques(problem, a).savefig(os.path.join(out, "torques.png"), dpi=110)
plotting.plot_posture_strip(problem, a).savefig(os.path.join(out, "posture_strip.png"), dpi=110)
print("figures in", out)
