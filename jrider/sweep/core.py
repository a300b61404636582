"""Batched solves of :func:`jrider.solver.solve` over a batch of problem parameters
and/or starts: on CPUs a queue of single-member solves in worker processes pinned to a
core each (:mod:`jrider.sweep.processes`) or in host threads; on accelerators
``vmap`` over chunks (bounded memory, one compilation per chunk size), sharded over a 1-D
device mesh (see :mod:`jrider.sweep.sharding`).

    res = sweep(problem, weights=W)               # W (B, 12)
    res.solution.params  (B, n)    res.status  ('CONVERGED', 'INFEASIBLE', ...)
    res.terms  (B, 12) weighted cost terms      res.raw_terms (B, 12) unweighted integrals
"""
from __future__ import annotations

import dataclasses
import os
import time
import warnings
from typing import Any, Callable, Mapping, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jrider import solver as _solver
from jrider.physics import model as _model
from jrider.problem.core import TERM_NAMES, Problem, ProblemParams, check_params
from jrider.solver import Solution, SolverOptions, Status
from jrider.solver.nlp import NLP
from jrider.solver.result import decided
from jrider.sweep import exchange as _ex
from jrider.sweep import members as _members
from jrider.sweep import processes as _proc
from jrider.sweep import sharding as _sh

#: default chunk on accelerators: members solved at once (rounded up to a multiple of
#: the devices); on CPUs the default is one member per device (see default_chunk)
DEFAULT_CHUNK = 256
#: sweep keyword -> ProblemParams field
BATCH_FIELDS = {"weights": "weights", "postures": "posture", "models": "model", "saddles": "saddle"}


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
        return sol, _member_params(self.params, self.varied, i)


# ----------------------------------------------------------------- validation
def _member_params(params: ProblemParams, varied, i: int) -> ProblemParams:
    return params.replace(**{f: jax.tree_util.tree_map(lambda x: x[i], getattr(params, f))
                             for f in varied})


def _as_batch_array(name, x, shape_tail) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != len(shape_tail) + 1 or arr.shape[1:] != tuple(shape_tail):
        raise ValueError(f"{name} must have shape (B, {', '.join(map(str, shape_tail))}), "
                         f"got {arr.shape}")
    bad = ~np.isfinite(arr.reshape(arr.shape[0], -1))
    if bad.any():
        i, k = (int(v) for v in np.argwhere(bad)[0])
        raise ValueError(f"{name}: member {i} has a non-finite entry (index {k}: {arr.reshape(arr.shape[0], -1)[i, k]})")
    return arr


def _stack_pytrees(name, items, like):
    """A batched pytree from a sequence of pytrees, or a pytree whose leaves already have
    a leading batch axis."""
    if isinstance(items, (list, tuple)):
        items = list(items)
        if not items:
            raise ValueError(f"{name} is empty")
        ref = jax.tree_util.tree_structure(like)
        for i, it in enumerate(items):
            if jax.tree_util.tree_structure(it) != ref:
                raise ValueError(f"{name}: member {i} has a different structure from the "
                                 f"problem's ({type(it).__name__}); members must share one kind")
        stacked = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x, np.float64) for x in xs]), *items)
    else:
        if jax.tree_util.tree_structure(items) != jax.tree_util.tree_structure(like):
            raise ValueError(f"{name} must be a sequence of {type(like).__name__} or one with batched leaves")
        stacked = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), items)
    leaves_b = jax.tree_util.tree_leaves_with_path(stacked)
    leaves_1 = jax.tree_util.tree_leaves(like)
    sizes = set()
    for (path, x), ref in zip(leaves_b, leaves_1):
        if x.shape[1:] != np.shape(ref):
            raise ValueError(f"{name}{jax.tree_util.keystr(path)} must have shape (B, "
                             f"{', '.join(map(str, np.shape(ref)))}), got {x.shape}")
        sizes.add(x.shape[0])
        bad = ~np.isfinite(x.reshape(x.shape[0], -1))
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            raise ValueError(f"{name}: member {i} has a non-finite {jax.tree_util.keystr(path)}")
    if len(sizes) != 1:
        raise ValueError(f"{name}: leaves disagree on the batch size: {sorted(sizes)}")
    return stacked


