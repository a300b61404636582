"""Batched solves of :func:`jrider.solver.solve` over a batch of problem parameters
and/or starts: :func:`sweep` and the pieces it is made of.

    res = sweep(problem, weights=W)               # W (B, 12)
    res.solution.params  (B, n)    res.status  ('CONVERGED', 'INFEASIBLE', ...)
    res.terms  (B, 12) weighted cost terms      res.raw_terms (B, 12) unweighted integrals

A sweep validates and stacks its batch (:mod:`jrider.sweep.batch`), solves it by one of
the schedules (:mod:`jrider.sweep.schedules`: worker processes or threads on CPUs, vmapped
slots or chunks on accelerators, with the compiled functions of
:mod:`jrider.sweep.compiled`), in two stages (the interior point, then the augmented
Lagrangian on the members it gave no verdict), and optionally exchanges solutions between
the members (:mod:`jrider.sweep.exchange`) or starts them from the coarse problem's.
"""
from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable, Mapping, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jrider.problem.core import Problem, ProblemParams
from jrider.problem.start import COARSE_PIECES, projected
from jrider.solver import Solution, SolverOptions, Status, warm_start_flag
from jrider.solver.result import decided
from jrider.sweep import exchange as _ex
from jrider.sweep import members as _members
from jrider.sweep import processes as _proc
from jrider.sweep import schedules as _sc
from jrider.sweep import sharding as _sh
from jrider.sweep import store as _store
from jrider.sweep.batch import BATCH_FIELDS, Batch, member_params, prepare_batch, resolve
from jrider.sweep.schedules import (
    DEFAULT_CHUNK,
    PROCESSES_FROM,
    SCHEDULES,
    StageResult,
    default_chunk,
    default_workers,
    resolve_schedule,
)

__all__ = ["sweep", "SweepResult", "SCHEDULES", "PROCESSES_FROM", "DEFAULT_CHUNK", "BATCH_FIELDS",
           "default_chunk", "default_workers", "resolve_schedule", "prepare_batch", "Batch",
           "run_batch", "BatchRun", "member_angles", "status_names"]


class SweepResult(NamedTuple):
    """What :func:`sweep` returns (host numpy arrays, leading axis B = members).

    solution:        batched :class:`jrider.Solution` (params (B, n), objective (B,), ...).
    status:          (B,) status names (see :class:`jrider.Status`).
    params:          the ProblemParams used: the fields in ``varied`` have a leading
                     axis B, the others are the problem's.
    varied:          names of the ProblemParams fields that vary over the batch.
    x0:              (B, n) starts.
    terms:           (B, 12) the weighted cost terms (sum = objective), TERM_NAMES order;
                     None for a bare NLP.
    raw_terms:       (B, 12) the same integrals with unit weights: int T_i^2 dt
                     [(N m)^2 s], int M^2 dt [(N m)^2 s], int |F|^2 dt [N^2 s]; or None.
    chunk:           members solved at once: per compiled call, or the workers of
                     schedules "processes" and "queue"; n_devices: devices used (the
                     mesh's; 1 for those two).
    compile_seconds: compilation time of this call (0 if cached; "processes": with
                     starting the workers and loading the program); solve_seconds: the
                     rest (device time of all chunks, transfers included). With
                     x0="coarse" both are the problem's own stage's; coarse: the coarse
                     stage's SweepResult (else None). With ``exchange`` both include the
                     exchange stage's (also in ``exchange``).
    schedule:        the schedule used ("processes", "queue", "refill" or "chunks"; "auto"
                     resolved).
    exchange:        :class:`jrider.sweep.exchange.ExchangeReport` of ``sweep(...,
                     exchange=...)`` (else None): which members were solved again from
                     another member's solution (their starts are then not ``x0``).
    resumed:         members read from ``store`` rather than solved (``resume=True``).
    reruns:          runs of a Dask sweep's tasks again after their worker was lost (the
                     scheduler's count).
    """

    solution: Solution
    status: tuple
    params: ProblemParams
    varied: tuple
    x0: np.ndarray
    terms: Optional[np.ndarray]
    raw_terms: Optional[np.ndarray]
    chunk: int
    n_devices: int
    compile_seconds: float
    solve_seconds: float
    coarse: Optional["SweepResult"] = None
    schedule: str = "refill"
    exchange: Optional[_ex.ExchangeReport] = None
    resumed: int = 0
    reruns: int = 0

    @property
    def size(self) -> int:
        return int(self.x0.shape[0])

    @property
    def total_compile_seconds(self) -> float:
        """compile_seconds with the coarse stage's (x0="coarse"), if any."""
        return self.compile_seconds + (self.coarse.compile_seconds if self.coarse else 0.0)

    @property
    def total_solve_seconds(self) -> float:
        """solve_seconds with the coarse stage's (x0="coarse"), if any."""
        return self.solve_seconds + (self.coarse.solve_seconds if self.coarse else 0.0)

    @property
    def objective(self) -> np.ndarray:
        return np.asarray(self.solution.objective)

    @property
    def converged(self) -> np.ndarray:
        return np.asarray(self.solution.status) == Status.CONVERGED

    def feasible(self, tol: float = 1e-6) -> np.ndarray:
        """(B,) bool: max violation (scaled, as the NLP scales its constraints) <= tol."""
        return _members.feasible(self.solution.max_violation, tol)

    def member(self, i: int):
        """(Solution, ProblemParams) of member i, unbatched."""
        i = int(i)
        sol = jax.tree_util.tree_map(lambda x: x[i], self.solution)
        return sol, member_params(self.params, self.varied, i)


