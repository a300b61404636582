"""``jrider trot`` and ``jrider stop``: one case study solved and written to a results
folder (summary.json, trajectory.csv, figures, animation; docs/cli.md)."""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import tempfile
import time
import warnings
from typing import Optional

from jrider.cli.common import (
    COARSE_FROM,
    COARSE_PIECES,
    COMPILE_TIME,
    START_KINDS,
    Progress,
    UsageError,
    check_device,
    listen_compile_time,
    numbers,
    resolve_start,
    tolerances_record,
    use_cache,
    use_cpu_devices,
)
from jrider.physics.data import JOINT_NAMES
from jrider.problem.conditions import STIRRUP, Conditions
from jrider.problem.core import ANGLE_BOUNDS, FORMULATIONS, GRIDS, LIMITS, TERM_NAMES, AngleBounds
from jrider.problem.core import DEFAULT_BOUNDARY as _PROBLEM_BOUNDARY

CASES = {"trot": "sitting_trot", "stop": "sudden_stop"}
SADDLES = ("trot", "walk", "canter", "stop")
BOUNDARIES = ("fixed_periodic", "fixed_start", "periodic", "free")
#: --pieces by default, by case, --limits and --formulation (measured, docs/problem.md):
#: the riding trot at every instant 4 pieces (40 parameters; its refinement has no
#: feasible point at 6 pieces, nor at 5 without the smoothing term); the
#: thesis trot at every instant 6 (60 parameters), on the grid 8 (50 with fixed_periodic).
DEFAULT_PIECES = {("trot", "every_instant", "riding"): 4, ("trot", "every_instant", "thesis"): 6,
                  ("trot", "grid", "riding"): 8, ("trot", "grid", "thesis"): 8,
                  **{("stop", lim, f): 4 for lim in LIMITS for f in FORMULATIONS}}
BOUNDARIES = BOUNDARIES + ("fixed",)
N_WEIGHTS, N_JOINTS = len(TERM_NAMES), len(JOINT_NAMES)

# --------------------------------------------------------------------------- parser
EPILOG = """\
examples:
  jrider trot                          # riding: 4 pieces (40 parameters), limits at every instant -> results/trot/
  jrider trot --formulation thesis     # the seed's cost and conditions, 6 pieces, at every instant
  jrider trot --formulation thesis --limits grid --pieces 4 --out thesis   # the thesis' 10-parameter problem
  jrider stop                          # the sudden stop, riding formulation: its verdict
  jrider trot --markers saddle.csv     # your own saddle marker recording (M1..M4)
  jrider trot --weights w.json --posture-deg 51,69,-110,0,0,70,-35,0,0,0

exit status: 0 feasible result written (stop: whatever the verdict), 1 no feasible point
(least-violation result written), 2 bad input (nothing written).
"""


def add_arguments(p: argparse.ArgumentParser, case: str):
    """The options of ``jrider trot`` / ``jrider stop`` (case "trot" or "stop")."""
    _trajectory_arguments(p.add_argument_group("trajectory parameterisation"), case)
    _data_arguments(p.add_argument_group("problem data"), case)
    _condition_arguments(p.add_argument_group("riding conditions"))
    _solver_arguments(p.add_argument_group("solver"))
    _output_arguments(p.add_argument_group("output"), case)


