"""The sensitivity figure: the largest elasticities of J* and the active limits' shadow
prices (:func:`jrider.sensitivity`)."""
from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def plot_sensitivities(sens, *, n: int = 15, figsize=(11.0, 6.0)) -> Figure:
    """Left: the n parameters with the largest |elasticity| (relative change of J* per
    relative change of the parameter). Right: the elasticities of the limits that hold
    J* up (nonzero shadow price). Returns a Figure with an Agg canvas."""
    fig = Figure(figsize=figsize, constrained_layout=True)
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2)
    limits = [e for e in sens.limits if e.derivative != 0 and np.isfinite(e.elasticity)]
    limits = sorted(limits, key=lambda e: -abs(e.elasticity))[:n]
    for ax, entries, title in ((left, sens.largest(n), "parameters"),
                               (right, limits, "limits (active)")):
        labels = [f"{e.group}: {e.name}" for e in entries][::-1]
        values = [e.elasticity for e in entries][::-1]
        ax.barh(np.arange(len(values)), values,
                color=["tab:red" if v > 0 else "tab:blue" for v in values])
        ax.set_yticks(np.arange(len(values)), labels, fontsize=8)
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_xlabel("elasticity  (θ / J*) dJ*/dθ")
        ax.set_title(title if entries else f"{title}: none")
    fig.suptitle(f"Sensitivities of J* = {sens.objective:.6g} ({sens.status}"
                 + (", degenerate point" if sens.degeneracy.get("degenerate") else "") + ")")
    return fig
