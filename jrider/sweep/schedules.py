"""How a sweep lays its members over the hardware (see :func:`jrider.sweep.sweep`).

    "processes"  worker processes pinned to a core each, each solving the next member with
                 the single-member solve compiled once here (:mod:`jrider.sweep.processes`)
    "queue"      the same in host threads of this process
    "refill"     vmapped slots sharded over the mesh, advanced one round at a time; a
                 member that finishes hands its slot to the next one
    "chunks"     static vmapped chunks, each run to the end of its slowest member
    "dask"       the queue's single-member program on the workers of a Dask cluster
                 (:mod:`jrider.sweep.cluster`), a few members a task

A queue keeps every core busy on a CPU, where a vmapped batch has no spare vector width
to fill and costs more per member than one-by-one solves; worker processes beat threads
there because each has its own XLA thread pool. The refill slots keep an accelerator's
batch full when members need different numbers of rounds.

Each schedule runs one stage (one solver method) on a :class:`Job` and returns a
:class:`StageResult`, host numpy, in member order.
"""
from __future__ import annotations

import os
import time
import warnings
from typing import Any, Callable, NamedTuple, Optional

import jax
import numpy as np
from threadpoolctl import threadpool_limits

from jrider.solver import Solution
from jrider.sweep import compiled as _cc
from jrider.sweep import members as _members
from jrider.sweep import processes as _proc
from jrider.sweep import sharding as _sh

#: the schedules of :func:`jrider.sweep.sweep` ("auto" resolves to one of the others:
#: :func:`resolve_schedule`)
SCHEDULES = ("auto", "processes", "queue", "refill", "chunks", "dask")
#: "auto" runs a CPU sweep of at least this many members in worker processes: starting
#: them and loading the program into them costs seconds once per process, which their
#: faster members repay over a batch of about this size
PROCESSES_FROM = 128
#: default chunk on accelerators: members solved at once (rounded up to a multiple of
#: the devices); on CPUs the default is one member per device (see default_chunk)
DEFAULT_CHUNK = 256


class Job(NamedTuple):
    """One stage's members: problem (a Problem, or None for a bare NLP), its nlp and base
    params, varied {field: (B, ...)}, starts x0 (B, n), solver options, the mesh,
    progress(done, B, seconds) or None, and warm: every solve's warm_start."""

    problem: Any
    nlp: Any
    base: Any
    varied: dict
    x0: np.ndarray
    options: Any
    mesh: Any
    progress: Optional[Callable[[int, int, float], None]]
    warm: bool = False

    @property
    def size(self) -> int:
        return int(self.x0.shape[0])

    @property
    def keys(self) -> tuple:
        return tuple(self.varied)


class StageResult(NamedTuple):
    """One stage's Solution (batched), terms and raw_terms (B, 12) or None, compile and
    solve seconds."""

    solution: Solution
    terms: Optional[np.ndarray]
    raw_terms: Optional[np.ndarray]
    compile_seconds: float
    solve_seconds: float


# ----------------------------------------------------------------- defaults
def resolve_schedule(schedule: str, chunk: Optional[int], mesh, n_members: Optional[int] = None) -> str:
    """The schedule "auto" stands for. On the CPUs of this process without ``chunk``:
    "processes" for ``n_members`` >= PROCESSES_FROM where the platform pins processes
    to cores (Linux) and this process may use more than one core, else "queue".
    Otherwise (accelerators, several hosts, or a chunk to batch) "refill"."""
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {', '.join(map(repr, SCHEDULES))}, not {schedule!r}")
    if schedule != "auto":
        return schedule
    local_cpus = jax.process_count() == 1 and all(d.platform == "cpu" for d in mesh.devices.flat)
    if not local_cpus or chunk is not None:
        return "refill"
    many = n_members is not None and n_members >= PROCESSES_FROM
    return "processes" if many and _proc.available() and default_workers() > 1 else "queue"