def _trajectory_arguments(g, case: str):
    g.add_argument("--pieces", type=int, default=None, metavar="N",
                   help=("polynomial pieces per joint angle (default "
                         f"{DEFAULT_PIECES[case, 'every_instant', 'riding']} with --limits every_instant "
                         f"(--formulation thesis: {DEFAULT_PIECES[case, 'every_instant', 'thesis']}), "
                         f"{DEFAULT_PIECES[case, 'grid', 'riding']} with --limits grid"
                         + ("; the thesis uses 4, which with fixed_periodic leaves 10 "
                            "parameters and may have no feasible point with this model's data)"
                            if case == "trot" else ", as the thesis)")))
    g.add_argument("--degree", type=int, default=3, help="polynomial degree (default 3)")
    g.add_argument("--continuity", type=int, default=2,
                   help="derivatives continuous at the knots (default 2)")
    name = CASES[case]
    g.add_argument("--boundary", choices=BOUNDARIES, default=None,
                   help=("boundary conditions: fixed_periodic = posture, rate and "
                         "acceleration of Table A.21 at t0 and tf (the thesis); fixed_start = "
                         "the same at t0 only, final state free; fixed = the posture at t0 "
                         "and tf, rates free; periodic = equal at t0 and tf, values free; "
                         "free = none (default: "
                         f"{_PROBLEM_BOUNDARY[name, 'every_instant']} with --limits "
                         f"every_instant, {_PROBLEM_BOUNDARY[name, 'grid']} with --limits grid"
                         + ("" if case == "trot" else
                            "; the thesis' fixed_periodic: the stop saddle ends level but "
                            "starts pitched 1.5 deg, so at tf the fixed posture puts the "
                            "centre of mass 5 mm off")
                         + ")"))
    g.add_argument("--formulation", choices=tuple(FORMULATIONS), default="riding",
                   help="riding (default: normalised weights, the seat, the stirrup in x and "
                        "y, rein contact and gaze, and the smoothing term) or thesis (unit "
                        "weights, the seat and the stirrup along y, no smoothing; with "
                        "--limits grid the seed's problem); sets the defaults of --weights, "
                        "--smoothing and the riding conditions")
    g.add_argument("--limits", choices=LIMITS, default="every_instant",
                   help="where the limits hold: every_instant (default: the angle limits "
                        "through the Bernstein hull, the torque limits and position "
                        "conditions refined on a 1 ms check until they hold within the "
                        "tolerances, jrider.refine) or grid (on the --grid times only: with "
                        "--grid knots and --boundary fixed_periodic, the thesis)")
    g.add_argument("--grid", choices=GRIDS, default="knots",
                   help="where limits and position conditions are imposed: knots (the thesis), "
                        "frames (every 1/30 s) or quadrature (every Gauss point); the report "
                        "always checks a 1 ms grid (default knots)")
    g.add_argument("--angle-bounds", choices=ANGLE_BOUNDS, default=None,
                   help="where the joint-angle limits hold: grid (at the --grid times) or "
                        "hull (at every instant, through the Bernstein coefficients of the "
                        "pieces: a sufficient condition); default: hull with --limits "
                        "every_instant, grid with --limits grid")
    g.add_argument("--hull-subdivisions", type=int, default=1, metavar="N",
                   help="with --angle-bounds hull: parts per piece, each bounded on its own "
                        "(more parts, a tighter bound and more constraints; default 1)")


def _data_arguments(g, case: str):
    g.add_argument("--weights", default=None, metavar="W",
                   help="12 cost weights in the order T_A,T_B,T_C,T_L5,T_T12,T_D,T_E,T_F,T_T1,"
                        "T_CS1,M_horse,F_horse: comma-separated numbers, a file (.txt/.csv: 12 "
                        "numbers; .json: a list of 12 or {name: value}), 'unit' (all 1: the "
                        "thesis' formula literally; the default of --formulation thesis) or "
                        "'normalised' (each torque / its limit^2, the horse force and moment / "
                        "the rider's weight^2; the default of --formulation riding)")
    g.add_argument("--smoothing", type=float, default=None, metavar="S",
                   help="weight of the cost's smoothing term, S sum_j int theta''_j^2 dt, in "
                        "s^4/rad^2 (default: 1e-4 with --formulation riding, 0 (no term) "
                        "with thesis)")
    g.add_argument("--posture-deg", default=None, metavar="DEG",
                   help="boundary posture: 10 comma-separated joint angles in degrees, order "
                        "A,B,C,L5,T12,D,E,F,T1,CS1 (default Table A.21: 51,69,-110,0,0,70,-35,0,0,0)")
    g.add_argument("--saddle", choices=SADDLES, default="trot" if case == "trot" else "stop",
                   help="built-in saddle motion (default %(default)s)")
    g.add_argument("--markers", default=None, metavar="FILE",
                   help="saddle markers M1..M4 from a .csv or .c3d file instead of --saddle "
                        "(fitted as seed §5.2.1; the window is the recording, or one period "
                        "with --periodic)")
    g.add_argument("--periodic", action="store_true",
                   help="with --markers: the recording is one period of a steady gait")
    g.add_argument("--no-loads", action="store_true",
                   help="switch off the stirrup (260 N), knee friction and rein forces")