def _check_weights(W):
    neg = W < 0
    if neg.any():
        i, k = (int(v) for v in np.argwhere(neg)[0])
        raise ValueError(f"weights: member {i} has weight {k} ({TERM_NAMES[k]}) = {W[i, k]} < 0")


def _check_postures(P, limits):
    lo, hi = limits[..., 0], limits[..., 1]
    out = (P < lo) | (P > hi)
    if out.any():
        i, j = (int(v) for v in np.argwhere(out)[0])
        lo_ij = np.broadcast_to(lo, P.shape)[i, j]
        hi_ij = np.broadcast_to(hi, P.shape)[i, j]
        raise ValueError(
            f"postures: member {i}, joint {_model.JOINT_NAMES[j]} = {np.rad2deg(P[i, j]):.3f} deg "
            f"is outside its limits [{np.rad2deg(lo_ij):.1f}, {np.rad2deg(hi_ij):.1f}] deg")


def _resolve(problem):
    if isinstance(problem, Problem):
        return problem, problem.nlp, problem.params
    if isinstance(problem, NLP):
        return None, problem, problem.params
    raise TypeError(f"expected a jrider Problem or NLP, got {type(problem).__name__}")


def prepare_batch(problem, *, weights=None, postures=None, models=None, saddles=None,
                  overrides: Optional[Mapping[str, Any]] = None, x0=None):
    """Validate and stack the batch inputs. Returns (batched: {field: (B, ...) numpy or
    batched pytree}, x0 (B, n), B). Errors name the offending member."""
    _, nlp, base = _resolve(problem)
    if not isinstance(base, ProblemParams):
        raise TypeError("sweep needs a problem whose params are ProblemParams")
    batched = {}
    if weights is not None:
        W = _as_batch_array("weights", weights, (12,))
        _check_weights(W)
        batched["weights"] = W
    for name, value in (overrides or {}).items():
        if name not in {f.name for f in dataclasses.fields(ProblemParams)}:
            raise ValueError(f"unknown ProblemParams field {name!r} in overrides")
        if name in batched or (name == "posture" and postures is not None) or \
                (name == "model" and models is not None) or (name == "saddle" and saddles is not None):
            raise ValueError(f"{name} given twice")
        like = getattr(base, name)
        if name in ("model", "saddle"):
            batched[name] = _stack_pytrees(name, value, like)
        else:
            batched[name] = _as_batch_array(name, value, np.shape(like))
    if postures is not None:
        batched["posture"] = _as_batch_array("postures", postures, (10,))
    if models is not None:
        batched["model"] = _stack_pytrees("models", models, base.model)
    if saddles is not None:
        batched["saddle"] = _stack_pytrees("saddles", saddles, base.saddle)

    sizes = {k: jax.tree_util.tree_leaves(v)[0].shape[0] for k, v in batched.items()}
    n = nlp.n_params
    if x0 is not None:
        x0 = np.asarray(x0, dtype=np.float64)
        if x0.shape == (n,):
            x0 = x0[None]
        else:
            x0 = _as_batch_array("x0", x0, (n,))
            sizes["x0"] = x0.shape[0]
        if not np.all(np.isfinite(x0)):
            raise ValueError("x0 has non-finite entries")
    if len(set(sizes.values())) > 1:
        raise ValueError(f"batch sizes disagree: {sizes}")
    B = next(iter(sizes.values())) if sizes else 1
    if B < 1:
        raise ValueError("empty batch")
    x0 = np.zeros((B, n)) if x0 is None else np.broadcast_to(x0, (B, n)).copy()

    if "weights" in batched:
        pass
    if "posture" in batched:
        lim = np.asarray(batched.get("angle_limits", base.angle_limits))
        _check_postures(batched["posture"], lim)
    # Everything else, member by member, with the problem's own checks.
    if set(batched) - {"weights", "model", "saddle"}:
        for i in range(B):
            try:
                check_params(_member_params(base.replace(**batched), tuple(batched), i))
            except ValueError as e:
                raise ValueError(f"member {i}: {e}") from None
    return batched, x0, B


# ----------------------------------------------------------------- compiled chunks
_CACHE: dict = {}


