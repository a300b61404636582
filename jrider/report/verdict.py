"""Plain-language verdicts on a solved trajectory.

* :func:`limit_findings`: which limits a trajectory exceeds or touches, by how much and
  when: on the solver's constraint grid (what the solver was asked to hold) and on a
  1 ms grid (what the rider would actually do between the grid points).
* :func:`stop_verdict`: the seed's §7.3 question for the sudden stop: can the rider stay
  on (the position conditions held), and can the rider's joints produce the torques it
  takes (seed Table A.12)?
* :func:`trot_verdict`: the sitting-trot result: optimal, feasible, or not, and why.
* :func:`infeasibility_paragraph`: when no feasible point was found, the least-violation
  point, the conditions that cannot be met together and by how much, and what to change.

Every verdict is a JSON-ready dict with a ``text`` entry (one paragraph) and the facts
behind it.
"""
from __future__ import annotations

import numpy as np

from jrider.physics.model import JOINT_NAMES
from jrider.plotting.trajectory import evaluations
from jrider.problem import conditions as _cd
from jrider.problem.core import BAND_LABELS, DRIFT_LABELS

TOUCH_DEG = 0.5            # an angle "touches" its limit within 0.5 deg
TOUCH_TORQUE = 0.005       # a torque is "at" its limit within 0.5 % of it
EXCEED_DEG = 0.05          # an angle beyond its limit by more than 0.05 deg is "exceeded"
EXCEED_NM = 0.05           # and beyond it above 0.05 N m (a limit the solver holds at a grid
                           # point is met to ~1e-6 N m: not "exceeded")
FEASIBLE_TOL = 1e-6        # solver max_violation (scaled: 1 = 1 cm or 100 % of a limit)
EQ_HELD_ELSEWHERE_M = 2e-3  # 2 mm: "held" at the grid points the boundary leaves free
DRIFT_WARN_M = 0.01        # a drift between grid points above 1 cm is worth a warning
EQ_TOL_M = 1e-5            # a position condition is "missed" on the grid beyond 0.01 mm
#: each drift condition's meaning in words (jrider.problem.conditions; names as in reports)
EQ_PLAIN = {"seat x": "the rider's centre of mass keeping its fore-aft place over marker M4",
            "stirrup x": "the foot keeping its fore-aft place relative to M4 (in the stirrup)",
            "stirrup y": "the foot keeping its height below M4 (constant stirrup length)"}
BAND_PLAIN = {"rein": "the wrist keeping its distance to the bit",
              "gaze": "the head keeping its pitch"}