def _condition_arguments(g):
    g.add_argument("--stirrup", choices=STIRRUP, default=None,
                   help="the foot's CoM relative to M4: vector (x and y, seed eq. 6.18 as "
                        "written; riding), vertical (y only, as its text says; thesis) or off")
    for name, what in (("rein", "the wrist keeps its distance to the bit within the rein band"),
                       ("gaze", "the head's pitch in the world stays within the gaze band")):
        g.add_argument(f"--{name}", dest=name, action="store_true", default=None,
                       help=f"{what} (riding: on; thesis: off)")
        g.add_argument(f"--no-{name}", dest=name, action="store_false", help=f"no {name} condition")
    g.add_argument("--rein-band-mm", type=float, default=7.5, metavar="MM",
                   help="half-width of the rein band (default 7.5: the 15 mm range of riders "
                        "in sitting trot, Terada et al. 2006)")
    g.add_argument("--gaze-band-deg", type=float, default=10.0, metavar="DEG",
                   help="half-width of the gaze band (default 10)")
    g.add_argument("--bit-m", default=None, metavar="X,Y",
                   help="the bit in the saddle frame relative to M4, m (default 0.55 m ahead "
                        "of the wrist in the boundary posture)")


def _solver_arguments(g):
    g.add_argument("--angle-tol-deg", type=float, default=0.01, metavar="DEG",
                   help="with --limits every_instant: how far the 1 ms check lets an angle "
                        "pass its limit (default 0.01)")
    g.add_argument("--torque-tol", type=float, default=0.1, metavar="NM",
                   help="... a torque pass its limit, N m (default 0.1)")
    g.add_argument("--position-tol-mm", type=float, default=0.5, metavar="MM",
                   help="... a position condition drift from its t0 value, mm (default 0.5)")
    g.add_argument("--max-rounds", type=int, default=8, metavar="N",
                   help="with --limits every_instant: solves of the refinement at most "
                        "(default 8)")
    g.add_argument("--max-outer", type=int, default=None, metavar="N",
                   help="outer (augmented-Lagrangian) iterations (default: the solver's, 40)")
    g.add_argument("--starts", type=int, default=1, metavar="N",
                   help="solve from N starting points at once and keep the best (needs "
                        "jrider.multistart)")
    g.add_argument("--start", choices=START_KINDS, default="auto",
                   help="where the solve starts: zero (a = 0, the boundary posture held), "
                        f"coarse (the {COARSE_PIECES}-piece problem's solution, projected: "
                        "jrider.coarse_start), or auto (default: coarse for the trot from "
                        f"{COARSE_FROM} pieces, where it measured lower optima in fewer "
                        "iterations, else zero). With --starts N, coarse makes it one of "
                        "the N starts")
    g.add_argument("--seed", type=int, default=0, help="random seed of --starts (default 0)")
    g.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                   help="with --starts: split the CPU into N JAX devices (default: one per "
                        "core); the CPU default schedule, one worker (process or thread) per "
                        "core, solves one start per core whatever N is")
    dev = g.add_mutually_exclusive_group()
    dev.add_argument("--gpu", action="store_true", help="run on the GPU (error if none)")
    dev.add_argument("--cpu", action="store_true", help="run on the CPU (default: JAX's choice)")
    g.add_argument("--no-cache", action="store_true",
                   help="do not keep compiled programs on disk (default: kept in "
                        "$JRIDER_CACHE_DIR, else ~/.cache/jrider/xla, so a second run with "
                        "the same sizes skips most of the compile)")
    g.add_argument("--warm-resolve", action="store_true",
                   help="solve a second time to measure the warm (compiled) solve time")


def _output_arguments(g, case: str):
    g.add_argument("--out", default=None, metavar="DIR",
                   help=f"results folder (default results/{case}/); refused if it exists")
    g.add_argument("--force", action="store_true", help="replace an existing results folder")
    g.add_argument("--no-animation", action="store_true", help="skip the animation")
    g.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    g.add_argument("--fps", type=float, default=30.0,
                   help="frame rate of trajectory.csv and the animation (default 30)")
    g.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    g.add_argument("--sensitivities", action="store_true",
                   help="write sensitivities.json and sensitivities.png: dJ*/dθ and "
                        "elasticities of the body, loads, saddle and weights, and the limits' "
                        "shadow prices (docs/sensitivity.md)")