def _cached(kind, problem, nlp, options, mesh, keys, build):
    """(functions, AOT store) for one problem structure, options, mesh and set of varied
    fields, built once per process by ``build()``."""
    key = (kind, id(nlp), options, tuple(sorted(keys)), tuple(d.id for d in mesh.devices.flat),
           problem is not None)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is nlp:
        return hit[1], hit[2]
    entry = (nlp, build(), {})
    _CACHE[key] = entry
    return entry[1], entry[2]


def _mapped(mesh, f, n_batched, n_replicated=1):
    """jit(shard_map(vmap(f))) over the first n_batched arguments (leading axis split over
    the mesh), the others replicated. The output shardings are pinned: the refill pieces'
    outputs feed each other's compiled code, which is keyed by its inputs' shardings (left
    to XLA, a 1-device mesh gave P() for some leaves from one piece and P('batch') from
    another, and the advance step was compiled twice)."""
    spec, rep = _sh.batch_spec(), jax.sharding.PartitionSpec()
    return jax.jit(jax.shard_map(
        _block_map(f, n_batched, n_replicated), mesh=mesh,
        in_specs=(spec,) * n_batched + (rep,) * n_replicated, out_specs=spec,
        check_vma=False), out_shardings=jax.sharding.NamedSharding(mesh, spec))


def _block_map(f, n_batched, n_replicated):
    """vmap(f) over a device's block, or f itself on its one member when the block has
    one (chunk = devices, the CPU default): unbatched, every lax.cond in the solvers stays
    a branch, where under vmap it is a select that computes both sides (the interior
    point's feasibility restoration and end-point certificate at every iteration)."""
    vf = jax.vmap(f, in_axes=(0,) * n_batched + (None,) * n_replicated)

    def g(*args):
        leaves = jax.tree_util.tree_leaves(args[:n_batched])
        if not leaves or leaves[0].shape[0] != 1:
            return vf(*args)
        first = jax.tree_util.tree_map(lambda v: v[0], args[:n_batched])
        out = f(*first, *args[n_batched:])
        return jax.tree_util.tree_map(lambda v: v[None], out)

    return g


def _member_terms(problem, a, p):
    """(weighted cost terms, the same integrals with unit weights) of one member."""
    return problem.cost_terms(a, p), problem.cost_terms(a, p.replace(weights=jnp.ones(12)))


def _chunk_indices(B: int, C: int):
    """(member indices (C,), members kept) for each chunk of C: the last one padded with
    copies of the last member, so it reuses the compiled code."""
    for start in range(0, B, C):
        yield np.minimum(np.arange(start, start + C), B - 1), min(C, B - start)


def _member_function(problem, nlp, options):
    """one(x0 (n,), varied, base) -> (Solution, weighted terms, unit-weight terms) of one
    member (terms None for a bare NLP)."""
    def one(x0, varied, base):
        p = base.replace(**varied)
        sol = _solver.solve(nlp, x0=x0, params=p, options=options)
        if problem is None:
            return sol, None, None
        return (sol,) + _member_terms(problem, sol.params, p)

    return one


def _chunk_function(problem, nlp, options, mesh, keys):
    """jit(shard_map(vmap(solve))) for one problem structure and set of varied fields."""
    one = _member_function(problem, nlp, options)
    return _cached("chunks", problem, nlp, options, mesh, keys, lambda: _mapped(mesh, one, 2))


def _queue_function(problem, nlp, options, mesh, keys):
    """jit(solve) of one member, for :func:`_run_queue` (cached like _chunk_function)."""
    one = _member_function(problem, nlp, options)
    return _cached("queue", problem, nlp, options, mesh, keys, lambda: jax.jit(one))