def default_workers() -> int:
    """Worker threads of the "queue" schedule when ``chunk`` is not given: the CPU cores
    this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:                      # not on Linux
        return max(1, os.cpu_count() or 1)


def default_chunk(B: int, mesh) -> int:
    """Members solved at once when ``chunk`` is not given: one per device when the mesh
    is made of CPUs (a vmapped batch there costs more per member than one-by-one solves:
    it has no spare vector width to fill), min(B, DEFAULT_CHUNK) on accelerators."""
    if all(d.platform == "cpu" for d in mesh.devices.flat):
        return _sh.n_devices(mesh)
    return min(B, DEFAULT_CHUNK)


class _Progress:
    """Calls progress(done, B, seconds since the last call) as members finish."""

    def __init__(self, progress, B: int, t_last: float):
        self.progress, self.B, self.done, self.t_last = progress, B, 0, t_last

    def add(self, n: int) -> None:
        self.done += n
        if self.progress is not None:
            t = time.perf_counter()
            self.progress(self.done, self.B, t - self.t_last)
            self.t_last = t


def _concatenated(outs):
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)


def chunk_indices(B: int, C: int):
    """(member indices (C,), members kept) for each chunk of C: the last one padded with
    copies of the last member, so it reuses the compiled code."""
    for start in range(0, B, C):
        yield np.minimum(np.arange(start, start + C), B - 1), min(C, B - start)


# ----------------------------------------------------------------- "chunks"
def run_chunks(job: Job, chunk: int, count=None) -> StageResult:
    """Static chunks of ``chunk`` members, each run to the end of its slowest member.
    count(out) -> members of a chunk that progress reports as done (default: all);
    progress gets each chunk's solve time."""
    B, mesh = job.size, job.mesh
    fn, store = _cc.chunk_function(job.problem, job.nlp, job.options, mesh, job.keys)
    base_dev = _sh.replicate(job.base, mesh)
    warm_dev = _sh.replicate(np.asarray(job.warm), mesh)
    outs, compile_s, solve_s, n_done = [], 0.0, 0.0, 0
    for idx, keep in chunk_indices(B, chunk):
        xs = _sh.shard_leading(job.x0[idx], mesh)
        vs = _sh.shard_leading(_members.take(job.varied, idx), mesh)
        exe, dt = _cc.compiled(fn, store, (xs, vs, base_dev, warm_dev))
        compile_s += dt
        t = time.perf_counter()
        out = jax.tree_util.tree_map(lambda v: v[:keep], _sh.gather(exe(xs, vs, base_dev, warm_dev)))
        outs.append(out)
        dt = time.perf_counter() - t
        solve_s += dt
        n_done += keep if count is None else count(out)
        if job.progress is not None:
            job.progress(n_done, B, dt)
    sol, terms, raw = _concatenated(outs)
    return StageResult(sol, terms, raw, compile_s, solve_s)


# ----------------------------------------------------------------- "queue", "processes"
def _serialised(store: dict, exe, compile_s: float, keep_error: bool = False):
    """blob_fn() -> the executable serialised for worker processes (once per executable,
    kept in ``store``), or NotSerialisable (with the compile time so far) if XLA cannot
    serialise it (keep_error: only remember that). An executable loaded from JAX's
    persistent compilation cache is compiled again without it for its bytes (the bytes
    of a loaded one lack some of its functions)."""
    key = ("blob", id(exe))
    if key not in store:
        source = exe
        if _cc.loaded_from_cache(store, exe):
            source, _ = _cc.compiled_afresh(store, exe)
        try:
            store[key] = _proc.serialise(source)
        except _proc.NotSerialisable as e:
            store[key] = e
    if isinstance(store[key], Exception) and not keep_error:
        raise _proc.NotSerialisable(str(store[key]), compile_s)
    return lambda: store[key]