# --------------------------------------------------------------------------- validation
def parse_weights(value: str):
    """--weights -> 'unit' | 'normalised' | list of 12 floats >= 0 (UsageError if bad)."""
    v = value.strip()
    if v in ("unit", "normalised", "normalized"):
        return "normalised" if v.startswith("normali") else "unit"
    is_file = os.path.exists(v) or v.lower().endswith((".txt", ".json", ".csv"))
    if is_file:
        try:
            with open(v) as fh:
                text = fh.read()
        except OSError as e:
            raise UsageError(f"cannot read weights file {v}: {e.strerror or e}") from None
        if v.lower().endswith(".json"):
            try:
                obj = json.loads(text)
            except json.JSONDecodeError as e:
                raise UsageError(f"weights file {v} is not valid JSON: {e.msg} (line {e.lineno})") from None
            if isinstance(obj, dict) and "weights" in obj:
                obj = obj["weights"]
            if isinstance(obj, dict):
                missing = [n for n in TERM_NAMES if n not in obj]
                extra = [k for k in obj if k not in TERM_NAMES]
                if missing or extra:
                    raise UsageError(f"weights file {v}: keys must be {', '.join(TERM_NAMES)}"
                                     + (f"; missing {', '.join(missing)}" if missing else "")
                                     + (f"; unknown {', '.join(extra)}" if extra else ""))
                obj = [obj[n] for n in TERM_NAMES]
            if not isinstance(obj, list) or not all(isinstance(x, (int, float)) and
                                                    not isinstance(x, bool) for x in obj):
                raise UsageError(f"weights file {v}: expected a list of {N_WEIGHTS} numbers")
            vals = [float(x) for x in obj]
        else:
            vals = numbers(text, f"weights file {v}")
        where = f"weights file {v}"
    else:
        vals = numbers(v, "--weights")
        where = "--weights"
    if len(vals) != N_WEIGHTS:
        raise UsageError(f"{where} has {len(vals)} numbers, expected {N_WEIGHTS} "
                         f"({', '.join(TERM_NAMES)})")
    if any(x < 0 for x in vals):
        i = next(i for i, x in enumerate(vals) if x < 0)
        raise UsageError(f"{where}: weight {i + 1} ({TERM_NAMES[i]}) = {vals[i]:g} must be >= 0")
    return vals


def parse_posture(value: Optional[str]):
    """--posture-deg -> list of 10 angles in deg within the Table A.13 limits, or None."""
    if value is None:
        return None
    from jrider.physics import data
    vals = numbers(value, "--posture-deg")
    if len(vals) != N_JOINTS:
        raise UsageError(f"--posture-deg has {len(vals)} numbers, expected {N_JOINTS} "
                         f"({', '.join(data.JOINT_NAMES)})")
    for name, q, (lo, hi) in zip(data.JOINT_NAMES, vals, data.ANGLE_LIMITS_DEG):
        if not lo <= q <= hi:
            raise UsageError(f"--posture-deg: joint {name} = {q:g} deg is outside its limits "
                             f"[{lo:g}, {hi:g}] deg (seed Table A.13)")
    return vals


def load_markers(path: str, periodic: bool):
    """Read and fit a marker file -> SaddleMotion (UsageError on any failure)."""
    import jrider
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".csv", ".c3d"):
        raise UsageError(f"--markers {path}: expected a .csv or .c3d file")
    if not os.path.isfile(path):
        raise UsageError(f"--markers {path}: no such file")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            reader = jrider.saddle.read_csv if ext == ".csv" else jrider.saddle.read_c3d
            times, markers = reader(path)
            motion = jrider.saddle.from_markers(times, markers, periodic=True if periodic else None)
    except UsageError:
        raise
    except ImportError as e:
        raise UsageError(f"--markers {path}: cannot read C3D files: {e}") from None
    except (ValueError, KeyError, OSError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UsageError(f"--markers {path}: {msg}") from None
    return motion, [str(w.message).splitlines()[0] for w in caught]


def resolve_out(args) -> str:
    out = args.out or os.path.join("results", args.case)
    out = os.path.abspath(out)
    if os.path.exists(out) and not args.force:
        raise UsageError(f"results folder {out} exists; choose another --out or add --force")
    if os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"--out {out} exists and is not a folder")
    return out