def _run_queue(prob, nlp, base, batched, x0, workers, options, mesh, progress, count=None,
               processes=False):
    """A work queue: ``workers`` host threads (or, ``processes``, worker processes pinned
    to one core each: :mod:`jrider.sweep.processes`), each taking the next member and
    solving it with one compiled single-member solve, until the batch is done. XLA's CPU
    runtime runs concurrent calls of one executable side by side (two threads on a
    2-core CPU: 1.8x the solutions per second of one, fifteenth session; two pinned
    processes: 1.4-1.6x the two threads, sixteenth session), and no member waits for
    another, as members in a static chunk or a lockstep device mesh do. Returns
    (Solution, terms, raw, compile_s, solve_s), host numpy, in member order; with
    processes compile_s includes starting the workers and loading the program into
    them. count(out) -> 1 if progress reports the member as done (default: all)."""
    B = int(x0.shape[0])
    fn, store = _queue_function(prob, nlp, options, mesh, tuple(batched))
    dev = mesh.devices.flat[0]
    put = lambda tree: jax.device_put(tree, dev)
    base_dev = put(base)
    host = lambda i: (x0[i], _members.take(batched, i))
    member = lambda i: put(host(i))
    exe, compile_s = _compiled(fn, store, member(0) + (base_dev,))
    outs: list = [None] * B
    t0 = t_last = time.perf_counter()
    n_done = 0

    def done(i, out):
        nonlocal n_done, t_last
        outs[i] = out
        n_done += 1 if count is None else count(jax.tree_util.tree_map(lambda v: np.asarray(v)[None], out))
        if progress is not None:
            t = time.perf_counter()
            progress(n_done, B, t - t_last)
            t_last = t

    if processes:
        key = ("blob", id(exe))
        if key not in store:
            try:
                store[key] = _proc.serialise(exe)
            except _proc.NotSerialisable as e:
                store[key] = e
        if isinstance(store[key], Exception):
            raise _proc.NotSerialisable(str(store[key]), compile_s)
        setup = _proc.run_members(workers, ("jrider", id(exe)), lambda: store[key],
                                  (jax.device_get(base),), [host(i) for i in range(B)], done)
        compile_s += setup
        t0 += setup
    else:
        from concurrent.futures import ThreadPoolExecutor, as_completed

        def solve_one(i):
            return i, jax.device_get(exe(*member(i), base_dev))

        with ThreadPoolExecutor(max_workers=workers) as pool:
            for fut in as_completed([pool.submit(solve_one, i) for i in range(B)]):
                done(*fut.result())
    sol, terms, raw = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *outs)
    return sol, terms, raw, compile_s, time.perf_counter() - t0


def _slot_functions(problem, nlp, options, mesh, keys):
    """The refill scheduler's compiled pieces, jit(shard_map(vmap(.))) over C slots, for one
    problem structure and set of varied fields (cached like :func:`_chunk_function`):

    start(x0 (C, n), varied, base) -> Carry     a solve that has not run yet, per slot
    advance(carry, varied, base) -> Carry       one more round of every unfinished slot
    merge(mask (C,), new, carry) -> Carry       slots where mask take new's carry
    terms(params (C, n), varied, base)          (weighted, unit-weight) cost terms, or None
    """
    from jrider.solver import outer as _outer

    def start(x0, varied, base):
        return _outer.solve_start(nlp, x0, base.replace(**varied), options)

    def advance(carry, varied, base):
        return _outer.solve_rounds(nlp, carry, base.replace(**varied), options, 1)

    def terms(a, varied, base):
        return _member_terms(problem, a, base.replace(**varied))

    def merge(take_new, new, old):
        return jax.tree_util.tree_map(lambda n, o: jnp.where(take_new, n, o), new, old)

    return _cached("slots", problem, nlp, options, mesh, keys, lambda: dict(
        start=_mapped(mesh, start, 2), advance=_mapped(mesh, advance, 2),
        merge=_mapped(mesh, merge, 3, 0),
        terms=None if problem is None else _mapped(mesh, terms, 2)))