class BatchRun(NamedTuple):
    """What :func:`run_batch` returns, host numpy, in member order, padding dropped:
    solution (batched Solution), terms and raw_terms (B, 12) or None; chunk and
    n_devices as used ("processes", "queue", "dask": the workers, 1 device); compile and
    solve seconds; schedule as resolved (and as run: "processes" falls back to "queue"
    where worker processes cannot load the program); reruns: runs of Dask tasks again
    after their worker was lost."""

    solution: Solution
    terms: Optional[np.ndarray]
    raw_terms: Optional[np.ndarray]
    chunk: int
    n_devices: int
    compile_seconds: float
    solve_seconds: float
    schedule: str
    reruns: int = 0


class _Plan(NamedTuple):
    """A schedule's stages: chunk (members at once, or workers), n_devices, and the
    stage functions of the interior point (first) and the augmented Lagrangian (later),
    each (Job, chunk[, count]) -> StageResult."""

    chunk: int
    n_devices: int
    first: Callable
    later: Callable


def status_names(codes) -> tuple:
    """The Status names of status codes (B,)."""
    return tuple(Status(int(c)).name for c in np.asarray(codes).ravel())


# ----------------------------------------------------------------- one batch
def _plan(schedule: str, chunk, mesh, B: int, client=None) -> _Plan:
    """The stages and chunk of a resolved schedule (chunk None: the schedule's default)."""
    if schedule == "dask":
        from jrider.sweep import cluster
        if client is None:
            raise ValueError("schedule 'dask' needs a dask.distributed Client (client=...)")
        stage = _sc.QueueStage("dask", client)
        return _Plan(cluster.worker_threads(client), 1, stage, stage)
    if schedule in ("queue", "processes"):
        if chunk is not None and int(chunk) < 1:
            raise ValueError(f"chunk (workers of the {schedule!r} schedule) must be >= 1, got {chunk}")
        if schedule == "processes" and not _proc.available():
            raise ValueError("schedule 'processes' needs a platform that pins processes to "
                             "cores (Linux); use 'queue'")
        stage = _sc.QueueStage(schedule)
        return _Plan(default_workers() if chunk is None else int(chunk), 1, stage, stage)
    nd = _sh.n_devices(mesh)
    chunk = _sh.round_chunk(default_chunk(B, mesh) if chunk is None else chunk, nd)
    return _Plan(chunk, nd, _sc.run_chunks, _sc.run_slots if schedule == "refill" else _sc.run_chunks)


def _n_decided(out) -> int:
    """The members of a stage's (Solution, terms, raw) that the interior point decided."""
    return int(np.sum(decided(out[0].status)))