def conditions(args) -> Conditions:
    """The riding conditions of --formulation, --stirrup, --rein/--no-rein, --gaze/--no-gaze."""
    base = FORMULATIONS[args.formulation]["conditions"]
    pick = lambda v, d: d if v is None else v
    return Conditions(seat=base.seat, stirrup=pick(args.stirrup, base.stirrup),
                      rein=pick(args.rein, base.rein), gaze=pick(args.gaze, base.gaze))


def parse_bit(value: Optional[str]):
    """--bit-m -> (x, y) in m, or None."""
    if value is None:
        return None
    vals = numbers(value, "--bit-m")
    if len(vals) != 2:
        raise UsageError(f"--bit-m: expected 2 numbers X,Y in m, got {len(vals)}")
    return vals


def validate(args) -> dict:
    """Check every option before any heavy work; returns the resolved settings."""
    if args.weights is None:
        args.weights = FORMULATIONS[args.formulation]["weights"]
    for opt, v in (("--rein-band-mm", args.rein_band_mm), ("--gaze-band-deg", args.gaze_band_deg)):
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"{opt} must be finite and > 0, got {v:g}")
    if args.smoothing is not None and not (math.isfinite(args.smoothing) and args.smoothing >= 0):
        raise UsageError(f"--smoothing must be finite and >= 0, got {args.smoothing:g}")
    if args.pieces is None:
        args.pieces = DEFAULT_PIECES[args.case, args.limits, args.formulation]
    if args.pieces < 1:
        raise UsageError(f"--pieces must be >= 1, got {args.pieces}")
    if args.degree < 1:
        raise UsageError(f"--degree must be >= 1, got {args.degree}")
    if not 0 <= args.continuity < args.degree:
        raise UsageError(f"--continuity must be in [0, degree - 1] = [0, {args.degree - 1}], "
                         f"got {args.continuity}")
    if args.hull_subdivisions < 1:
        raise UsageError(f"--hull-subdivisions must be >= 1, got {args.hull_subdivisions}")
    for opt in ("angle_tol_deg", "torque_tol", "position_tol_mm"):
        v = getattr(args, opt)
        if not (math.isfinite(v) and v > 0):
            raise UsageError(f"--{opt.replace('_', '-')} must be finite and > 0, got {v:g}")
    if args.max_rounds < 1:
        raise UsageError(f"--max-rounds must be >= 1, got {args.max_rounds}")
    if args.boundary is None:
        args.boundary = _PROBLEM_BOUNDARY[CASES[args.case], args.limits]
    if args.angle_bounds is None:
        args.angle_bounds = "hull" if args.limits == "every_instant" else "grid"
    if args.max_outer is not None and args.max_outer < 1:
        raise UsageError(f"--max-outer must be >= 1, got {args.max_outer}")
    if args.starts < 1:
        raise UsageError(f"--starts must be >= 1, got {args.starts}")
    try:
        start_kind(args)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if not (args.fps > 0 and math.isfinite(args.fps)):
        raise UsageError(f"--fps must be positive, got {args.fps:g}")
    if args.periodic and not args.markers:
        raise UsageError("--periodic applies to --markers only")
    import jrider
    if args.starts > 1 and _multistart() is None:
        raise UsageError("--starts needs jrider.multistart, which this jrider does not have "
                         "yet; run without --starts")
    settings = dict(out=resolve_out(args), weights=parse_weights(args.weights),
                    posture_deg=parse_posture(args.posture_deg), bit_m=parse_bit(args.bit_m),
                    conditions=conditions(args))
    settings["cpu_devices"] = use_cpu_devices(args, wanted=args.starts > 1)
    settings["device"] = check_device(args)
    settings["cache"] = use_cache(args)
    if args.markers:
        settings["saddle"], settings["saddle_warnings"] = load_markers(args.markers, args.periodic)
    else:
        maker = {"trot": jrider.saddle.trot, "walk": jrider.saddle.walk,
                 "canter": jrider.saddle.canter, "stop": jrider.saddle.sudden_stop}[args.saddle]
        settings["saddle"], settings["saddle_warnings"] = maker(), []
    return settings