def _run_slots(prob, nlp, base, batched, x0, chunk, options, mesh, progress):
    """The refill scheduler (see :func:`sweep`): ``chunk`` slots; every round, finished
    members leave and the next members of the batch take their slots. Returns
    (Solution, terms, raw, compile_s, solve_s), host numpy, in member order."""
    fns, store = _slot_functions(prob, nlp, options, mesh, tuple(batched))
    B, C = int(x0.shape[0]), chunk
    base_dev = _sh.replicate(base, mesh)
    compile_s = 0.0

    def call(name, *args):
        nonlocal compile_s
        exe, dt = _compiled(fns[name], store, args)
        compile_s += dt
        return exe(*args)

    t0 = time.perf_counter()
    member = np.arange(C)                       # slot -> member (-1: empty)
    member[member >= B] = -1
    idx = np.maximum(member, 0)
    vs_host = _members.take(batched, idx)
    vs = _sh.shard_leading(vs_host, mesh)
    carry = call("start", _sh.shard_leading(x0[idx], mesh), vs, base_dev)
    if np.any(member < 0):                      # empty slots: frozen from the start
        st = carry.state
        carry = carry._replace(state=st._replace(done=_sh.shard_leading(member < 0, mesh) | st.done))
    nxt, n_done = min(B, C), 0
    sols: list = [None] * B
    t_last = time.perf_counter()
    while np.any(member >= 0):
        carry = call("advance", carry, vs, base_dev)
        done = _sh.gather(carry.state.done)
        leaving = np.flatnonzero(done & (member >= 0))
        if leaving.size == 0:
            continue
        sol = _sh.gather(carry.solution)
        for s_ in leaving:
            sols[member[s_]] = jax.tree_util.tree_map(lambda v: v[s_], sol)
        member[leaving] = -1
        n_done += leaving.size
        if nxt < B:                              # refill the free slots
            free = np.flatnonzero(member < 0)[:B - nxt]
            member[free] = np.arange(nxt, nxt + free.size)
            nxt += free.size
            idx = np.maximum(member, 0)
            mask = np.zeros(C, bool)
            mask[free] = True
            vs_host = jax.tree_util.tree_map(lambda cur, new: np.where(
                mask.reshape((C,) + (1,) * (np.ndim(cur) - 1)), new, cur), vs_host, _members.take(batched, idx))
            vs = _sh.shard_leading(vs_host, mesh)
            new = call("start", _sh.shard_leading(x0[idx], mesh), vs, base_dev)
            carry = call("merge", _sh.shard_leading(mask, mesh), new, carry)
        if progress is not None:
            t = time.perf_counter()
            progress(n_done, B, t - t_last)
            t_last = t
    sol = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *sols)
    terms = raw = None
    if fns["terms"] is not None:
        outs = []
        for idx, keep in _chunk_indices(B, C):
            out = _sh.gather(call("terms", _sh.shard_leading(sol.params[idx], mesh),
                                  _sh.shard_leading(_members.take(batched, idx), mesh), base_dev))
            outs.append(jax.tree_util.tree_map(lambda v: v[:keep], out))
        terms, raw = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)
    solve_s = time.perf_counter() - t0 - compile_s
    return sol, terms, raw, compile_s, solve_s


