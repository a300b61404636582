"""Machine-readable results of a solve: the ``summary.json`` dictionary and ``trajectory.csv``.

summary.json (all SI units unless the key says otherwise; angles in degrees where the key
ends in ``_deg``)::

    case, created_utc, command, jrider_version, jax_version, device
    options        what the command line asked for (pieces, degree, weights, grid, ...)
    problem        name, n_params, n_pieces, degree, continuity, n_grid_points,
                   angle_bounds, hull_subdivisions, t0_s,
                   tf_s, torque_constraints, weights (12), weight_names, smoothing, posture_deg (10),
                   loads_N (3), saddle (its kind)
    solver         status, converged, objective, max_violation, kkt {stationarity,
                   feasibility, complementarity}, outer_iterations, inner_iterations,
                   n_active_angle_rows, n_active_torque_rows
    J              J* = J(a*) in the weights' units x (N m)^2 s
    cost_terms     {T_A ... T_CS1, M_horse, F_horse: weighted integral; smoothing: the
                   smoothing term, where the problem has one}, summing to J
    params         a* (n_params,)
    limits         worst value of every limit on a 1 ms grid: angles [{name, amount_deg,
                   time_s, value_deg, bound_deg}] x 20, torques [{name, amount_Nm, time_s,
                   value_Nm, bound_Nm}] x 20, equalities [{name, amount_m, time_s,
                   value_m, reference_m}] x 2; max_angle_violation_deg,
                   max_torque_violation_Nm, max_equality_violation_m (amount > 0: violated)
    timings        build_s, first_solve_s (compile + solve), compile_s, solve_s,
                   warm_solve_s (null unless measured), figures_s, animation_s, total_s
    verdict        {text, ...} see :mod:`jrider.report.verdict`
    files          names of the files written next to summary.json

The command line adds ``trajectory_rows`` (the rows of trajectory.csv). docs/cli.md
describes every key.
"""
from __future__ import annotations

import csv
import datetime
import json
import math
from typing import Optional

import jax
import numpy as np

from jrider.physics.model import JOINT_NAMES
from jrider.problem.core import TERM_NAMES

SUMMARY_KEYS = ("case", "created_utc", "command", "jrider_version", "jax_version", "device",
                "options", "problem", "solver", "J", "cost_terms", "params", "limits",
                "timings", "verdict", "files")
FPS = 30.0


def _f(x) -> Optional[float]:
    """A JSON-safe float (NaN/inf become None: JSON has no such numbers)."""
    v = float(np.asarray(x))
    return v if math.isfinite(v) else None


def dense_report(problem, a) -> dict:
    """The same dictionary as ``problem.report(a)`` (worst violation of every limit on the
    1 ms grid), computed from the evaluation the figures share, so that a run compiles
    the trajectory evaluation once."""
    from jrider.plotting.trajectory import dense_evaluation
    from jrider.problem.core import limit_violations
    return limit_violations(dense_evaluation(problem, a), problem.params, problem.conditions)


def cost_terms(problem, sol) -> np.ndarray:
    """The 12 terms of J less its smoothing term at sol.params, (12,) (see
    :func:`cost_split`)."""
    return cost_split(problem, sol)[0]


def cost_split(problem, sol):
    """(the 12 terms of J less its smoothing term (12,), the smoothing term) at
    sol.params, from sol.residual (13 rows of weighted residuals a Gauss point: 10
    torques, the moment, the force's x and y; then the smoothing rows) without another
    compilation; from problem.cost_terms and problem.smoothing_term where the residual
    has another layout."""
    r = np.asarray(sol.residual)
    nq = problem.layout.n_quadrature
    if r.size == problem.layout.n_residual:
        r2 = np.sum(r[:13 * nq].reshape(13, -1) ** 2, axis=1)
        terms = np.concatenate([r2[:11], [r2[11] + r2[12]]])
        smooth = float(np.sum(r[13 * nq:] ** 2))
        if np.isclose(terms.sum() + smooth, float(np.asarray(sol.objective)), rtol=1e-8, atol=0.0):
            return terms, smooth
    a = np.asarray(sol.params)
    return (np.asarray(jax.device_get(problem.cost_terms(a))),
            float(problem.smoothing_term(a)) if problem.smoothing else 0.0)