def _stages(job: _sc.Job, plan: _Plan) -> StageResult:
    """options.method "auto": the interior point on every member (refill: in chunks, it
    has no rounds to refill between), then the augmented Lagrangian on the members it
    gave no verdict (neither CONVERGED nor INFEASIBLE); "interior": the first stage
    only; "augmented_lagrangian": the second only, on every member."""
    method = job.options.method
    if method == "augmented_lagrangian":
        return plan.later(job, plan.chunk)
    auto = method == "auto"
    ip = job._replace(options=dataclasses.replace(job.options, method="interior"))
    out = plan.first(ip, plan.chunk, count=_n_decided if auto else None)
    redo = np.flatnonzero(~decided(out.solution.status)) if auto else np.zeros(0, int)
    if not redo.size:
        return out
    return _second_stage(job, plan, out, redo)


def _second_stage(job: _sc.Job, plan: _Plan, first: StageResult, redo) -> StageResult:
    """The augmented Lagrangian on the members ``redo`` of the first stage's result."""
    B, n_ok = job.size, job.size - redo.size
    progress = None if job.progress is None else (
        lambda done, _b, dt: job.progress(n_ok + done, B, dt))
    al = job._replace(varied=_members.take(job.varied, redo), x0=job.x0[redo], progress=progress,
                      options=dataclasses.replace(job.options, method="augmented_lagrangian"))
    out = plan.later(al, plan.chunk)
    sol, terms, raw = _members.put((first.solution, first.terms, first.raw_terms), redo,
                                   (out.solution, out.terms, out.raw_terms))
    return StageResult(sol, terms, raw, first.compile_seconds + out.compile_seconds,
                       first.solve_seconds + out.solve_seconds)


def run_batch(problem, batched, x0, *, chunk=None, options=None, mesh=None,
              progress: Optional[Callable[[int, int, float], None]] = None,
              schedule: str = "auto", client=None, warm_start: bool = False) -> BatchRun:
    """Solve B members (x0 (B, n), batched {field: (B, ...)}) on the mesh, ``chunk`` at a
    time, by ``schedule`` (see :func:`sweep`), every solve with ``warm_start``
    (:func:`jrider.solver.solve`). Returns a :class:`BatchRun`.
    progress(done, B, seconds since the last call) is called whenever members finish
    ("processes", "queue": each member; "refill": after a round in which some did;
    "chunks": after each chunk)."""
    prob, nlp, base = resolve(problem)
    options = SolverOptions() if options is None else options
    mesh = _sh.batch_mesh() if mesh is None else mesh
    B = int(x0.shape[0])
    schedule = _schedule_of(schedule, chunk, mesh, B, client)
    plan = _plan(schedule, chunk, mesh, B, client)
    out = _stages(_sc.Job(prob, nlp, base, batched, x0, options, mesh, progress, bool(warm_start)), plan)
    reruns = 0
    if isinstance(plan.first, _sc.QueueStage):
        schedule, reruns = plan.first.schedule, plan.first.reruns
    return BatchRun(out.solution, out.terms, out.raw_terms, plan.chunk, plan.n_devices,
                    out.compile_seconds, out.solve_seconds, schedule, reruns)


def _schedule_of(schedule: str, chunk, mesh, B: int, client) -> str:
    """The schedule resolved: "dask" wherever a client is given ("auto" or "dask")."""
    if client is None:
        return resolve_schedule(schedule, chunk, mesh, B)
    if schedule not in ("auto", "dask"):
        raise ValueError(f"a sweep with a Dask client runs on the cluster (schedule 'dask'), "
                         f"not schedule {schedule!r}")
    if chunk is not None:
        raise ValueError("chunk is not an option of a Dask sweep: the cluster's workers decide "
                         "how many members run at once")
    return "dask"