# --------------------------------------------------------------------------- running
def _boundary(name: str):
    from jrider.problem.parameterisation import Boundary
    if name == "fixed_start":
        return Boundary("fixed", order=2, at="start")
    return name


def build_problem(args, settings):
    import numpy as np

    import jrider
    saddle = settings["saddle"]
    kw = dict(n_pieces=args.pieces, degree=args.degree, continuity=args.continuity,
              boundary=_boundary(args.boundary),
              limits=args.limits, weights=settings["weights"] if isinstance(
                  settings["weights"], str) else np.asarray(settings["weights"]),
              grid=args.grid, saddle=saddle, loads=not args.no_loads,
              t0=float(saddle.t0), tf=float(saddle.tf),
              angle_bounds=AngleBounds(args.angle_bounds, args.hull_subdivisions),
              formulation=args.formulation, conditions=settings["conditions"],
              smoothing=args.smoothing, rein_bit=settings["bit_m"], rein_band=args.rein_band_mm * 1e-3,
              gaze_band=math.radians(args.gaze_band_deg))
    if settings["posture_deg"] is not None:
        kw["posture"] = np.deg2rad(np.asarray(settings["posture_deg"]))
    maker = jrider.sitting_trot if args.case == "trot" else jrider.sudden_stop
    try:
        return maker(**kw)
    except (ValueError, TypeError) as e:
        raise UsageError(str(e).splitlines()[0]) from None


def _multistart():
    """jrider.multistart (or jrider.sweep.multistart), or None where neither exists."""
    import jrider
    fn = getattr(jrider, "multistart", None)
    if fn is None:
        try:
            from jrider.sweep import multistart as fn
        except ImportError:
            fn = None
    return fn


def _best_of(result):
    """The best solution from whatever jrider.multistart returns."""
    import numpy as np
    for attr in ("best", "solution"):
        if hasattr(result, attr):
            return getattr(result, attr)
    if isinstance(result, tuple) and not hasattr(result, "_fields"):
        return result[0]
    p = np.asarray(result.params)
    if p.ndim == 1:
        return result
    import jax
    feas = np.asarray(result.max_violation) <= 1e-6
    obj = np.where(feas, np.asarray(result.objective), np.inf)
    k = int(np.argmin(obj)) if feas.any() else int(np.argmin(np.asarray(result.max_violation)))
    return jax.tree_util.tree_map(lambda x: x[k], result)


def start_kind(args) -> str:
    """"zero" or "coarse": what --start resolves to for these arguments."""
    pieces = (DEFAULT_PIECES[args.case, args.limits, args.formulation] if args.pieces is None
              else args.pieces)
    return resolve_start(args.start, args.case, pieces)


def solve(problem, args, progress):
    """Solve (or multistart) with timings: first call (compile + solve), compile, warm."""
    import jax

    import jrider
    options = None if args.max_outer is None else jrider.SolverOptions(max_outer=args.max_outer)
    listen_compile_time()
    coarse = start_kind(args) == "coarse"

    def first_round():
        if args.starts > 1:          # with a coarse start: a = 0, the coarse start, random ones
            kw = {} if options is None else {"options": options}
            if coarse:
                kw["include_coarse"] = True
            return _best_of(_multistart()(problem, n=args.starts, seed=args.seed, **kw))
        if coarse:
            st = jrider.coarse_start(problem, options=options)
            progress(f"start: the {st.problem.n_params}-parameter problem, "
                     f"{st.solution.status_name} at J = {float(st.solution.objective):.6g} "
                     f"(violation {float(st.solution.max_violation):.2g}), projected")
            return jrider.solve(problem, x0=st.params, options=options)
        return jrider.solve(problem, options=options)

    def once():
        sol = first_round()
        if problem.limits != "every_instant":
            return sol, None
        # the first round's solution (from its start, multistart or coarse) starts the refinement
        ref = jrider.refine(problem, x0=sol.params, options=options, tolerances=tolerances(args),
                            max_rounds=args.max_rounds, log=progress)
        return ref.solution, ref

    c0, t0 = COMPILE_TIME["s"], time.perf_counter()
    sol, refined = jax.block_until_ready(once())
    first = time.perf_counter() - t0
    compile_s = min(COMPILE_TIME["s"] - c0, first)
    timings = dict(first_solve_s=first, compile_s=compile_s, solve_s=max(first - compile_s, 0.0),
                   warm_solve_s=None)
    if args.warm_resolve:
        progress("re-solving (warm) to time the compiled solver")
        t0 = time.perf_counter()
        jax.block_until_ready(once())
        timings["warm_solve_s"] = time.perf_counter() - t0
    return sol, refined, timings