def limits_summary(report: dict) -> dict:
    """problem.report(a) as JSON-ready lists, angles in degrees."""
    deg = math.degrees
    return {
        "angles": [dict(name=v.name, amount_deg=deg(v.amount), time_s=v.time,
                        value_deg=deg(v.value), bound_deg=deg(v.bound)) for v in report["angles"]],
        "torques": [dict(name=v.name, amount_Nm=v.amount, time_s=v.time, value_Nm=v.value,
                         bound_Nm=v.bound) for v in report["torques"]],
        "equalities": [dict(name=v.name, amount_m=v.amount, time_s=v.time, value_m=v.value,
                            reference_m=v.bound) for v in report["equalities"]],
        "max_angle_violation_deg": deg(report["max_angle_violation_rad"]),
        "max_torque_violation_Nm": report["max_torque_violation_Nm"],
        "max_equality_violation_m": report["max_equality_violation_m"],
        "bands": [dict(name=v.name, amount=v.amount, time_s=v.time, value=v.value, half_width=v.bound)
                  for v in report.get("bands", [])],
    }


def problem_summary(problem) -> dict:
    """The structure and main parameters of a Problem."""
    p = problem.params
    spec = problem.spec
    return {
        "name": problem.name, "n_params": int(problem.n_params), "n_pieces": int(spec.n_pieces),
        "degree": int(spec.degree), "continuity": int(spec.continuity),
        "n_grid_points": int(np.asarray(problem.grid).size),
        "n_equality": int(problem.n_equality),
        "overdetermined": problem.overdetermined() is not None,
        "formulation": problem.formulation, "limits": problem.limits,
        "boundary": [b.kind for b in spec.boundary],
        "conditions": condition_summary(problem),
        "path_times_s": [float(t) for t in problem.path_times],
        "position_band_m": float(np.asarray(p.position_band)),
        "angle_bounds": problem.angle_bounds.mode,
        "hull_subdivisions": int(problem.angle_bounds.subdivisions), "t0_s": float(problem.t0),
        "tf_s": float(problem.tf), "torque_constraints": bool(problem.torque_constraints),
        "weights": [float(w) for w in np.asarray(p.weights)], "weight_names": list(TERM_NAMES),
        "smoothing": float(np.asarray(p.smoothing)),
        "posture_deg": [math.degrees(float(v)) for v in np.asarray(p.posture)],
        "loads_N": [float(v) for v in np.asarray(p.model.load_magnitude)],
        "saddle": getattr(p.saddle, "kind", type(p.saddle).__name__),
    }


def condition_summary(problem) -> dict:
    """Every riding condition: whether (and how) it is imposed, with its numbers and
    source (jrider.problem.conditions)."""
    c, p = problem.conditions, problem.params
    f = lambda x: float(np.asarray(x))
    return {
        "seat": {"imposed": bool(c.seat), "source": "seed eq. 6.17",
                 "what": "rider CoM x - M4 x kept at its t0 value"},
        "stirrup": {"imposed": c.stirrup != "off", "form": c.stirrup, "source": "seed eq. 6.18",
                    "what": "foot CoM - M4 kept at its t0 value (vector: x and y; vertical: y)"},
        "rein": {"imposed": bool(c.rein), "bit_m": [f(v) for v in np.asarray(p.rein_bit)],
                 "length_m": f(p.rein_length), "band_m": f(p.rein_band),
                 "source": "Terada, Clayton & Kato 2006: 15 +- 3 mm range in sitting trot",
                 "what": "|wrist - bit| within rein_length +- band; bit fixed in the saddle frame"},
        "gaze": {"imposed": bool(c.gaze), "pitch_deg": math.degrees(f(p.gaze_pitch)),
                 "band_deg": math.degrees(f(p.gaze_band)),
                 "source": "Pozzo, Berthoz & Lefort 1990: head pitch within about 20 deg peak to peak",
                 "what": "head pitch in the world within gaze_pitch +- band"},
        "position_band_m": f(p.position_band),
    }


