"""``jrider sweep``: solve the sitting trot (or the sudden stop) for a batch of weightings.

    jrider sweep design.csv --out runs/s1            # B x 12 weights (CSV/NPZ/NPY)
    jrider sweep --n 256 --design log-uniform --low 0.01 --high 100 --seed 0 --out runs/s2

Writes into --out (refuses to overwrite without --force): sweep.npz (all arrays),
sweep.csv (one row per member), summary.json, pareto.png (rider effort against horse
load) and angles.png (median and 10-90 % band of each joint angle over the period, over
the feasible members). With --exchange, members are then solved again from another
member's solution where that is lower under their weights (sweep(..., exchange=...));
the csv's donor column names it (-1: the member's own solve) and first_objective is the
objective before.

The members are kept in --out/members as they finish (shards of --store-every members):
a sweep killed part-way keeps them, and the same command with --resume solves only the
others (summary.json: resumed, solved). Ctrl-C stops it cleanly (exit code 130). With
--scheduler ADDRESS the members run on an existing Dask cluster, with --dask-workers N
on a local one of N worker processes. A progress bar (rate, ETA) shows on stderr when it
is a terminal (not with --quiet). Exit code 0 when the sweep ran (members may still be
infeasible: see summary.json), 2 on bad input, 130 when interrupted.

The effort of the Pareto figure is sum_i w0_i int T_i^2 dt with w0 the *base* weights
(unit by default, --base normalised for the 1/limit^2 weighting), the same for every
member so that members are comparable; the horse load is int |F|^2 + M^2 dt.
"""
from __future__ import annotations

import argparse
import csv
import functools
import os
import sys
import time
from typing import Optional, Sequence

import numpy as np

from jrider.cli.common import COARSE_PIECES, UsageError, resolve_start, tolerances_record, use_cache, use_cpu_devices