def _compiled(fn, store, args):
    """AOT-compile ``fn`` for the shapes of ``args`` once; return (executable, seconds).
    The key names ``fn`` too: the refill pieces share a store, and "start" and "terms" take
    arguments of the same shapes."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    key = (id(fn), tree, tuple((np.shape(x), str(x.dtype), x.sharding) for x in leaves))
    if key in store:
        return store[key], 0.0
    t = time.perf_counter()
    exe = fn.lower(*args).compile()
    dt = time.perf_counter() - t
    store[key] = exe
    return exe, dt


#: the schedules of :func:`sweep` ("auto" resolves to one of the others: resolve_schedule)
SCHEDULES = ("auto", "processes", "queue", "refill", "chunks")


#: "auto" runs a CPU sweep of at least this many members in worker processes: starting
#: them and loading the program into them takes about 7 s once (2-core CPU, sixteenth
#: session), which the 1.4-1.6x faster members repay over about 150-170 members at 50
#: parameters (later calls in the process reuse the workers)
PROCESSES_FROM = 128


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


def run_batch(problem, batched, x0, *, chunk=None, options=None, mesh=None,
              progress: Optional[Callable[[int, int, float], None]] = None,
              schedule: str = "auto"):
    """Solve B members (x0 (B, n), batched {field: (B, ...)}) on the mesh, ``chunk`` at a
    time, by ``schedule`` (see :func:`sweep`). Returns (Solution, terms, raw_terms, chunk,
    n_devices, compile_s, solve_s, schedule), host numpy, in member order, padding
    dropped; chunk and n_devices as used ("processes", "queue": workers, 1 device),
    schedule as resolved. progress(done, B, seconds since the last call) is called whenever
    members finish ("processes", "queue": each member; "refill": after a round in which some did;
    "chunks": after each chunk)."""
    prob, nlp, base = _resolve(problem)
    options = SolverOptions() if options is None else options
    mesh = _sh.batch_mesh() if mesh is None else mesh
    B = int(x0.shape[0])
    schedule = resolve_schedule(schedule, chunk, mesh, B)
    used = [schedule]                # as run: _queue_stage may fall back to "queue"
    if schedule in ("queue", "processes"):
        if chunk is not None and int(chunk) < 1:
            raise ValueError(f"chunk (workers of the {schedule!r} schedule) must be >= 1, got {chunk}")
        if schedule == "processes" and not _proc.available():
            raise ValueError("schedule 'processes' needs a platform that pins processes to "
                             "cores (Linux); use 'queue'")
        chunk = default_workers() if chunk is None else int(chunk)
        nd = 1
        first = later = _queue_stage(used)
    else:
        nd = _sh.n_devices(mesh)
        chunk = _sh.round_chunk(default_chunk(B, mesh) if chunk is None else chunk, nd)
        first, later = _run_chunks, (_run_slots if schedule == "refill" else _run_chunks)
    method = options.method
    if method == "augmented_lagrangian":
        sol, terms, raw, c_s, s_s = later(prob, nlp, base, batched, x0, chunk, options, mesh,
                                          progress)
        return sol, terms, raw, chunk, nd, c_s, s_s, used[0]
    # the interior point on every member (refill: in chunks, it has no rounds to refill
    # between), then, for "auto", the augmented Lagrangian on the members it gave no verdict
    ip_opt = dataclasses.replace(options, method="interior")
    auto = method == "auto"
    sol, terms, raw, c_s, s_s = first(
        prob, nlp, base, batched, x0, chunk, ip_opt, mesh, progress,
        count=(lambda out: int(np.sum(decided(out[0].status)))) if auto else None)
    redo = np.flatnonzero(~decided(sol.status)) if auto else np.zeros(0, int)
    if redo.size:
        al_opt = dataclasses.replace(options, method="augmented_lagrangian")
        n_ok = B - redo.size
        sub = _members.take(batched, redo)
        sub_progress = None if progress is None else (
            lambda done, _b, dt: progress(n_ok + done, B, dt))
        out = later(prob, nlp, base, sub, x0[redo], chunk, al_opt, mesh, sub_progress)
        sol, terms, raw = _members.put((sol, terms, raw), redo, tuple(out[:3]))
        c_s, s_s = c_s + out[3], s_s + out[4]
    return sol, terms, raw, chunk, nd, c_s, s_s, used[0]


def _queue_stage(used: list):
    """A stage of run_batch: _run_queue in worker processes (used[0] == "processes") or
    threads. A program that worker processes cannot load (XLA cannot serialise every
    CPU program) runs in threads instead, with a warning, and used[0] becomes "queue"
    for the next stage and the result."""
    def stage(*args, **kw):
        if used[0] == "processes":
            try:
                return _run_queue(*args, processes=True, **kw)
            except _proc.NotSerialisable as e:
                warnings.warn(f"jrider.sweep: the compiled solve cannot be loaded by worker "
                              f"processes ({e}); solving the members in threads "
                              f"(schedule 'queue') instead", RuntimeWarning, stacklevel=4)
                used[0] = "queue"
                out = _run_queue(*args, **kw)
                return out[:3] + (out[3] + e.compile_seconds,) + out[4:]
        return _run_queue(*args, **kw)
    return stage


def _run_chunks(prob, nlp, base, batched, x0, chunk, options, mesh, progress, count=None):
    """Static chunks of ``chunk`` members, each run to the end of its slowest member.
    Returns (Solution, terms, raw, compile_s, solve_s), host numpy, in member order.
    count(out) -> members of a chunk that progress reports as done (default: all)."""
    B = int(x0.shape[0])
    fn, store = _chunk_function(prob, nlp, options, mesh, tuple(batched))
    base_dev = _sh.replicate(base, mesh)
    outs, compile_s, solve_s = [], 0.0, 0.0
    n_done = 0
    for idx, keep in _chunk_indices(B, chunk):
        xs = _sh.shard_leading(x0[idx], mesh)
        vs = _sh.shard_leading(_members.take(batched, idx), mesh)
        exe, dt = _compiled(fn, store, (xs, vs, base_dev))
        compile_s += dt
        t = time.perf_counter()
        out = _sh.gather(exe(xs, vs, base_dev))
        out = jax.tree_util.tree_map(lambda v: v[:keep], out)
        outs.append(out)
        dt = time.perf_counter() - t
        solve_s += dt
        n_done += keep if count is None else count(out)
        if progress is not None:
            progress(n_done, B, dt)
    sol, terms, raw = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)
    return sol, terms, raw, compile_s, solve_s


def default_chunk(B: int, mesh) -> int:
    """Members solved at once when ``chunk`` is not given: one per device when the mesh
    is made of CPUs, min(B, 256) on accelerators. On a CPU a vmapped batch costs more per
    member than the refill scheduler's one-by-one solves (trot n_p = 8, 8 log-uniform
    weightings, 2-core CPU, one run: 0.376 solutions/s at chunk 1, 0.265 at 2, 0.246 at
    4, same iterations): the batch has no spare vector width to fill there."""
    if all(d.platform == "cpu" for d in mesh.devices.flat):
        return _sh.n_devices(mesh)
    return min(B, DEFAULT_CHUNK)


def status_names(codes) -> tuple:
    return tuple(Status(int(c)).name for c in np.asarray(codes).ravel())


def sweep(problem, *, weights=None, postures=None, models=None, saddles=None, x0=None,
          chunk: Optional[int] = None, options: Optional[SolverOptions] = None,
          progress: Optional[Callable[[int, int, float], None]] = None,
          overrides: Optional[Mapping[str, Any]] = None, mesh=None,
          schedule: str = "auto", exchange=False) -> SweepResult:
    """Solve ``problem`` for a batch of parameters: on accelerators all members of a chunk
    in one compiled ``vmap``, sharded over the devices (:mod:`jrider.sweep.sharding`); on
    CPUs one compiled single-member solve per worker thread (``schedule``).

    weights (B, 12); postures (B, 10) rad; models: sequence of B RiderModel (same
    structure) or a RiderModel with batched leaves; saddles: likewise SaddleMotion;
    overrides: {ProblemParams field: (B, ...)} for any other field (e.g. torque_limits
    (B, 10) N m, angle_limits (B, 10, 2) rad). Fields not given are the problem's.
    x0: (n,) or (B, n) starts (default a = 0), or "coarse": each member's
    :func:`jrider.coarse_start`, from a sweep of the same members on the 4-piece problem
    first (its result in ``.coarse``; a Problem with more than 4 pieces only).

    schedule (how the members are laid over the hardware):
      "auto" (default): on the CPUs of this process when ``chunk`` is not given,
        "processes" for PROCESSES_FROM (128) members or more (on Linux, with more than
        one core to use), "queue" for fewer; else "refill" (accelerators, several
        hosts, or a chunk to batch on a CPU).
      "processes": ``chunk`` worker processes (default: the CPU cores this process may
        use), each pinned to one core and running the single-member solve compiled
        once here (:mod:`jrider.sweep.processes`), each taking the next member. The
        fastest on a CPU (2 cores: 1.4-1.6x the queue), the workers cost about 7 s to
        start and load the program, once per process. They stay alive for later
        calls, and close at exit.
      "queue": the same with ``chunk`` worker threads of this process, on the mesh's
        first device: no start-up cost, but the threads share XLA's thread pool.
      "refill": ``chunk`` slots (default :func:`default_chunk`: one per device on CPUs,
        min(B, 256) on accelerators, rounded up to a multiple of the device count),
        vmapped and sharded over the mesh; they advance one round (an outer iteration
        and its KKT-Newton try) at a time, and after each round the members that
        finished leave and the next ones take their slots, so a slow member holds up no
        one but itself (the augmented Lagrangian's stage; the interior point, which has
        no rounds, runs in static chunks).
      "chunks": each chunk of members runs to the end of its slowest member (the last
        chunk padded with copies of the last member, same compiled code).
    All give every member the same iterates as a single solve (up to rounding, as any
    vmap width). progress(done, B, seconds since the last call) whenever members finish.
    mesh: a 1-D ``"batch"`` mesh (default every device). Members are independent: a
    failed member has its own status.

    With ``options.method`` "auto" (the default) every member is first solved by the
    interior-point method; the members it gave no verdict (neither CONVERGED nor
    INFEASIBLE) are then solved by the augmented Lagrangian from their starts. So each
    member gets what a single :func:`jrider.solve` gives it. "interior" stops after the
    first stage; "augmented_lagrangian" runs only the second.

    exchange: False (default: each member is what a single solve from its start gives),
    True (:data:`jrider.sweep.exchange.DEFAULT_ROUNDS` rounds) or a number of rounds. For
    a sweep that varies only the weights (and the starts), a member whose local optimum
    is higher than another member's solution under its own weights (the same
    constraints, so that point is feasible for it), or that has no converged, feasible
    solution, is solved again from that solution, with the same schedule and chunk, and
    keeps the result if it CONVERGED feasible and lower
    (:mod:`jrider.sweep.exchange`; ``.exchange`` reports it). A lower optimum that no
    member found stays unfound.
    """
    prob, nlp, base = _resolve(problem)
    rounds = _ex.rounds_of(exchange)
    if rounds:
        _check_exchange(prob, postures=postures, models=models, saddles=saddles, overrides=overrides)
    first = None
    if isinstance(x0, str):
        first, x0 = _coarse_stage(prob, x0, dict(
            weights=weights, postures=postures, models=models, saddles=saddles, chunk=chunk,
            options=options, progress=progress, overrides=overrides, mesh=mesh,
            schedule=schedule))
    batched, x0, B = prepare_batch(problem, weights=weights, postures=postures, models=models,
                                   saddles=saddles, overrides=overrides, x0=x0)
    sol, terms, raw, chunk, nd, c_s, s_s, schedule = run_batch(
        problem, batched, x0, chunk=chunk, options=options, mesh=mesh, progress=progress,
        schedule=schedule)
    report = None
    if rounds:
        tol = max(1e-6, (options or SolverOptions()).tol_feasibility)
        sol, terms, raw, report = _ex.exchange(
            batched.get("weights", np.asarray(base.weights)), sol, terms, raw, rounds=rounds,
            resolve=_exchange_resolver(problem, batched, chunk=chunk, options=options, mesh=mesh,
                                       schedule=schedule),
            usable=lambda s: _usable(s, tol), status_names=status_names)
        c_s, s_s = c_s + report.compile_seconds, s_s + report.solve_seconds
    used = base.replace(**{k: (v if k in ("model", "saddle") else np.asarray(v)) for k, v in batched.items()})
    return SweepResult(solution=sol, status=status_names(sol.status), params=used,
                       varied=tuple(batched), x0=x0, terms=terms, raw_terms=raw, chunk=chunk,
                       n_devices=nd, compile_seconds=c_s, solve_seconds=s_s, coarse=first,
                       schedule=schedule, exchange=report)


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


def _exchange_resolver(problem, batched, *, chunk, options, mesh, schedule):
    """resolve(members, starts) for the exchange: those members solved from those starts
    by the first pass's schedule and chunk (workers, or slots: the same compiled program;
    fewer members than slots leave slots empty or padded)."""
    def resolve(members, starts):
        out = run_batch(problem, _members.take(batched, members), starts, chunk=chunk,
                        options=options, mesh=mesh, schedule=schedule)
        return out[0], out[1], out[2], out[5], out[6]

    return resolve


def _usable(sol, tol: float = 1e-6) -> np.ndarray:
    """(B,) bool: CONVERGED and feasible (max violation <= tol, the larger of 1e-6 and the
    solver's feasibility tolerance): fit to donate and to keep."""
    return (np.asarray(sol.status) == Status.CONVERGED) & _members.feasible(sol.max_violation, tol)


def _coarse_stage(prob, kind, kwargs):
    """(the coarse sweep's SweepResult, (B, n) starts) for sweep(..., x0="coarse")."""
    from jrider.problem.start import COARSE_PIECES, projected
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