def solver_summary(sol) -> dict:
    """Status, optimality and iteration counts of a (single) Solution."""
    return {
        "status": sol.status_name, "converged": bool(np.asarray(sol.converged)),
        "objective": _f(sol.objective), "max_violation": _f(sol.max_violation),
        "kkt": {k: _f(v) for k, v in sol.kkt._asdict().items()},
        "outer_iterations": int(np.asarray(sol.outer_iterations)),
        "inner_iterations": int(np.asarray(sol.inner_iterations)),
        "n_active_angle_rows": int(np.sum(np.asarray(sol.active_linear))),
        "n_active_torque_rows": int(np.sum(np.asarray(sol.active_ineq))),
    }


def build_summary(problem, sol, *, case: str, report: dict, options: dict, timings: dict,
                  verdict: dict, command: str = "", files=()) -> dict:
    """The summary.json dictionary (keys: :data:`SUMMARY_KEYS`, module docstring)."""
    import jrider
    a = np.asarray(sol.params)
    terms, smoothing = cost_split(problem, sol)
    smooth = {"smoothing": _f(smoothing)} if problem.smoothing else {}
    dev = jax.devices()[0]
    return {
        "case": case,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": command, "jrider_version": jrider.__version__, "jax_version": jax.__version__,
        "device": f"{dev.platform}:{dev.device_kind}",
        "options": options, "problem": problem_summary(problem), "solver": solver_summary(sol),
        "J": _f(terms.sum() + smooth.get("smoothing", 0.0)),
        "cost_terms": {**{n: _f(v) for n, v in zip(TERM_NAMES, terms)}, **smooth},
        "params": [_f(v) for v in a], "limits": limits_summary(report),
        "timings": {k: (None if v is None else float(v)) for k, v in timings.items()},
        "verdict": verdict, "files": list(files),
    }


def json_safe(obj):
    """obj with every NaN or infinite float (a torque excess of -inf where a problem has
    no torque limits) replaced by None, numpy scalars and arrays made plain: JSON has no
    such numbers."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path, summary: dict) -> None:
    """Write a summary dictionary as indented JSON, NaN and infinite numbers as null."""
    with open(path, "w") as fh:
        json.dump(json_safe(summary), fh, indent=2, allow_nan=False)
        fh.write("\n")


def trajectory_columns() -> list:
    """Column names of trajectory.csv (units in the names)."""
    cols = ["time_s"]
    cols += [f"theta_{j}_deg" for j in JOINT_NAMES]
    cols += [f"theta_dot_{j}_deg_s" for j in JOINT_NAMES]
    cols += [f"theta_ddot_{j}_deg_s2" for j in JOINT_NAMES]
    cols += [f"T_{j}_Nm" for j in JOINT_NAMES]
    cols += ["F_horse_x_N", "F_horse_y_N", "M_horse_Nm",
             "rider_com_x_m", "rider_com_y_m", "foot_com_x_m", "foot_com_y_m",
             "M4_x_m", "M4_y_m", "saddle_angle_deg"]
    return cols


def frame_times(problem, fps: float = FPS) -> np.ndarray:
    """Video frames t0 + k / fps <= tf (37 for 1.2 s at 30 fps)."""
    n = int(math.floor((problem.tf - problem.t0) * fps + 1e-9))
    return problem.t0 + np.arange(n + 1) / fps


def trajectory_table(problem, a, fps: float = FPS) -> np.ndarray:
    """(n_frames, 51) array of :func:`trajectory_columns` at the video frames.

    World frame (x forward, y down); rider_com / foot_com relative to M4."""
    if fps == FPS:      # shared with the figures: no second compilation
        from jrider.plotting.trajectory import frame_evaluation
        ev = frame_evaluation(problem, a)
    else:
        ev = jax.device_get(problem.evaluate(a, frame_times(problem, fps)))
    deg = np.rad2deg
    return np.column_stack([
        ev.t, deg(ev.theta), deg(ev.theta_dot), deg(ev.theta_ddot), ev.torques,
        ev.horse_force, ev.horse_moment, ev.rider_com, ev.foot_com,
        ev.base.position, deg(ev.base.angle),
    ])


def write_trajectory_csv(path, problem, a, fps: float = FPS) -> int:
    """Write trajectory.csv (header + one row per frame); returns the number of rows."""
    table = trajectory_table(problem, a, fps)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(trajectory_columns())
        for row in table:
            w.writerow([f"{v:.9g}" for v in row])
    return table.shape[0]