def _intervals(t, mask):
    """[(start, end)] s of the runs where mask is True."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(float(t[s]), float(t[e])) for s, e in zip(starts, ends)]


def _fmt_intervals(iv):
    parts = [f"at {a:.3f} s" if b - a < 1e-9 else f"{a:.3f}-{b:.3f} s" for a, b in iv[:4]]
    return ", ".join(parts) + (f" and {len(iv) - 4} more" if len(iv) > 4 else "")


def _scan(ev, angle_limits_deg, torque_limits):
    """Exceeded / touched limits of an evaluation (numpy), one entry per joint and side."""
    t = np.asarray(ev.t)
    th = np.rad2deg(np.asarray(ev.theta))
    T = np.asarray(ev.torques)
    out = {k: [] for k in ("torques_exceeding", "torques_at_limit", "angles_exceeding",
                           "angles_at_limit")}
    for j, name in enumerate(JOINT_NAMES):
        for side, sign in (("max", 1.0), ("min", -1.0)):
            tl = torque_limits[j]
            over = sign * T[:, j] - tl
            k = int(np.argmax(over))
            e = dict(joint=name, side=side, bound_Nm=float(sign * tl), value_Nm=float(T[k, j]),
                     amount_Nm=float(over[k]), time_s=float(t[k]))
            if over[k] > EXCEED_NM:
                out["torques_exceeding"].append(dict(e, intervals_s=_intervals(t, over > EXCEED_NM)))
            elif over[k] > -TOUCH_TORQUE * tl:
                out["torques_at_limit"].append(e)
            bound = angle_limits_deg[j, 1] if side == "max" else angle_limits_deg[j, 0]
            over = sign * (th[:, j] - bound)
            k = int(np.argmax(over))
            e = dict(joint=name, side=side, bound_deg=float(bound), value_deg=float(th[k, j]),
                     amount_deg=float(over[k]), time_s=float(t[k]))
            # Beyond 0.05 deg is "exceeded" (reported to 0.1 deg); closer is "at the limit".
            if over[k] > EXCEED_DEG:
                out["angles_exceeding"].append(dict(e, intervals_s=_intervals(t, over > EXCEED_DEG)))
            elif over[k] > -TOUCH_DEG:
                out["angles_at_limit"].append(dict(e, intervals_s=_intervals(t, over > -TOUCH_DEG)))
    return out


def _posture_fixed_times(problem) -> np.ndarray:
    """Grid times at which the boundary conditions fix every joint angle (no parameter
    moves them): the position conditions there cannot be changed by the solver."""
    grid = np.asarray(problem.grid, dtype=np.float64)
    G = problem.spec.design_matrices(grid, orders=(0,))[0].G.reshape(grid.size, -1)
    return grid[np.abs(G).max(axis=1) < 1e-13]


def limit_findings(problem, a) -> dict:
    """Limits that trajectory a exceeds or touches, and the position conditions.

    Returns {"dense": scan, "grid": scan, "equalities": [...]}, where a scan is
    {"torques_exceeding", "torques_at_limit", "angles_exceeding", "angles_at_limit"}: lists
    of {joint, side (max/min), bound, value (worst), amount (> 0 exceeded), time_s,
    intervals_s} with units in the key names (N m, deg). "dense" is a 1 ms grid, "grid" the
    solver's constraint grid. Each equality entry: name, meaning, dense_amount_m /
    dense_time_s (largest drift from the t0 value on the 1 ms grid), grid_amount_m /
    grid_time_s (on the constraint grid, where the solver imposes it) and
    fixed_by_boundary_s ([{time_s, amount_m}]: grid times where it is missed and no
    parameter can change it), grid_amount_elsewhere_m (the worst deviation at the other
    grid times), rate_at_t0_m_s (how fast it changes at t0: where the boundary
    conditions fix the rates, a nonzero rate means it cannot hold at grid points near t0)."""
    evs = evaluations(problem, a)
    lim = np.rad2deg(np.asarray(problem.params.angle_limits))
    tl = np.asarray(problem.params.torque_limits)
    out = {"dense": _scan(evs["dense"], lim, tl), "grid": _scan(evs["grid"], lim, tl),
           "equalities": []}
    d, g = evs["dense"], evs["grid"]
    fixed = _posture_fixed_times(problem)
    cond, p = problem.conditions, problem.params
    q_d = _cd.excursions(cond, p.model, np.asarray(d.base.angle), np.asarray(d.theta), p)
    q_g = _cd.excursions(cond, p.model, np.asarray(g.base.angle), np.asarray(g.theta), p)
    for i, key in enumerate(cond.drifts):
        name, plain = DRIFT_LABELS[key], EQ_PLAIN[key]
        xd = q_d.drift_value[:, i]
        ref = xd[0]                                  # the value at t0 (dense grid starts there)
        dev = np.abs(xd - ref)
        k = int(np.argmax(dev))
        gdev = np.abs(q_g.drift_value[:, i] - ref)
        kg = int(np.argmax(gdev))
        is_fixed = np.array([np.any(np.abs(fixed - tg) < 1e-12) for tg in np.asarray(g.t)], bool)
        stuck = [dict(time_s=float(tg), amount_m=float(dv))
                 for tg, dv, fx in zip(np.asarray(g.t), gdev, is_fixed) if dv > EQ_TOL_M and fx]
        free_dev = float(np.max(gdev[~is_fixed], initial=0.0))
        rate0 = float((xd[1] - xd[0]) / (d.t[1] - d.t[0]))     # m/s at t0 (first-order)
        out["equalities"].append(dict(
            name=name, meaning=plain, rate_at_t0_m_s=rate0,
            dense_amount_m=float(dev[k]), dense_time_s=float(d.t[k]),
            grid_amount_m=float(gdev[kg]), grid_time_s=float(g.t[kg]), fixed_by_boundary_s=stuck,
            grid_amount_elsewhere_m=free_dev))
    widths = np.asarray(_cd.band_widths(cond, p))
    out["bands"] = []
    for i, key in enumerate(cond.bands):
        k = int(np.argmax(q_d.band[:, i]))
        out["bands"].append(dict(name=BAND_LABELS[key], meaning=BAND_PLAIN[key],
                                 half_width=float(widths[i]), dense_amount=float(q_d.band[k, i]),
                                 dense_time_s=float(d.t[k]), unit="m" if key == "rein" else "rad"))
    return out


def _amount(x: float, digits: int, unit: str) -> str:
    """x in ``digits`` decimals, or in two significant digits where those would show a
    nonzero amount as 0 (a band passed by 1e-7 deg is not "passed by 0.00 deg")."""
    fixed = f"{x:.{digits}f}"
    return f"{x:.1e} {unit}" if x != 0 and float(fixed) == 0 else f"{fixed} {unit}"


def _band_sentence(findings) -> str:
    """How far the band conditions (rein, gaze) are passed on the 1 ms grid, or ''."""
    out = []
    for b in findings.get("bands", []):
        amt, w = b["dense_amount"], b["half_width"]
        size = (lambda x: _amount(1e3 * x, 1, "mm")) if b["unit"] == "m" else (
            lambda x: _amount(np.degrees(x), 2, "deg"))
        out.append(f"{b['meaning']} within {size(w)}: " + (
            f"passed by {size(amt)} at {b['dense_time_s']:.3f} s" if amt > 0 else "held"))
    return ("Bands on the 1 ms grid: " + "; ".join(out) + ".") if out else ""


def _torque_phrase(e):
    return (f"T_{e['joint']} by {e['amount_Nm']:.1f} N m (peak {e['value_Nm']:+.1f} N m at "
            f"{e['time_s']:.3f} s against {e['bound_Nm']:+.0f} N m; beyond it "
            f"{_fmt_intervals(e['intervals_s'])})")


def _angle_phrase(e, exceeding: bool):
    if exceeding:
        return (f"θ_{e['joint']} passes its {e['side']} {e['bound_deg']:.0f} deg by "
                f"{e['amount_deg']:.1f} deg at {e['time_s']:.3f} s")
    return (f"θ_{e['joint']} reaches its {e['side']} {e['bound_deg']:.0f} deg "
            f"({_fmt_intervals(e['intervals_s'])})")


def is_feasible(sol) -> bool:
    """Converged, or the constraints (on the solver's grid) hold to FEASIBLE_TOL."""
    return bool(np.asarray(sol.converged)) or float(np.asarray(sol.max_violation)) <= FEASIBLE_TOL


def solver_phrase(sol) -> str:
    return (f"status {sol.status_name} after {int(np.asarray(sol.outer_iterations))} outer / "
            f"{int(np.asarray(sol.inner_iterations))} inner iterations, J* = "
            f"{float(np.asarray(sol.objective)):.6g}, max constraint violation "
            f"{float(np.asarray(sol.max_violation)):.2g}")


def suggestions(problem, findings: dict) -> list:
    """Command-line changes likely to make the problem feasible, most likely first."""
    out = []
    if any(e["fixed_by_boundary_s"] for e in findings["equalities"]):
        out.append("--boundary fixed_start (the Table A.21 posture and rates at t0 only, the "
                   "final posture free)")
    if not _sparse_grid(problem) and any(
            e["grid_amount_m"] > EQ_TOL_M and abs(e["rate_at_t0_m_s"]) > 1e-3
            for e in findings["equalities"]):
        out.append("--grid knots (the position conditions at the knots only, as the thesis)")
    n = int(problem.spec.n_pieces)
    out.append(f"--pieces {8 if n < 8 else 2 * n} ({'50 parameters: ' if n < 8 else ''}more "
               "freedom between the knots)")
    if problem.torque_constraints and findings["grid"]["torques_exceeding"]:
        out.append("--no-loads, to see whether the stirrup, knee and rein forces are what "
                   "puts the torque limits out of reach")
    return out


def _missed_on_grid(problem, findings) -> list:
    missed = []
    for e in findings["equalities"]:
        if e["grid_amount_m"] > EQ_TOL_M:
            s = (f"{e['meaning']} (off by {1e3 * e['grid_amount_m']:.2g} mm at "
                 f"{e['grid_time_s']:.3f} s")
            if e["fixed_by_boundary_s"]:
                ts = ", ".join(f"by {1e3 * x['amount_m']:.2g} mm at {x['time_s']:.3f} s"
                               for x in e["fixed_by_boundary_s"])
                s += (f"; {ts} it cannot be met by any trajectory: the boundary conditions "
                      f"fix the posture there while the saddle is not as at t0")
            missed.append(s + ")")
    g = findings["grid"]
    if problem.torque_constraints:
        missed += [_torque_phrase(e) for e in g["torques_exceeding"]]
    missed += [_angle_phrase(e, True) for e in g["angles_exceeding"]]
    return missed


def infeasibility_paragraph(problem, sol, findings: dict, *, command: str = "jrider") -> str:
    """One paragraph for a solve that found no feasible point (or stopped before one)."""
    status = sol.status_name
    if status == "INFEASIBLE":
        lead = f"{command} found no trajectory that meets every condition together"
    else:
        lead = f"{command} stopped ({status}) before meeting every condition"
    parts = [f"{lead}; the result is the least-violation trajectory it reached ({solver_phrase(sol)})."]
    missed = _missed_on_grid(problem, findings)
    if missed:
        parts.append("On the constraint grid it still misses " + "; ".join(missed) + ".")
    moving = [e for e in findings["equalities"] if e["grid_amount_m"] > EQ_TOL_M
              and abs(e["rate_at_t0_m_s"]) > 1e-3]
    if moving and not _sparse_grid(problem):
        parts.append("At t0 the fixed boundary rates (Table A.21: 0.5 rad/s at every joint) "
                     "already move " + " and ".join(
                         f"{e['name']} at {1e3 * abs(e['rate_at_t0_m_s']):.0f} mm/s" for e in moving)
                     + ", so on a grid this dense the conditions cannot hold just after t0.")
    g = findings["grid"]
    held = [f"θ_{e['joint']} {e['side']}" for e in g["angles_at_limit"]]
    if problem.torque_constraints:
        held += [f"T_{e['joint']} {e['side']}" for e in g["torques_at_limit"]]
    if held:
        parts.append("These limits are at their bounds, in the way of the missed conditions: "
                     + ", ".join(held) + ".")
    parts.append(f"The trajectory has {problem.n_params} parameters ({int(problem.spec.n_pieces)} "
                 f"pieces of degree {int(problem.spec.degree)}, continuity "
                 f"{int(problem.spec.continuity)}, boundary {_boundary_name(problem)}).")
    tips = suggestions(problem, findings)
    if status == "MAX_ITERATIONS":
        tips.insert(0, "a larger --max-outer (the solver ran out of iterations)")
    parts.append("To make it feasible, try " + "; or ".join(tips) + ".")
    return " ".join(parts)


def _boundary_name(problem) -> str:
    b = problem.spec.boundary
    b = b[0] if isinstance(b, (tuple, list)) and len(set(map(repr, b))) == 1 else b
    return getattr(b, "kind", str(b)) + (f" at {b.at}" if getattr(b, "at", "both") != "both" else "")


def _sparse_grid(problem) -> bool:
    """True when the constraint grid is coarser than the 30 fps frames (e.g. the knots)."""
    return np.asarray(problem.grid).size < (problem.tf - problem.t0) * 30.0 + 1 - 1e-9


def _between_grid_sentences(problem, findings) -> str:
    d = findings["dense"]
    s = []
    tq = d["torques_exceeding"] if problem.torque_constraints else []
    if tq:
        s.append("Between the grid points the torques pass their limits: "
                 + "; ".join(_torque_phrase(e) for e in tq) + ".")
    if d["angles_exceeding"]:
        s.append("Between the grid points " + "; ".join(_angle_phrase(e, True)
                                                         for e in d["angles_exceeding"]) + ".")
    if (tq or d["angles_exceeding"]) and _sparse_grid(problem):
        s.append("(--grid frames or quadrature imposes the limits more densely.)")
    if d["angles_at_limit"]:
        s.append("Angles at their limits: " + "; ".join(_angle_phrase(e, False)
                                                        for e in d["angles_at_limit"]) + ".")
    if problem.torque_constraints and d["torques_at_limit"]:
        s.append("Torques at their limits: " + ", ".join(
            f"T_{e['joint']} {e['side']} ({e['bound_Nm']:+.0f} N m at {e['time_s']:.3f} s)"
            for e in d["torques_at_limit"]) + ".")
    eqs = findings["equalities"]
    if eqs:
        s.append("Between the grid points the position conditions drift by at most "
                 + " and ".join(f"{1e3 * e['dense_amount_m']:.1f} mm ({e['name']})" for e in eqs) + ".")
    bands = _band_sentence(findings)
    if bands:
        s.append(bands)
    return " ".join(s)


def trot_verdict(problem, sol, findings: dict) -> dict:
    """Verdict of a sitting-trot solve: {"feasible", "optimal", "text", **findings}."""
    feasible, optimal = is_feasible(sol), bool(np.asarray(sol.converged))
    if optimal:
        text = f"Converged to a local optimum ({solver_phrase(sol)})."
    elif feasible:
        k = sol.kkt
        text = (f"Feasible but not certified optimal ({solver_phrase(sol)}; stationarity "
                f"{float(np.asarray(k.stationarity)):.2g}): every limit and position condition "
                f"holds on the grid, and a larger --max-outer may still lower J.")
    else:
        return dict(feasible=False, optimal=False,
                    text=infeasibility_paragraph(problem, sol, findings, command="jrider trot"),
                    **findings)
    text += (" Every joint torque stays within its limit (Table A.12) on the 1 ms grid."
             if not findings["dense"]["torques_exceeding"] else "")
    text += " " + _between_grid_sentences(problem, findings)
    return dict(feasible=feasible, optimal=optimal, text=text, **findings)


def stop_verdict(problem, sol, findings: dict) -> dict:
    """The sudden-stop verdict (seed §7.3): can the rider stay on?

    position_held: the solver found a feasible point (the rider's centre of mass kept its
    fore-aft place over M4 and the stirrup length was kept, on the constraint grid);
    torques_within_limits: every joint torque on the 1 ms grid is within Table A.12 (the
    stop leaves the torques out of the optimisation, as the seed does, and checks them
    afterwards); stays_on: both. position_held_except_boundary: not feasible only because
    the boundary conditions make a condition impossible at some grid times (it holds at
    the others)."""
    held = is_feasible(sol)
    tq = sorted(findings["dense"]["torques_exceeding"], key=lambda e: -e["amount_Nm"])
    eqs = findings["equalities"]
    # Missed only where the boundary conditions make it impossible (e.g. the thesis' fixed
    # final posture on a saddle that ends pitched differently): held everywhere else.
    held_elsewhere = (not held and any(e["fixed_by_boundary_s"] for e in eqs)
                      and all(e["grid_amount_elsewhere_m"] <= EQ_HELD_ELSEWHERE_M for e in eqs))
    stays_on = held and not tq
    if stays_on:
        head = "Verdict: the rider can stay on."
    elif held or held_elsewhere:
        head = ("Verdict: the rider cannot stay on: the position can be kept, but only with "
                "joint torques beyond the rider's strength.")
    else:
        head = "Verdict: the rider cannot stay on: the position cannot be kept."
    parts = [head]
    if held:
        parts.append(f"The solver kept the centre of mass and the stirrup length on its grid "
                     f"({solver_phrase(sol)}); between the grid points they drift by at most "
                     + " and ".join(f"{1e3 * e['dense_amount_m']:.1f} mm" for e in eqs) + ".")
        if max((e["dense_amount_m"] for e in eqs), default=0.0) > DRIFT_WARN_M:
            parts.append("That drift is large: the position is held at the grid points only, "
                         "so read the verdict with care (more --pieces or a denser --grid "
                         "constrain the motion between them).")
    elif held_elsewhere:
        where = "; ".join(
            f"{e['name']} by {1e3 * x['amount_m']:.2g} mm at {x['time_s']:.3f} s"
            for e in eqs for x in e["fixed_by_boundary_s"])
        within = " and ".join(f"{1e3 * e['grid_amount_elsewhere_m']:.2g} mm" for e in eqs)
        parts.append(f"The solver kept the centre of mass and the stirrup length (to within "
                     f"{within}) at every grid point but where the boundary conditions make "
                     f"it impossible ({where}: the posture is fixed there while the saddle is "
                     f"not as at t0; {solver_phrase(sol)}). --boundary fixed_start frees the "
                     f"final posture.")
    else:
        parts.append(infeasibility_paragraph(problem, sol, findings, command="jrider stop"))
    if tq:
        parts.append("Joint torques beyond their limits: "
                     + "; ".join(_torque_phrase(e) for e in tq) + ".")
    else:
        parts.append("Every joint torque it takes is within the rider's limits (Table A.12).")
    d = findings["dense"]
    angle_bits = ([_angle_phrase(e, True) for e in d["angles_exceeding"]]
                  + [_angle_phrase(e, False) for e in d["angles_at_limit"]])
    parts.append("Joint angles at or past their limits: " + "; ".join(angle_bits) + "."
                 if angle_bits else "No joint angle comes within 0.5 deg of its limits.")
    bands = _band_sentence(findings)
    if bands:
        parts.append(bands)
    if d["angles_exceeding"]:
        parts.append("(Angles pass their limits only between the grid points"
                     + ("; --grid frames imposes them every 1/30 s.)" if _sparse_grid(problem) else ".)"))
    return dict(stays_on=stays_on, position_held=held, position_held_except_boundary=held_elsewhere,
                torques_within_limits=not tq,
                joints_exceeding=sorted({e["joint"] for e in tq}, key=JOINT_NAMES.index),
                text=" ".join(parts), **findings)
