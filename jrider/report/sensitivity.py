"""The optimum's sensitivities in physical units: how J* changes with the rider's body,
the loads, the saddle's motion and every limit (``jrider.sensitivity``).

All derivatives come from the envelope theorem (:func:`jrider.solver.objective_gradient`):
at a KKT point, dJ*/dθ is the partial derivative of the Lagrangian in θ with a* and the
multipliers held, exact to first order for the active set found (see
:func:`jrider.solver.degeneracy` for where that is one-sided).

Each :class:`Entry` has the parameter's value in its unit, dJ*/dθ in J's unit per that
unit, and the elasticity θ/J* dJ*/dθ (the relative change of J* per relative change of
θ; for a length, the scaling of the joint placement vector; for a saddle range, the
scaling of that channel's oscillation). A limit's entry is its shadow price: dJ*/d(bound)
per N m of torque capacity or per degree of range (negative: relaxing the bound lowers
J*); it is zero for a limit that is inactive everywhere.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from jrider.physics import data as _data
from jrider.physics.model import JOINT_PARENT, LOAD_KINDS

_DEG = math.pi / 180.0
_CHANNELS = ("surge", "vertical", "pitch")
_CHANNEL_UNITS = ("m", "m", "deg")


@dataclasses.dataclass(frozen=True)
class Entry:
    """One named parameter: group, name, unit, value, derivative dJ*/dθ [J unit / unit],
    elasticity (θ/J* dJ*/dθ, NaN where θ or J* is 0)."""

    group: str
    name: str
    unit: str
    value: float
    derivative: float
    elasticity: float


@dataclasses.dataclass(frozen=True)
class Sensitivity:
    """J* (objective), the solve's status, its degeneracy flags and the entries: the
    physical parameters and the cost weights (parameters; a weight's elasticity is its
    term's share of J*) and the limits' shadow prices (limits)."""

    objective: float
    status: str
    degeneracy: dict
    parameters: tuple
    limits: tuple

    def to_dict(self) -> dict:
        """sensitivities.json's content (see docs/sensitivity.md); NaN is written null."""
        finite = lambda v: v if not isinstance(v, float) or math.isfinite(v) else None
        rows = lambda es: [{k: finite(v) for k, v in dataclasses.asdict(e).items()} for e in es]
        return dict(objective=finite(self.objective), status=self.status, degeneracy=self.degeneracy,
                    parameters=rows(self.parameters), limits=rows(self.limits))

    def largest(self, n: int = 10) -> list:
        """The n parameters with the largest |elasticity|."""
        ranked = [e for e in self.parameters if np.isfinite(e.elasticity)]
        return sorted(ranked, key=lambda e: -abs(e.elasticity))[:n]


def _entry(group, name, unit, value, derivative, J, per=1.0):
    """An Entry from a value and dJ*/dθ in SI (per: SI units per reported unit)."""
    value, d = float(value), float(derivative)
    elasticity = value * d / J if (J != 0 and value != 0) else float("nan")
    return Entry(group, name, unit, value / per, d * per, elasticity)


def _scaled(grad, value, J, group, name, unit, size):
    """An Entry for a parameter whose change is the scaling of a vector (value: its size
    in the reported unit): the elasticity is grad . value_vector / J*."""
    elasticity = float(np.sum(grad * value)) / J if J != 0 else float("nan")
    derivative = elasticity * J / size if size != 0 else float("nan")
    return Entry(group, name, unit, float(size), derivative, elasticity)


def _weights(params, g, J):
    from jrider.problem.core import TERM_NAMES
    return [_entry("weight", name, "weight unit", params.weights[i], g.weights[i], J)
            for i, name in enumerate(TERM_NAMES)]


def _body(model, g_model, J):
    links, joints = _data.LINK_NAMES, _data.JOINT_NAMES
    out = []
    for i, link in enumerate(links):
        out.append(_entry("mass", link, "kg", model.mass[i], g_model.mass[i], J))
        out.append(_entry("inertia", link, "kg m^2", model.inertia[i], g_model.inertia[i], J))
        for k, axis in enumerate("xy"):
            out.append(_entry("com", f"{link} {axis}", "m", model.com[i, k],
                              g_model.com[i, k], J))
    for j, joint in enumerate(joints):
        place = np.asarray(model.joint_placement[j])
        name = f"{links[JOINT_PARENT[j]]} to joint {joint}"
        out.append(_scaled(np.asarray(g_model.joint_placement[j]), place, J, "length", name,
                           "m", float(np.linalg.norm(place))))
    for k, kind in enumerate(LOAD_KINDS):
        out.append(_entry("load", kind, "N", model.load_magnitude[k], g_model.load_magnitude[k], J))
    return out


def _saddle(saddle, g_saddle, J):
    """The saddle's oscillation ranges (peak to peak over the period), channel by channel."""
    if saddle.kind != "fourier":
        return []
    p, g = saddle.params, g_saddle.params
    t = np.linspace(0.0, float(p["period"]), 721)
    state = saddle.state(t)
    series = [np.asarray(state.position[:, 0]), np.asarray(state.position[:, 1]),
              np.asarray(state.angle) / _DEG]
    out = []
    for c, (name, unit) in enumerate(zip(_CHANNELS, _CHANNEL_UNITS)):
        coef = np.concatenate([np.asarray(p["cos"][c]), np.asarray(p["sin"][c])])
        grad = np.concatenate([np.asarray(g["cos"][c]), np.asarray(g["sin"][c])])
        out.append(_scaled(grad, coef, J, "saddle", f"{name} range", unit, float(np.ptp(series[c]))))
    return out


def _limits(params, g, J):
    joints = _data.JOINT_NAMES
    out = []
    for j, joint in enumerate(joints):
        out.append(_entry("torque limit", joint, "N m", params.torque_limits[j],
                          g.torque_limits[j], J))
        for k, side in enumerate(("min", "max")):
            out.append(_entry("angle limit", f"{joint} {side}", "deg", params.angle_limits[j, k],
                              g.angle_limits[j, k], J, per=_DEG))
    for name, unit, per in (("position_band", "mm", 1e-3), ("rein_band", "mm", 1e-3),
                            ("gaze_band", "deg", _DEG)):
        out.append(_entry("band", name, unit, getattr(params, name), getattr(g, name), J, per=per))
    return out


def sensitivity(problem, solution, *, params=None) -> Sensitivity:
    """The named :class:`Sensitivity` of ``solution`` (unbatched) of ``problem`` at its
    params (or ``params``). NaN derivatives where the solve did not converge."""
    from jrider.solver import degeneracy, objective_gradient
    params = problem.params if params is None else params
    g = objective_gradient(problem, solution, params=params)
    deg = degeneracy(problem, solution, params=params)
    J = float(solution.objective)
    g, p = jax.tree_util.tree_map(np.asarray, (g, params))
    return Sensitivity(
        objective=J, status=solution.status_name,
        degeneracy={k: (int(v) if k == "weakly_active" else bool(v))
                    for k, v in deg._asdict().items()},
        parameters=tuple(_body(p.model, g.model, J) + _saddle(params.saddle, g.saddle, J)
                         + _weights(p, g, J)),
        limits=tuple(_limits(p, g, J)))
