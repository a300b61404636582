"""The README figures: docs/figures/default_posture.png (the Table A.21 riding posture)
and, with --trot, docs/figures/trot_angles.png (the default `jrider trot` result).

    python examples/make_figures.py [--trot]
"""
import os
import sys

import numpy as np

import jrider
from jrider import plotting

here = os.path.dirname(os.path.abspath(__file__))
out = os.path.join(here, os.pardir, "docs", "figures")
os.makedirs(out, exist_ok=True)

fig = plotting.plot_posture(title="Correct riding posture (seed Table A.21)")
fig.savefig(os.path.join(out, "default_posture.png"), dpi=100)
print("wrote", os.path.normpath(os.path.join(out, "default_posture.png")))

if "--trot" in sys.argv:
    # the `jrider trot` default: the riding formulation, 4 pieces, limits refined until they
    # hold on the 1 ms grid
    problem = jrider.sitting_trot()
    ref = jrider.refine(problem)
    sol = ref.solution
    print(sol.status_name, "J* =", float(sol.objective), "holds:", ref.holds)
    title = (f"Sitting trot, riding formulation, {problem.n_params} parameters: {sol.status_name}, "
             f"J* = {float(sol.objective):.4g}, limits held on the 1 ms grid: {ref.holds}")
    plotting.plot_angles(ref.problem, np.asarray(sol.params), title=title).savefig(
        os.path.join(out, "trot_angles.png"), dpi=90)
    print("wrote", os.path.normpath(os.path.join(out, "trot_angles.png")))
