"""The compiled functions of a sweep, built once per process for each problem structure,
solver options, mesh and set of varied fields, and compiled ahead of time for each shape.

    one(x0 (n,), varied, base, warm) -> (Solution, terms, raw_terms)   one member's solve
    chunk: jit(shard_map(vmap(one))) over the mesh                  schedules "chunks", "refill"
    queue: jit(one)                                                 schedules "queue", "processes"
    slots: the refill scheduler's start, advance, merge and terms pieces
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider import solver as _solver
from jrider.sweep import sharding as _sh


class Entry(NamedTuple):
    """A cache entry: the NLP it was built for (the key holds its fields' ids only), the
    functions built, and the AOT store {shapes: executable} of :func:`compiled`."""

    nlp: Any
    functions: Any
    store: dict


_CACHE: dict = {}


def _structure(nlp) -> tuple:
    """What the compiled functions depend on in an NLP: everything but its default params
    (every member's params are a traced input), so that the copies of one problem
    structure at other params (``Problem.with_params``, ``with_path_slots``) share them."""
    return tuple(getattr(nlp, f.name) for f in dataclasses.fields(nlp) if f.name != "params")


def cached(kind, problem, nlp, options, mesh, keys, build) -> tuple:
    """(functions, AOT store) for one problem structure, options, mesh and set of varied
    fields, built once per process by ``build()``."""
    structure = _structure(nlp)
    key = (kind, tuple(map(id, structure)), options, tuple(sorted(keys)),
           tuple(d.id for d in mesh.devices.flat), problem is not None)
    hit = _CACHE.get(key)
    if hit is None or any(a is not b for a, b in zip(_structure(hit.nlp), structure)):
        hit = _CACHE[key] = Entry(nlp, build(), {})
    return hit.functions, hit.store


#: persistent-cache hits so far in this process (JAX's monitoring event)
_PERSISTENT_HITS = [0]


def _count_hits(event: str, **_kwargs) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _PERSISTENT_HITS[0] += 1


jax.monitoring.register_event_listener(_count_hits)


def compiled(fn, store, args):
    """AOT-compile ``fn`` for the shapes of ``args`` once; return (executable, seconds).
    The key names ``fn`` too: the refill pieces share a store, and "start" and "terms" take
    arguments of the same shapes. Whether the executable came from JAX's persistent
    compilation cache is kept too (:func:`loaded_from_cache`), with its arguments."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    key = (id(fn), tree, tuple((np.shape(x), str(x.dtype), x.sharding) for x in leaves))
    if key in store:
        return store[key], 0.0
    t = time.perf_counter()
    hits = _PERSISTENT_HITS[0]
    exe = fn.lower(*args).compile()
    dt = time.perf_counter() - t
    store[key] = exe
    if _PERSISTENT_HITS[0] > hits:
        store[("cached", id(exe))] = (fn, args)
    return exe, dt


def loaded_from_cache(store, exe) -> bool:
    """Whether ``exe`` was loaded from JAX's persistent compilation cache: XLA cannot
    serialise such an executable again in full (a worker that loads the bytes misses
    some of its functions)."""
    return ("cached", id(exe)) in store


def compiled_afresh(store, exe):
    """(``exe`` compiled again, neither from the persistent cache nor from JAX's in-memory
    one, seconds): the executable to serialise for worker processes. JAX's in-memory
    caches are cleared for that (every jitted function traces again on its next call,
    and finds its program in the persistent cache); this process keeps running ``exe``."""
    from jax._src import compilation_cache  # JAX decides once whether to use the cache
    fn, args = store[("cached", id(exe))]
    t = time.perf_counter()
    before = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()
    try:
        jax.clear_caches()
        fresh = fn.lower(*args).compile()
    finally:
        jax.config.update("jax_enable_compilation_cache", before)
        compilation_cache.reset_cache()
    return fresh, time.perf_counter() - t


class Calls:
    """Calls of the compiled functions ``fns`` {name: jitted function}, each compiled
    for its arguments' shapes on first use (into ``store``); compile_seconds: the time
    spent compiling so far."""

    def __init__(self, fns: dict, store: dict):
        self.fns, self.store, self.compile_seconds = fns, store, 0.0

    def __call__(self, name: str, *args):
        exe, dt = compiled(self.fns[name], self.store, args)
        self.compile_seconds += dt
        return exe(*args)


def mapped(mesh, f, n_batched, n_replicated=1):
    """jit(shard_map(vmap(f))) over the first n_batched arguments (leading axis split over
    the mesh), the others replicated. The output shardings are pinned: the refill pieces'
    outputs feed each other's compiled code, which is keyed by its inputs' shardings (left
    to XLA, a 1-device mesh can give P() for some leaves from one piece and P('batch')
    from another, and compile the advance step twice)."""
    spec, rep = _sh.batch_spec(), jax.sharding.PartitionSpec()
    return jax.jit(jax.shard_map(
        block_map(f, n_batched, n_replicated), mesh=mesh,
        in_specs=(spec,) * n_batched + (rep,) * n_replicated, out_specs=spec,
        check_vma=False), out_shardings=jax.sharding.NamedSharding(mesh, spec))


def block_map(f, n_batched, n_replicated):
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


def member_terms(problem, a, p):
    """(weighted cost terms, the same integrals with unit weights) of one member."""
    return problem.cost_terms(a, p), problem.cost_terms(a, p.replace(weights=jnp.ones(12)))


def member_function(problem, nlp, options) -> Callable:
    """one(x0 (n,), varied, base, warm) -> (Solution, weighted terms, unit-weight terms) of
    one member (terms None for a bare NLP); warm: the solve's warm_start (a bool scalar,
    the same for every member, traced)."""
    def one(x0, varied, base, warm):
        p = base.replace(**varied)
        sol = _solver.solve(nlp, x0=x0, params=p, options=options, warm_start=warm)
        if problem is None:
            return sol, None, None
        return (sol,) + member_terms(problem, sol.params, p)

    return one


def chunk_function(problem, nlp, options, mesh, keys):
    """jit(shard_map(vmap(solve))) for one problem structure and set of varied fields."""
    one = member_function(problem, nlp, options)
    return cached("chunks", problem, nlp, options, mesh, keys, lambda: mapped(mesh, one, 2, 2))


def queue_function(problem, nlp, options, mesh, keys):
    """jit(solve) of one member, for the queue (cached like chunk_function)."""
    one = member_function(problem, nlp, options)
    return cached("queue", problem, nlp, options, mesh, keys, lambda: jax.jit(one))


def slot_functions(problem, nlp, options, mesh, keys):
    """The refill scheduler's compiled pieces, jit(shard_map(vmap(.))) over C slots, for one
    problem structure and set of varied fields (cached like :func:`chunk_function`):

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
        return member_terms(problem, a, base.replace(**varied))

    def merge(take_new, new, old):
        return jax.tree_util.tree_map(lambda n, o: jnp.where(take_new, n, o), new, old)

    return cached("slots", problem, nlp, options, mesh, keys, lambda: dict(
        start=mapped(mesh, start, 2), advance=mapped(mesh, advance, 2),
        merge=mapped(mesh, merge, 3, 0),
        terms=None if problem is None else mapped(mesh, terms, 2)))