# ----------------------------------------------------------------- the sweep
def sweep(problem, *, weights=None, postures=None, models=None, saddles=None, x0=None,
          chunk: Optional[int] = None, options: Optional[SolverOptions] = None,
          progress: Optional[Callable[[int, int, float], None]] = None,
          overrides: Optional[Mapping[str, Any]] = None, mesh=None,
          schedule: str = "auto", exchange=False, client=None, store: Optional[str] = None,
          resume: bool = False, store_every: Optional[int] = None, warm_start: bool = False) -> SweepResult:
    """Solve ``problem`` (a Problem or an NLP) for a batch of parameters and/or starts.

    weights (B, 12); postures (B, 10) rad; models: sequence of B RiderModel (same
    structure) or a RiderModel with batched leaves; saddles: likewise SaddleMotion;
    overrides: {ProblemParams field: (B, ...)} for any other field (e.g. torque_limits
    (B, 10) N m, angle_limits (B, 10, 2) rad). Fields not given are the problem's.
    x0: (n,) or (B, n) starts (default a = 0), or "coarse": each member's
    :func:`jrider.coarse_start`, from a sweep of the same members on the COARSE_PIECES-piece
    problem first (its result in ``.coarse``; a Problem with more pieces only).

    schedule (how the members are laid over the hardware; :mod:`jrider.sweep.schedules`):
      "auto" (default): on the CPUs of this process when ``chunk`` is not given,
        "processes" for PROCESSES_FROM members or more (on Linux, with more than one
        core to use), "queue" for fewer; else "refill" (accelerators, several hosts, or
        a chunk to batch on a CPU).
      "processes": ``chunk`` worker processes (default: the CPU cores this process may
        use), each pinned to one core, running the single-member solve compiled once
        here and taking the next member (:mod:`jrider.sweep.processes`). The fastest on
        a CPU; starting the workers and loading the program costs seconds, once per
        process: they stay alive for later calls, and close at exit.
      "queue": the same with ``chunk`` worker threads of this process, on the mesh's
        first device: no start-up cost, but the threads share XLA's thread pool.
      "refill": ``chunk`` slots (default :func:`default_chunk`, rounded up to a
        multiple of the device count), vmapped and sharded over the mesh; they advance
        one round (an outer iteration and its KKT-Newton try) at a time, and the
        members that finished hand their slots to the next ones, so a slow member holds
        up no one but itself (the augmented Lagrangian's stage; the interior point, which
        has no rounds, runs in static chunks).
      "chunks": each chunk of members runs to the end of its slowest member (the last
        chunk padded with copies of the last member, same compiled code).
    All give every member the same iterates as a single solve (up to rounding, as any
    vmap width). progress(done, B, seconds since the last call) whenever members finish.
    mesh: a 1-D ``"batch"`` mesh (default every device). A failed member has its own status.

    options.method "auto" (the default): every member by the interior point, then the
    members it gave no verdict (neither CONVERGED nor INFEASIBLE) by the augmented
    Lagrangian from their starts, as a single :func:`jrider.solve`; "interior" stops
    after the first stage; "augmented_lagrangian" runs only the second.
    warm_start: every member's interior point starts warm from its x0
    (:func:`jrider.solver.solve`; for starts that solve nearby problems, as the later
    rounds of :func:`jrider.sweep.refine_sweep` with ``warm_start=True`` do); the coarse
    stage and the exchange's re-solves start cold.

    exchange: False (default), True (:data:`jrider.sweep.exchange.DEFAULT_ROUNDS` rounds)
    or a number of rounds. For a sweep that varies only the weights (and the starts), a
    member whose optimum is higher than another member's solution under its own weights
    (the same constraints: that point is feasible for it), or that has no converged,
    feasible solution, is solved again from that solution, with the same schedule and
    chunk, and keeps the result if it CONVERGED feasible and lower
    (:mod:`jrider.sweep.exchange`; ``.exchange`` reports it).

    client: a ``dask.distributed.Client``: the members run on its cluster's workers
    (schedule "dask": :mod:`jrider.sweep.cluster`), equal member by member to a local
    sweep; a task whose worker is lost is run again by the scheduler (``.reruns``).

    store: a folder that keeps the members as they finish (:mod:`jrider.sweep.store`):
    the batch is solved in blocks of ``store_every`` members (default: 64, or 8 per
    worker thread of a Dask cluster), each written as a shard when it is done, so a
    sweep that is killed keeps every finished block. resume=True reads the members
    already in ``store`` (a store of the same sweep: the same problem, members, starts
    and solver options, else :class:`jrider.sweep.store.StoreError`, with nothing
    touched) and solves only the others (``.resumed`` counts those read). With x0=
    "coarse" the coarse stage keeps its own store in ``store/coarse``; the exchange runs
    after the stored members, on all of them, and is not stored.
    """
    prob, nlp, base = resolve(problem)
    rounds = _ex.rounds_of(exchange)
    if rounds:
        _check_exchange(prob, postures=postures, models=models, saddles=saddles, overrides=overrides)
    if store is None and resume:
        raise ValueError("resume=True needs the store to resume from (store=PATH)")
    first = None
    if isinstance(x0, str):
        first, x0 = _coarse_stage(prob, x0, dict(
            weights=weights, postures=postures, models=models, saddles=saddles, chunk=chunk,
            options=options, progress=progress, overrides=overrides, mesh=mesh,
            schedule=schedule, client=client, resume=resume, store_every=store_every,
            store=None if store is None else os.path.join(str(store), "coarse")))
    batch = prepare_batch(problem, weights=weights, postures=postures, models=models,
                          saddles=saddles, overrides=overrides, x0=x0)
    run_kw = dict(chunk=chunk, options=options, mesh=mesh, schedule=schedule, client=client,
                  warm_start=warm_start_flag(warm_start))
    resumed = 0
    if store is None:
        run = run_batch(problem, batch.varied, batch.x0, progress=progress, **run_kw)
    else:
        run, resumed = _stored_run(problem, batch, progress, run_kw, store=str(store),
                                   resume=resume, every=store_every)
    report = None
    if rounds:
        run, report = _exchange_stage(problem, base, batch.varied, run, rounds, options, mesh, client)
    return _sweep_result(base, batch, run, first, report)._replace(resumed=resumed, reruns=run.reruns)