def tolerances(args):
    """The dense check's :class:`jrider.Tolerances` from --angle-tol-deg, --torque-tol,
    --position-tol-mm."""
    import jrider
    return jrider.Tolerances(angle=math.radians(args.angle_tol_deg), torque=args.torque_tol,
                             position=args.position_tol_mm * 1e-3)


def refinement_record(refined) -> Optional[dict]:
    """summary.json's "refinement": the tolerances, whether the check holds, the final
    path times and one entry per round (None with --limits grid)."""
    if refined is None:
        return None
    tol = refined.tolerances
    return dict(
        holds=refined.holds, converged=refined.converged,
        tolerances=tolerances_record(tol),
        path_times_s=[float(t) for t in refined.problem.path_times],
        path_slots=refined.problem.path_slots,
        rounds=[dict(path_times=r.path_times, status=r.status.name, objective=r.objective,
                     angle_excess_deg=math.degrees(r.excess.angle), torque_excess_Nm=r.excess.torque,
                     position_excess_m=r.excess.position, added=r.added, seconds=r.seconds)
                for r in refined.rounds])


def _options_record(args, settings) -> dict:
    return dict(case=args.case, pieces=args.pieces, degree=args.degree,
                continuity=args.continuity, boundary=args.boundary, grid=args.grid,
                formulation=args.formulation, conditions=settings["conditions"].as_dict(),
                smoothing=args.smoothing, rein_band_mm=args.rein_band_mm, gaze_band_deg=args.gaze_band_deg, bit_m=settings["bit_m"],
                limits=args.limits, angle_tol_deg=args.angle_tol_deg, torque_tol_Nm=args.torque_tol,
                position_tol_mm=args.position_tol_mm, max_rounds=args.max_rounds,
                angle_bounds=args.angle_bounds, hull_subdivisions=args.hull_subdivisions,
                weights=settings["weights"], posture_deg=settings["posture_deg"],
                saddle=None if args.markers else args.saddle, markers=args.markers,
                periodic=args.periodic, loads=not args.no_loads, max_outer=args.max_outer,
                starts=args.starts, seed=args.seed, start=start_kind(args),
                platform="gpu" if args.gpu else "cpu" if args.cpu else "default",
                fps=args.fps, animation=not args.no_animation, figures=not args.no_figures)


def write_results(folder, problem, sol, args, progress):
    """Figures and animation into ``folder``; returns (file names, figures_s, animation_s)."""
    import numpy as np

    from jrider import plotting
    a = np.asarray(sol.params)
    files = []
    t0 = time.perf_counter()
    if not args.no_figures:
        progress("writing figures")
        figs = {
            "angles.png": lambda: plotting.plot_angles(problem, a),
            "torques.png": lambda: plotting.plot_torques(problem, a),
            "horse_wrench.png": lambda: plotting.plot_horse_wrench(problem, a),
            "posture_strip.png": lambda: plotting.plot_posture_strip(problem, a),
            "saddle.png": lambda: plotting.plot_saddle_kinematics(
                problem.params.saddle, problem.t0, problem.tf),
        }
        for name, make in figs.items():
            make().savefig(os.path.join(folder, name), dpi=110)
            files.append(name)
    figures_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    animation_s = None
    if not args.no_animation:
        from jrider.report.animation import write_animations
        progress("writing the animation")
        files += write_animations(folder, problem, a, fps=args.fps)
        animation_s = time.perf_counter() - t0
    return files, figures_s, animation_s


def write_sensitivities(folder, problem, sol, args, progress):
    """sensitivities.json (and .png unless --no-figures) into ``folder``; the file names."""
    from jrider.report import summary as _summary
    from jrider.report.sensitivity import sensitivity
    progress("computing the sensitivities (envelope theorem)")
    sens = sensitivity(problem, sol)
    _summary.write_json(os.path.join(folder, "sensitivities.json"), sens.to_dict())
    files = ["sensitivities.json"]
    if not args.no_figures:
        from jrider.plotting import plot_sensitivities
        plot_sensitivities(sens).savefig(os.path.join(folder, "sensitivities.png"), dpi=110)
        files.append("sensitivities.png")
    return files