def run_queue(job: Job, workers: int, count=None, engine: Optional[Callable] = None) -> StageResult:
    """A work queue: ``workers`` host threads, each taking the next member and solving it
    with one compiled single-member solve, until the batch is done. No member waits for
    another, as members in a static chunk or a lockstep device mesh do. engine: None
    (threads), or engine(workers, key, blob_fn, fixed, items, on_result) -> setup seconds,
    which runs the serialised program elsewhere (worker processes pinned to one core each,
    :func:`jrider.sweep.processes.run_members`; a Dask cluster,
    :func:`jrider.sweep.cluster.run_members`); compile_seconds then includes that setup.
    count(out) -> 1 if progress reports the member as done (default: all)."""
    B = job.size
    fn, store = _cc.queue_function(job.problem, job.nlp, job.options, job.mesh, job.keys)
    dev = job.mesh.devices.flat[0]
    put = lambda tree: jax.device_put(tree, dev)
    fixed = (job.base, np.asarray(job.warm))
    fixed_dev = put(fixed)
    host = lambda i: (job.x0[i], _members.take(job.varied, i))
    member = lambda i: put(host(i))
    exe, compile_s = _cc.compiled(fn, store, member(0) + fixed_dev)
    if compile_s > 0.0 and not _cc.loaded_from_cache(store, exe):
        # XLA serialises a CPU executable only before its first run (after it, a program
        # with a sort reports "`LessThan` is not serializable"): serialise it now, for
        # this call's or a later call's worker processes or cluster
        t = time.perf_counter()
        _serialised(store, exe, compile_s, keep_error=True)
        compile_s += time.perf_counter() - t
    outs: list = [None] * B
    t0 = time.perf_counter()
    report = _Progress(job.progress, B, t0)

    def done(i, out):
        outs[i] = out
        report.add(1 if count is None else count(jax.tree_util.tree_map(lambda v: np.asarray(v)[None], out)))

    if engine is not None:
        t = time.perf_counter()
        blob = _serialised(store, exe, compile_s)      # compiles afresh a program from the cache
        setup = time.perf_counter() - t
        setup += engine(workers, ("jrider", id(exe)), blob, jax.device_get(fixed),
                        [host(i) for i in range(B)], done)
        compile_s += setup
        t0 += setup
    else:
        from concurrent.futures import ThreadPoolExecutor, as_completed

        def solve_one(i):
            return i, jax.device_get(exe(*member(i), *fixed_dev))

        pool = ThreadPoolExecutor(max_workers=workers)
        # one BLAS thread per worker thread: the LAPACK calls of concurrent members (the
        # solver's SVD and Cholesky factors) otherwise queue for OpenBLAS's one pool
        # (benchmarks/results/multistart.json: 32 starts in about half the time)
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                for fut in as_completed([pool.submit(solve_one, i) for i in range(B)]):
                    done(*fut.result())
        finally:                # interrupted: the members not yet started are dropped
            pool.shutdown(wait=True, cancel_futures=True)
    sol, terms, raw = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *outs)
    return StageResult(sol, terms, raw, compile_s, time.perf_counter() - t0)


class QueueStage:
    """A stage on the queue: in worker processes (schedule "processes"), threads
    ("queue") or the workers of a Dask cluster ("dask", with ``client``). A program that
    worker processes cannot load (XLA cannot serialise every CPU program) runs in threads
    instead, with a warning, and ``schedule`` becomes "queue" for the next stage and the
    result; on a Dask cluster that is an error. reruns: runs of Dask tasks again
    (their worker was lost), over the stages run."""

    def __init__(self, schedule: str, client=None):
        self.schedule, self.client, self.reruns = schedule, client, 0

    def __call__(self, job: Job, workers: int, count=None) -> StageResult:
        if self.schedule == "queue":
            return run_queue(job, workers, count)
        if self.schedule == "dask":
            try:
                return run_queue(job, workers, count, engine=self._on_cluster)
            except _proc.NotSerialisable as e:
                raise RuntimeError(f"jrider.sweep: the compiled solve cannot be serialised for "
                                   f"the Dask workers ({e})") from None
        try:
            return run_queue(job, workers, count, engine=_proc.run_members)
        except _proc.NotSerialisable as e:
            warnings.warn(f"jrider.sweep: the compiled solve cannot be loaded by worker "
                          f"processes ({e}); solving the members in threads "
                          f"(schedule 'queue') instead", RuntimeWarning, stacklevel=5)
            self.schedule = "queue"
            out = run_queue(job, workers, count)
            return out._replace(compile_seconds=out.compile_seconds + e.compile_seconds)

    def _on_cluster(self, workers, key, blob_fn, fixed, items, on_result) -> float:
        from jrider.sweep import cluster
        run = cluster.run_members(self.client, key, blob_fn, fixed, items, on_result)
        self.reruns += run.reruns
        return run.setup_seconds