# ----------------------------------------------------------------- a stored sweep
STORE_EVERY = 64


def _store_every(every, client) -> int:
    if every is not None:
        if int(every) < 1:
            raise ValueError(f"store_every must be >= 1 member, got {every}")
        return int(every)
    if client is None:
        return STORE_EVERY
    from jrider.sweep import cluster
    return max(STORE_EVERY, 8 * cluster.worker_threads(client))


def _stored_run(problem, batch: Batch, progress, run_kw: dict, *, store: str, resume: bool,
                every) -> tuple:
    """(BatchRun of every member, members read from the store): the members missing from
    ``store`` solved in blocks, each block written to it as soon as it is done."""
    prob, nlp, base = resolve(problem)
    B = batch.size
    every = _store_every(every, run_kw["client"])
    # the schedule of the whole batch ("auto" picks worker processes by its size), not of a block
    mesh = _sh.batch_mesh() if run_kw["mesh"] is None else run_kw["mesh"]
    run_kw = dict(run_kw, mesh=mesh, schedule=_schedule_of(run_kw["schedule"], run_kw["chunk"], mesh, B,
                                                           run_kw["client"]))
    options = run_kw["options"] or SolverOptions()
    fp = _store.fingerprint(prob, nlp, base, batch.varied, batch.x0, options, run_kw["warm_start"])
    st = _store.Store(store, fp, B, with_terms=prob is not None).open(resume=resume)
    kept = st.load()
    missing = np.setdiff1d(np.arange(B), kept.members)
    parts = [] if kept.outputs is None else [(kept.members, kept.outputs)]
    runs = []
    for block in (np.array_split(missing, -(-missing.size // every)) if missing.size else []):
        done_before = B - missing.size + sum(r[0].size for r in runs)
        prog = None if progress is None else (
            lambda done, _b, dt, d0=done_before: progress(d0 + done, B, dt))
        out = run_batch(problem, _members.take(batch.varied, block), batch.x0[block],
                        progress=prog, **run_kw)
        outputs = (out.solution, out.terms, out.raw_terms)
        st.write(block, outputs)
        parts.append((block, outputs))
        runs.append((block, out))
    return _merged_run(parts, [r for _, r in runs], run_kw, B), int(kept.members.size)


def _merged_run(parts, runs, run_kw, B) -> BatchRun:
    """One BatchRun of the stored and solved parts [(members, outputs)], in member order."""
    idx = np.concatenate([m for m, _ in parts])
    sol, terms, raw = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs)[np.argsort(idx)],
                                             *[o for _, o in parts])
    if runs:
        last = runs[-1]
        return BatchRun(sol, terms, raw, last.chunk, last.n_devices,
                        sum(r.compile_seconds for r in runs), sum(r.solve_seconds for r in runs),
                        last.schedule, sum(r.reruns for r in runs))
    schedule = run_kw["schedule"] if run_kw["client"] is None else "dask"
    return BatchRun(sol, terms, raw, int(run_kw["chunk"] or 0), 1, 0.0, 0.0, schedule, 0)


def _sweep_result(base: ProblemParams, batch: Batch, run: BatchRun, coarse, report) -> SweepResult:
    used = base.replace(**{k: (v if k in ("model", "saddle") else np.asarray(v))
                           for k, v in batch.varied.items()})
    return SweepResult(solution=run.solution, status=status_names(run.solution.status), params=used,
                       varied=tuple(batch.varied), x0=batch.x0, terms=run.terms,
                       raw_terms=run.raw_terms, chunk=run.chunk, n_devices=run.n_devices,
                       compile_seconds=run.compile_seconds, solve_seconds=run.solve_seconds,
                       coarse=coarse, schedule=run.schedule, exchange=report)


def _check_exchange(prob, **others):
    """sweep(exchange=...) needs a Problem (its cost terms) and members that differ in
    their weights alone (so that they share every constraint)."""
    if prob is None:
        raise TypeError("exchange needs a jrider Problem (its cost terms), not a bare NLP")
    given = [k for k, v in others.items() if v is not None and not (k == "overrides" and not v)]
    if given:
        raise ValueError(f"exchange needs members that differ only in their weights (and "
                         f"starts), so that they share the constraints; this sweep also "
                         f"varies {', '.join(given)}")


def _exchange_stage(problem, base, varied, run: BatchRun, rounds: int, options, mesh, client=None):
    """(run with the exchange's results and times added, the ExchangeReport)."""
    tol = max(1e-6, (options or SolverOptions()).tol_feasibility)
    resolver = _exchange_resolver(problem, varied, chunk=None if client is not None else run.chunk,
                                  options=options, mesh=mesh, schedule=run.schedule, client=client)
    sol, terms, raw, report = _ex.exchange(
        varied.get("weights", np.asarray(base.weights)), run.solution, run.terms, run.raw_terms,
        rounds=rounds, resolve=resolver, usable=lambda s: _usable(s, tol), status_names=status_names)
    return run._replace(solution=sol, terms=terms, raw_terms=raw,
                        compile_seconds=run.compile_seconds + report.compile_seconds,
                        solve_seconds=run.solve_seconds + report.solve_seconds), report


def _exchange_resolver(problem, batched, *, chunk, options, mesh, schedule, client=None):
    """resolve(members, starts) for the exchange: those members solved from those starts
    by the first pass's schedule and chunk (workers, or slots: the same compiled program;
    fewer members than slots leave slots empty or padded)."""
    def resolve_members(members, starts):
        out = run_batch(problem, _members.take(batched, members), starts, chunk=chunk,
                        options=options, mesh=mesh, schedule=schedule, client=client)
        return StageResult(out.solution, out.terms, out.raw_terms, out.compile_seconds,
                           out.solve_seconds)

    return resolve_members


def _usable(sol, tol: float = 1e-6) -> np.ndarray:
    """(B,) bool: CONVERGED and feasible (max violation <= tol, the larger of 1e-6 and the
    solver's feasibility tolerance): fit to donate and to keep."""
    return (np.asarray(sol.status) == Status.CONVERGED) & _members.feasible(sol.max_violation, tol)


def _coarse_stage(prob, kind, kwargs):
    """(the coarse sweep's SweepResult, (B, n) starts) for sweep(..., x0="coarse")."""
    if kind != "coarse":
        raise ValueError(f"x0 must be an array of starts or 'coarse', not {kind!r}")
    if prob is None:
        raise TypeError("x0='coarse' needs a jrider Problem, not a bare NLP")
    if prob.spec.n_pieces <= COARSE_PIECES:
        raise ValueError(f"x0='coarse' needs a problem with more than {COARSE_PIECES} "
                         f"pieces, this one has {prob.spec.n_pieces}")
    coarse = prob.with_pieces(COARSE_PIECES)
    first = sweep(coarse, **kwargs)
    return first, projected(coarse, first.solution.params, first.params, prob)


def member_angles(problem: Problem, result: SweepResult, times) -> np.ndarray:
    """Joint angles theta (B, T, 10) [rad] of every member at ``times`` (T,) [s]."""
    t = np.asarray(times, dtype=np.float64)
    varied = {f: getattr(result.params, f) for f in result.varied}
    fn = jax.jit(jax.vmap(lambda a, v, base: problem.evaluate(a, t, base.replace(**v)).theta,
                          in_axes=(0, 0, None)))
    return np.asarray(fn(jnp.asarray(result.solution.params), varied, problem.params))