def _replace_folder(tmp: str, out: str):
    """Move the finished temporary folder to ``out`` (replacing it only at the very end)."""
    if os.path.exists(out):
        old = out.rstrip(os.sep) + f".old-{os.getpid()}"
        os.rename(out, old)
        os.rename(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, out)


def run(args, settings, command: str) -> int:
    import numpy as np

    from jrider.report import summary as _summary
    from jrider.report import verdict as _verdict
    progress = Progress(args.quiet)
    for w in settings["saddle_warnings"]:
        progress(f"warning: {w}")
    device = settings["device"]
    ctx = contextlib.nullcontext() if device is None else __import__("jax").default_device(device)
    t_all = time.perf_counter()
    with ctx:
        t0 = time.perf_counter()
        problem = build_problem(args, settings)      # its errors are bad input: print nothing first
        over = problem.overdetermined()
        if over is not None and args.grid != "knots":
            raise UsageError(f"{over}; impose them at fewer times (--grid knots, the default) or "
                             "give the trajectory more parameters (--pieces)")
        build_s = time.perf_counter() - t0
        progress(f"built the {CASES[args.case].replace('_', ' ')} problem "
                 f"({args.pieces} pieces, degree {args.degree}, formulation {args.formulation})")
        if over is not None:       # the thesis' own stop: its least-violation verdict
            progress(f"warning: {over}; solving for the least-violation trajectory")
        progress(f"{problem.n_params} parameters; compiling and solving (the first solve "
                 "compiles the solver: 10-60 s on 2 CPU cores, less when "
                 + ("the compilation cache has it)" if settings.get("cache") else
                    "cached, but --no-cache is set)"))
        with warnings.catch_warnings():    # said once above, as a progress line
            warnings.filterwarnings("ignore", ".*over-determined", RuntimeWarning)
            sol, refined, timings = solve(problem, args, progress)
        if refined is not None:
            problem = refined.problem
        progress(f"solver: {sol.status_name}, J* = {float(sol.objective):.6g}, max violation "
                 f"{float(sol.max_violation):.2g}, {int(sol.outer_iterations)} outer / "
                 f"{int(sol.inner_iterations)} inner iterations "
                 f"({timings['first_solve_s']:.1f} s, of which compilation {timings['compile_s']:.1f} s)")
        progress("checking every limit on a 1 ms grid")
        a = np.asarray(sol.params)
        report = _summary.dense_report(problem, a)
        findings = _verdict.limit_findings(problem, a)
        progress("verdict ready")
        verdict = (_verdict.trot_verdict if args.case == "trot" else _verdict.stop_verdict)(
            problem, sol, findings)
        os.makedirs(os.path.dirname(settings["out"]) or ".", exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(settings['out'])}.partial-",
                               dir=os.path.dirname(settings["out"]))
        try:
            n_rows = _summary.write_trajectory_csv(os.path.join(tmp, "trajectory.csv"), problem, a,
                                                   fps=args.fps)
            files, figures_s, animation_s = write_results(tmp, problem, sol, args, progress)
            if args.sensitivities:
                files += write_sensitivities(tmp, problem, sol, args, progress)
            timings = dict(build_s=build_s, **timings, figures_s=figures_s,
                           animation_s=animation_s, total_s=time.perf_counter() - t_all)
            files = ["summary.json", "trajectory.csv"] + files
            summ = _summary.build_summary(problem, sol, case=args.case, report=report,
                                          options=_options_record(args, settings),
                                          timings=timings, verdict=verdict, command=command,
                                          files=files)
            summ["trajectory_rows"] = n_rows
            summ["refinement"] = refinement_record(refined)
            _summary.write_json(os.path.join(tmp, "summary.json"), summ)
            _replace_folder(tmp, settings["out"])
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    progress(f"wrote {settings['out']} ({len(files)} files)")
    print(verdict["text"])
    print(f"Results: {settings['out']}")
    feasible = verdict.get("feasible", verdict.get("position_held")) or verdict.get(
        "position_held_except_boundary", False)
    return 0 if feasible else 1