# ----------------------------------------------------------------- "refill"
class _Slots:
    """The refill scheduler's slots: member (C,) the member in each slot (-1: empty),
    varied_host / varied their varied fields (host, sharded), carry the solves' state,
    next the next member to start."""

    def __init__(self, job: Job, C: int, call: _cc.Calls, base_dev):
        self.job, self.C, self.call, self.base_dev = job, C, call, base_dev
        B = job.size
        self.member = np.arange(C)
        self.member[self.member >= B] = -1
        idx = np.maximum(self.member, 0)
        self.varied_host = _members.take(job.varied, idx)
        self.varied = _sh.shard_leading(self.varied_host, job.mesh)
        carry = call("start", _sh.shard_leading(job.x0[idx], job.mesh), self.varied, base_dev)
        if np.any(self.member < 0):                 # empty slots: frozen from the start
            st = carry.state
            carry = carry._replace(state=st._replace(
                done=_sh.shard_leading(self.member < 0, job.mesh) | st.done))
        self.carry, self.next = carry, min(B, C)

    def advance(self) -> np.ndarray:
        """One round of every slot; returns the slots whose members finished in it."""
        self.carry = self.call("advance", self.carry, self.varied, self.base_dev)
        done = _sh.gather(self.carry.state.done)
        return np.flatnonzero(done & (self.member >= 0))

    def collect(self, leaving, sols: list) -> None:
        """The solutions of the members in the slots ``leaving`` into sols; they empty."""
        sol = _sh.gather(self.carry.solution)
        for s_ in leaving:
            sols[self.member[s_]] = jax.tree_util.tree_map(lambda v: v[s_], sol)
        self.member[leaving] = -1

    def refill(self) -> None:
        """The next members of the batch into the empty slots (as many as remain)."""
        job, C, B = self.job, self.C, self.job.size
        if self.next >= B:
            return
        free = np.flatnonzero(self.member < 0)[:B - self.next]
        self.member[free] = np.arange(self.next, self.next + free.size)
        self.next += free.size
        idx = np.maximum(self.member, 0)
        mask = np.zeros(C, bool)
        mask[free] = True
        self.varied_host = jax.tree_util.tree_map(lambda cur, new: np.where(
            mask.reshape((C,) + (1,) * (np.ndim(cur) - 1)), new, cur),
            self.varied_host, _members.take(job.varied, idx))
        self.varied = _sh.shard_leading(self.varied_host, job.mesh)
        new = self.call("start", _sh.shard_leading(job.x0[idx], job.mesh), self.varied, self.base_dev)
        self.carry = self.call("merge", _sh.shard_leading(mask, job.mesh), new, self.carry)


def _slot_terms(job: Job, sol, C: int, call: _cc.Calls, base_dev):
    """(terms, raw_terms) of the solutions, C members at a time, or (None, None)."""
    if call.fns["terms"] is None:
        return None, None
    outs = []
    for idx, keep in chunk_indices(job.size, C):
        out = _sh.gather(call("terms", _sh.shard_leading(sol.params[idx], job.mesh),
                              _sh.shard_leading(_members.take(job.varied, idx), job.mesh), base_dev))
        outs.append(jax.tree_util.tree_map(lambda v: v[:keep], out))
    return _concatenated(outs)


def run_slots(job: Job, chunk: int) -> StageResult:
    """The refill scheduler: ``chunk`` slots; every round, finished members leave and the
    next members of the batch take their slots. progress after each round in which some
    member finished."""
    call = _cc.Calls(*_cc.slot_functions(job.problem, job.nlp, job.options, job.mesh, job.keys))
    base_dev = _sh.replicate(job.base, job.mesh)
    t0 = time.perf_counter()
    slots = _Slots(job, chunk, call, base_dev)
    sols: list = [None] * job.size
    report = _Progress(job.progress, job.size, time.perf_counter())
    while np.any(slots.member >= 0):
        leaving = slots.advance()
        if leaving.size == 0:
            continue
        slots.collect(leaving, sols)
        slots.refill()
        report.add(leaving.size)
    sol = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *sols)
    terms, raw = _slot_terms(job, sol, chunk, call, base_dev)
    return StageResult(sol, terms, raw, call.compile_seconds,
                       time.perf_counter() - t0 - call.compile_seconds)