OUTPUTS = ("sweep.npz", "sweep.csv", "summary.json", "pareto.png", "angles.png")
#: the folder in --out that keeps the members as they finish (jrider.sweep.store)
STORE = "members"
#: exit code of a sweep stopped by Ctrl-C (128 + SIGINT)
INTERRUPTED = 130


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``sweep`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser("sweep", help="solve a batch of weightings (vmap, sharded)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=run, handler=run)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("design_file", nargs="?", help="the members: B x 12 weights (.csv, .npz with array 'weights', "
                        ".npy), or a .csv with named columns: w_<term> (12), body_mass_factor, "
                        "height_factor, posture_<joint>_deg (10), saddle_amplitude_factor, "
                        "saddle_frequency_hz")
    p.add_argument("--n", type=int, help="number of random weightings (instead of a design file)")
    p.add_argument("--design", choices=("log-uniform", "simplex", "grid"), default="log-uniform",
                   help="random design for --n (grid: rider/moment/force factors 0.1, 1, 10; ignores --n)")
    p.add_argument("--low", type=float, default=1e-2, help="log-uniform: smallest factor")
    p.add_argument("--high", type=float, default=1e2, help="log-uniform: largest factor")
    p.add_argument("--alpha", type=float, default=1.0, help="simplex: Dirichlet concentration")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--base", choices=("unit", "normalised"), default="unit",
                   help="weights the design factors multiply")
    p.add_argument("--problem", choices=("trot", "stop"), default="trot")
    p.add_argument("--formulation", choices=("thesis", "riding"), default="thesis",
                   help="the problem's formulation (default thesis: the seed's problem; riding: "
                        "jrider trot's default, its riding conditions and periodic boundary)")
    p.add_argument("--limits", choices=("grid", "every_instant"), default="grid",
                   help="grid (default): limits on the constraint grid, one solve per member; "
                        "every_instant: each member refined until its limits hold on the 1 ms grid "
                        "(jrider.sweep.refine_sweep; no --resume, --exchange, --start coarse or Dask)")
    p.add_argument("--pieces", type=int, default=4, help="pieces per joint angle (4: 10 parameters, 8: 50)")
    p.add_argument("--chunk", type=int, default=None, help="members solved at once (default on CPUs: one worker per core, each solving "
                        "the next member: processes pinned to a core from 128 members, "
                        "threads below; given on a CPU: vmapped slots of this many; "
                        "on GPUs min(B, 256))")
    p.add_argument("--out", default="sweep_out", help="output directory")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--max-outer", type=int, default=None, help="solver: outer iterations")
    p.add_argument("--start", choices=("auto", "zero", "coarse"), default="auto",
                   help="members' starts: zero (a = 0), coarse (each member's 4-piece solution "
                        "projected: sweep(..., x0='coarse')), or auto (default: coarse for the "
                        "trot from 12 pieces, else zero; as jrider trot --start)")
    p.add_argument("--exchange", type=int, nargs="?", const=3, default=0, metavar="ROUNDS",
                   help="after the sweep, solve again each member whose optimum is higher than "
                        "another member's solution under its weights, from that solution "
                        "(sweep(..., exchange=ROUNDS); without a value 3 rounds; default off: "
                        "each member is what a single solve gives)")
    p.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                   help="split the CPU into N JAX devices (default: one per core), for the "
                        "sharded schedules (--chunk); the CPU default, one worker process or "
                        "thread per core, solves one member per core whatever N is")
    p.add_argument("--no-cache", action="store_true",
                   help="do not keep compiled programs on disk (default: $JRIDER_CACHE_DIR, "
                        "else ~/.cache/jrider/xla)")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep whose members --out/members keeps (one killed or "
                        "stopped part-way): solve only the members missing there; refused if "
                        "they were written for another design, problem or solver options")
    p.add_argument("--store-every", type=int, default=None, metavar="N",
                   help="members per shard written to --out/members as they finish (default "
                        "64, or 8 per worker thread of a Dask cluster)")
    engine = p.add_mutually_exclusive_group()
    engine.add_argument("--scheduler", metavar="ADDRESS",
                        help="run the members on the Dask cluster of this scheduler "
                             "(e.g. tcp://10.0.0.5:8786; needs jrider[dask])")
    engine.add_argument("--dask-workers", type=int, metavar="N",
                        help="start a local Dask cluster of N worker processes and run the "
                             "members on it (needs jrider[dask])")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (it shows only when stderr is a terminal)")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _design(args, base):
    """The members: a DesignTable (a design file's, or --n random weightings')."""
    from jrider.physics import data
    from jrider.sweep import designs
    if args.design_file and args.n is not None:
        raise ValueError("give a design file or --n, not both")
    if args.design_file:
        return designs.load_design_table(args.design_file, angle_limits_deg=data.ANGLE_LIMITS_DEG)
    return designs.weights_design(_weights(args, base))


def _weights(args, base) -> np.ndarray:
    from jrider.sweep import designs
    if args.design == "grid":
        return designs.grid_weights(base=base)
    if args.n is None:
        raise ValueError("give a design file or --n N")
    if args.design == "simplex":
        return designs.simplex_weights(args.n, seed=args.seed, alpha=args.alpha, base=base)
    return designs.log_uniform_weights(args.n, low=args.low, high=args.high, seed=args.seed, base=base)


def run(args) -> int:
    """Run the subcommand from parsed arguments; returns the exit code."""
    out = args.out
    existing = [f for f in (*OUTPUTS, STORE) if os.path.exists(os.path.join(out, f))]
    if existing and not (args.force or args.resume):
        _log(f"jrider sweep: {out} already holds {', '.join(existing)}; use --force to overwrite "
             f"or --resume to continue the sweep")
        return 2
    import jrider
    from jrider.problem.core import normalised_weights
    from jrider.sweep import sweep
    try:
        use_cpu_devices(args)           # before JAX's first computation
    except UsageError as e:
        _log(f"jrider sweep: {e}")
        return 2

    try:
        if args.pieces < 1:
            raise ValueError("--pieces must be >= 1")
        if args.exchange < 0:
            raise ValueError(f"--exchange must be >= 0 rounds, got {args.exchange}")
        if args.resume and args.force:
            raise ValueError("--resume continues the sweep in --out, --force starts it again: not both")
        if args.store_every is not None and args.store_every < 1:
            raise ValueError(f"--store-every must be >= 1 member, got {args.store_every}")
        if args.chunk is not None and (args.scheduler or args.dask_workers is not None):
            raise ValueError("--chunk is not an option of a Dask sweep (the workers decide)")
        start = resolve_start(args.start, args.problem, args.pieces)
        base = normalised_weights() if args.base == "normalised" else np.ones(12)
        W = _design(args, base)
        bad = _every_instant_conflicts(args, start, W) if args.limits == "every_instant" else []
        if bad:
            raise ValueError(f"--limits every_instant does not take {', '.join(bad)} (use --limits grid)")
    except (ValueError, OSError) as e:
        _log(f"jrider sweep: {e}")
        return 2
    try:
        use_cache(args)
        client = _client(args)
    except (UsageError, ValueError, OSError, ImportError) as e:
        _log(f"jrider sweep: {e}")
        return 2
    try:
        return _run_sweep(args, jrider, sweep, W, base, start, client)
    finally:
        _close(client, args)


def _solver_options(args):
    from jrider.solver import SolverOptions
    return SolverOptions() if args.max_outer is None else SolverOptions(max_outer=args.max_outer)


def _problem_record(problem, args) -> dict:
    """summary.json's record of the formulation, limits and conditions."""
    return dict(formulation=problem.formulation, limits=args.limits,
                conditions=problem.conditions.as_dict(),
                smoothing_s4_per_rad2=float(problem.params.smoothing) if problem.smoothing else 0.0)


def _run_refined(args, problem, design, base, opts) -> int:
    """--limits every_instant: refine_sweep over the design's members, then the same
    outputs as a sweep's, with the refinement's record in summary.json."""
    from jrider.sweep import refine_sweep
    out, t0 = args.out, time.perf_counter()
    _log(f"jrider sweep: {design.size} members of the {problem.name} ({problem.formulation}), "
         f"{problem.n_params} parameters, each refined until its limits hold on the 1 ms grid")
    try:
        rs = refine_sweep(problem, weights=design.weights, postures=design.postures, chunk=args.chunk,
                          options=opts, log=lambda line: _log(f"jrider sweep: {line}"))
    except ValueError as e:
        _log(f"jrider sweep: {e}")
        return 2
    res = rs.sweep
    os.makedirs(out, exist_ok=True)
    summary = write_results(rs.problem, res, out, base=base, figures=not args.no_figures, design=design)
    counts = np.bincount(rs.rounds, minlength=int(rs.rounds.max()) + 1)
    summary.update(wall_seconds=time.perf_counter() - t0, resumed=0, solved=int(res.size), store=None,
                   engine={"kind": "local"}, formulation=_problem_record(problem, args),
                   refinement=dict(n_hold=int(rs.holds.sum()), holds=rs.holds.tolist(),
                                   rounds={int(k): int(c) for k, c in enumerate(counts) if c},
                                   path_slots=int(rs.problem.path_slots), seconds=float(rs.seconds),
                                   tolerances=tolerances_record(rs.tolerances)))
    from jrider.report.summary import write_json
    write_json(os.path.join(out, "summary.json"), summary)
    _log(f"jrider sweep: {int(rs.holds.sum())} of {res.size} members CONVERGED with every limit held "
         f"on the 1 ms grid; results in {out}")
    return 0


def _client(args):
    """The Dask client of --scheduler or --dask-workers, or None (this machine)."""
    if not (args.scheduler or args.dask_workers is not None):
        return None
    from jrider.sweep import cluster
    if args.scheduler:
        return cluster.connect(args.scheduler)
    return cluster.local_cluster(args.dask_workers)


def _close(client, args) -> None:
    if client is None:
        return
    cl = client.cluster if args.dask_workers is not None else None
    client.close()
    if cl is not None:
        cl.close()


def _engine(args, client) -> dict:
    if client is None:
        return {"kind": "local"}
    from jrider.sweep import cluster
    kind = "dask" if args.scheduler else "dask-local"
    return {"kind": kind, "scheduler": client.scheduler.address,
            "worker_threads": cluster.worker_threads(client)}


def _members(args, jrider, design, problem) -> dict:
    """sweep()'s keyword arguments of the design's members (weights, postures, models,
    saddles)."""
    from jrider.saddle import data as saddle_data
    from jrider.sweep import designs
    if args.problem == "trot":
        make, defaults = jrider.saddle.trot, saddle_data.TROT
    else:
        make, defaults = jrider.saddle.sudden_stop, {**saddle_data.TROT, **saddle_data.SUDDEN_STOP}
    return dict(weights=design.weights, postures=design.postures,
                models=designs.design_models(design, problem.params.model),
                saddles=designs.design_saddles(design, make, defaults))


@functools.lru_cache(maxsize=4)
def _problem(case: str, pieces: int, base: tuple, formulation: str = "thesis", limits: str = "grid"):
    """The sweep's problem (--formulation, --limits). Kept, so that commands run again in
    one process (a notebook) reuse its compiled programs; a Problem is not changed by
    solving it."""
    import jrider
    make = jrider.sitting_trot if case == "trot" else jrider.sudden_stop
    return make(n_pieces=pieces, weights=np.asarray(base), limits=limits, formulation=formulation)


def _every_instant_conflicts(args, start, design) -> list:
    """The options --limits every_instant cannot take (refine_sweep keeps no store, runs
    no exchange and no coarse stage, and varies weights and postures only)."""
    bad = [o for o, on in (("--resume", args.resume), ("--exchange", args.exchange > 0),
                           ("--start coarse", start == "coarse"), ("--scheduler", bool(args.scheduler)),
                           ("--dask-workers", args.dask_workers is not None)) if on]
    varied = set(design.varied) - {"weights", "postures"}
    return bad + ([f"a design varying {', '.join(sorted(varied))}"] if varied else [])


def _run_sweep(args, jrider, sweep, design, base, start, client) -> int:
    out = args.out
    problem = _problem(args.problem, args.pieces, tuple(float(w) for w in base), args.formulation, args.limits)
    if args.limits == "every_instant":
        return _run_refined(args, problem, design, base, _solver_options(args))
    opts = _solver_options(args)
    B, what = design.size, ", ".join(design.varied)
    _log(f"jrider sweep: {B} members of the {problem.name} varying {what}, {problem.n_params} parameters"
         + (f", each started from its {COARSE_PIECES}-piece solution (a sweep of those first)"
            if start == "coarse" else "")
         + ("" if client is None else f", on the Dask cluster at {client.scheduler.address}"))
    store = os.path.join(out, STORE)
    if args.force and os.path.isdir(store):
        import shutil
        shutil.rmtree(store)            # --force: the earlier sweep's members go too
    t0 = time.perf_counter()
    bar = _progress_bar(args)
    try:
        res = sweep(problem, **_members(args, jrider, design, problem), chunk=args.chunk,
                    options=opts, progress=bar,
                    x0="coarse" if start == "coarse" else None, exchange=args.exchange,
                    client=client, store=store, resume=args.resume, store_every=args.store_every)
    except KeyboardInterrupt:
        bar.close()
        kept = _kept(store)
        _log(f"jrider sweep: interrupted; {out}/{STORE} keeps {kept} of {B} members: "
             f"run the same command with --resume to continue")
        return INTERRUPTED
    except ValueError as e:
        bar.close()
        _log(f"jrider sweep: {e}")
        return 2
    bar.close()
    summary = write_results(problem, res, out, base=base, figures=not args.no_figures, design=design)
    summary["wall_seconds"] = time.perf_counter() - t0
    summary["resumed"] = int(res.resumed)
    summary["solved"] = int(res.size - res.resumed)
    summary["store"] = STORE
    summary["formulation"] = _problem_record(problem, args)
    summary["engine"] = dict(_engine(args, client), reruns=int(res.reruns))
    from jrider.report.summary import write_json
    write_json(os.path.join(out, "summary.json"), summary)
    if res.exchange is not None:
        _log(f"jrider sweep: the exchange lowered {res.exchange.n_improved} members "
             f"(re-solved per round: {res.exchange.tried.tolist()}, kept: {res.exchange.accepted.tolist()})")
    if args.resume:
        _log(f"jrider sweep: resumed: kept {res.resumed} members from {out}/{STORE}, solved "
             f"{res.size - res.resumed}")
    if res.reruns:
        _log(f"jrider sweep: {res.reruns} tasks ran again after their Dask worker was lost")
    _log(f"jrider sweep: {summary['status_counts']}; {summary['n_feasible']} feasible; "
         f"compile {summary['compile_seconds']:.1f} s, solve {summary['solve_seconds']:.1f} s; wrote {out}/")
    return 0


def _kept(store: str) -> int:
    """Members in the shards of a store folder (0 if none)."""
    import glob
    n = 0
    for f in glob.glob(os.path.join(store, "**", "shard-*.npz"), recursive=True):
        if os.path.basename(os.path.dirname(f)) == "coarse":
            continue                     # the coarse stage's own members
        with np.load(f) as z:
            n += int(z["members"].size)
    return n


class _Bar:
    """progress(done, total, seconds) as a tqdm bar on stderr (rate, ETA), or nothing."""

    def __init__(self, enabled: bool):
        self.enabled, self.bar = enabled, None

    def __call__(self, done, total, _seconds):
        if not self.enabled:
            return
        if self.bar is None or self.bar.total != total or done < self.bar.n:
            self.close()
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="member", file=sys.stderr, dynamic_ncols=True)
        self.bar.update(done - self.bar.n)

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _progress_bar(args) -> _Bar:
    """A bar only when stderr is a terminal and --quiet is not given."""
    return _Bar(not args.quiet and sys.stderr.isatty())


def effort_and_load(raw_terms: np.ndarray, base) -> tuple:
    """(effort, load) (B,): sum_i base_i int T_i^2, and int M^2 + int |F|^2."""
    raw = np.asarray(raw_terms)
    return raw[:, :10] @ np.asarray(base)[:10], raw[:, 10] + raw[:, 11]


def pareto_mask(x, y, ok) -> np.ndarray:
    """Members not dominated (both lower or equal, one strictly) by another ok member."""
    x, y, ok = np.asarray(x), np.asarray(y), np.asarray(ok, bool)
    mask = np.zeros(x.shape, bool)
    for i in np.flatnonzero(ok):
        dom = ok & (x <= x[i]) & (y <= y[i]) & ((x < x[i]) | (y < y[i]))
        mask[i] = not dom.any()
    return mask


def write_results(problem, res, out: str, *, base, figures: bool = True, feasibility_tol: float = 1e-6,
                  design=None) -> dict:
    """sweep.npz, sweep.csv and the figures; returns the summary dict (not yet written).
    design: the DesignTable of the members (its columns go into sweep.npz and sweep.csv
    where they are not the weights)."""
    from jrider.problem.core import TERM_NAMES
    sol = res.solution
    W = np.asarray(res.params.weights) if "weights" in res.varied else np.tile(np.asarray(res.params.weights), (res.size, 1))
    feas = res.feasible(feasibility_tol)
    effort, load = effort_and_load(res.raw_terms, base)
    extra = [] if design is None else [c for c in design.columns if not c.startswith("w_")]
    extra_values = (np.zeros((res.size, 0)) if not extra else
                    design.values[:, [design.columns.index(c) for c in extra]])
    varied = ("weights",) if design is None else design.varied
    front = pareto_mask(effort, load, feas)
    ex = res.exchange
    donors = np.full(res.size, -1) if ex is None else ex.donors
    first_J = np.asarray(sol.objective) if ex is None else ex.first_objective
    np.savez(os.path.join(out, "sweep.npz"), weights=W, params=sol.params, objective=sol.objective,
             max_violation=sol.max_violation, status=sol.status, status_name=np.asarray(res.status),
             terms=res.terms, raw_terms=res.raw_terms, effort=effort, horse_load=load, pareto=front,
             feasible=feas, outer_iterations=sol.outer_iterations, inner_iterations=sol.inner_iterations,
             x0=res.x0, donor=donors, first_objective=first_J,
             base_weights=np.asarray(base), term_names=np.asarray(TERM_NAMES),
             design_columns=np.asarray(extra), design=extra_values)
    with open(os.path.join(out, "sweep.csv"), "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["member", "status", "feasible", "pareto", "objective", "max_violation", "effort",
                     "horse_load", "outer_iterations", "inner_iterations", "donor", "first_objective"]
                    + [f"w_{t}" for t in TERM_NAMES] + [f"term_{t}" for t in TERM_NAMES]
                    + [f"a{k}" for k in range(sol.params.shape[1])] + extra)
        for i in range(res.size):
            wr.writerow([i, res.status[i], int(feas[i]), int(front[i]), repr(float(sol.objective[i])),
                         repr(float(sol.max_violation[i])), repr(float(effort[i])), repr(float(load[i])),
                         int(sol.outer_iterations[i]), int(sol.inner_iterations[i]), int(donors[i]),
                         repr(float(first_J[i]))]
                        + [repr(float(v)) for v in W[i]] + [repr(float(v)) for v in res.terms[i]]
                        + [repr(float(v)) for v in sol.params[i]] + [repr(float(v)) for v in extra_values[i]])
    counts = {}
    for s in res.status:
        counts[s] = counts.get(s, 0) + 1
    J = np.asarray(sol.objective)
    # with coarse starts the 4-piece stage is part of the sweep's time
    c_s, s_s = res.total_compile_seconds, res.total_solve_seconds
    summary = {
        "problem": problem.name, "n_params": int(problem.n_params), "members": int(res.size),
        "varied": list(varied), "design_columns": [] if design is None else list(design.columns),
        "status_counts": counts, "n_feasible": int(feas.sum()), "feasibility_tol": feasibility_tol,
        "n_pareto": int(front.sum()), "chunk": int(res.chunk), "schedule": res.schedule, "n_devices": int(res.n_devices),
        "start": "zero" if res.coarse is None else "coarse",
        "compile_seconds": float(c_s), "solve_seconds": float(s_s),
        "solutions_per_second": float(res.size / s_s) if s_s > 0 else None,
        "objective_min": float(np.min(J)), "objective_median": float(np.median(J)), "objective_max": float(np.max(J)),
        "max_violation_max": float(np.max(sol.max_violation)),
        "exchange": None if ex is None else {
            "rounds_run": int(ex.tried.size), "re_solved": ex.tried.tolist(), "kept": ex.accepted.tolist(),
            "n_improved": ex.n_improved, "iterations": int(ex.iterations.sum()),
            "compile_seconds": float(ex.compile_seconds), "solve_seconds": float(ex.solve_seconds)},
        "effort": "sum_i base_i int T_i^2 dt [(N m)^2 s], base weights below",
        "horse_load": "int M^2 + |F|^2 dt [(N m)^2 s + N^2 s]",
        "base_weights": [float(v) for v in base],
    }
    if figures:
        import matplotlib
        matplotlib.use("Agg")
        plot_pareto(effort, load, feas, front, os.path.join(out, "pareto.png"), varied=varied)
        plot_angle_spread(problem, res, feas, os.path.join(out, "angles.png"), varied=varied)
    return summary


def plot_pareto(effort, load, feas, front, path, *, varied=("weights",)) -> None:
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.scatter(effort[feas], load[feas], s=10, c="tab:blue", label="feasible")
    if (~feas).any():
        ax.scatter(effort[~feas], load[~feas], s=10, marker="x", c="tab:red", label="not feasible")
    o = np.argsort(effort[front])
    ax.plot(effort[front][o], load[front][o], "-o", ms=4, c="k", label="non-dominated")
    for vals, setter in ((effort, ax.set_xscale), (load, ax.set_yscale)):
        if np.all(vals > 0) and vals.max() > 20 * vals.min():
            setter("log")
    ax.ticklabel_format(axis="both", style="sci", scilimits=(-3, 4), useOffset=False) \
        if ax.get_xscale() == ax.get_yscale() == "linear" else None
    ax.set_xlabel(r"rider effort $\sum_i w_i \int T_i^2\,dt$  [(N m)$^2$ s]")
    ax.set_ylabel(r"horse load $\int |F|^2 + M^2\,dt$")
    ax.set_title(f"{len(effort)} members varying {', '.join(varied)}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_angle_spread(problem, res, feas, path, *, n_times: int = 121, varied=("weights",)) -> None:
    import matplotlib.pyplot as plt

    from jrider.physics.model import JOINT_NAMES
    from jrider.sweep.core import member_angles
    t = np.linspace(problem.t0, problem.tf, n_times)
    th = np.rad2deg(member_angles(problem, res, t))             # (B, T, 10)
    use = th[feas] if feas.any() else th
    q10, q50, q90 = np.percentile(use, [10, 50, 90], axis=0)
    fig, axes = plt.subplots(2, 5, figsize=(15, 5.5), sharex=True)
    for j, ax in enumerate(axes.flat):
        ax.fill_between(t, q10[:, j], q90[:, j], color="tab:blue", alpha=0.3, lw=0)
        ax.plot(t, q50[:, j], c="tab:blue")
        ax.set_title(f"{JOINT_NAMES[j]}", fontsize=9)
        if j % 5 == 0:
            ax.set_ylabel("angle [deg]")
        if j >= 5:
            ax.set_xlabel("t [s]")
    which = "feasible members" if feas.any() else "members, none of them feasible,"
    fig.suptitle(f"optimal joint angles over {use.shape[0]} {which} varying {', '.join(varied)}: "
                 f"median and 10-90 % band")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``jrider sweep ...`` from a list of arguments (those after ``sweep``)."""
    parser = argparse.ArgumentParser(prog="jrider sweep", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))
