"""Worker processes for CPU sweeps (``sweep(..., schedule="processes")``): each pinned to
one core, each running the single-member solve that the parent compiled once, on the
next member, until the batch is done.

Why processes and not the queue's threads: XLA's CPU runtime runs every execution on one
intra-op thread pool per process (one thread per core), and spreads each execution's
independent operations over it. Threads each solving a member then share the pool's
threads, and every hand-off between them costs time; one execution alone on several
cores is also slower than on one, for the same hand-offs. A process pinned to one core,
with a pool of one (``NPROC=1``), runs its member's operations back to back.

The parent serialises the compiled program (``jax.experimental.serialize_executable``)
and each worker loads it, so the program is compiled once; the workers stay alive
between calls (one pool per process, closed at exit) and keep what they loaded.
Protocol: pickled messages on the worker's stdin and on a copy of its stdout (its own
stdout is sent to stderr, so that stray prints cannot corrupt the stream).
"""
from __future__ import annotations

import atexit
import os
import pickle
import queue
import subprocess
import sys
import threading
import time
import traceback
from typing import Callable, Optional, Sequence

import numpy as np

#: environment of a worker: one intra-op thread (XLA's CPU client reads NPROC), one BLAS
#: thread (the LAPACK calls XLA makes on CPUs), CPU only
WORKER_ENV = {"NPROC": "1", "PJRT_NPROC": "1", "OPENBLAS_NUM_THREADS": "1",
              "OMP_NUM_THREADS": "1", "JAX_PLATFORMS": "cpu"}


def available() -> bool:
    """Whether this platform can pin processes to cores (Linux)."""
    return hasattr(os, "sched_setaffinity") and hasattr(os, "sched_getaffinity")


def _cores() -> list:
    return sorted(os.sched_getaffinity(0))


class WorkerError(RuntimeError):
    """A worker process failed (its traceback is in the message) or died."""


class NotSerialisable(RuntimeError):
    """XLA cannot serialise this compiled program (some CPU operations have no serial
    form), so worker processes cannot load it. compile_seconds: the compile it took."""

    def __init__(self, msg: str, compile_seconds: float = 0.0):
        super().__init__(msg)
        self.compile_seconds = compile_seconds


class _Worker:
    """One worker process pinned to ``core``, and what it has loaded."""

    def __init__(self, core: int):
        env = dict(os.environ, **WORKER_ENV)
        code = ("import os; os.sched_setaffinity(0, {%d}); "
                "from jrider.sweep.processes import worker_main; worker_main()" % core)
        self.core = core
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=env)
        self.loaded: set = set()

    def send(self, msg):
        pickle.dump(msg, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
        self.proc.stdin.flush()

    def receive(self):
        try:
            msg = pickle.load(self.proc.stdout)
        except EOFError:
            raise WorkerError(f"the worker process on core {self.core} died (exit code "
                              f"{self.proc.wait()}); its messages are on stderr (the "
                              f"problem's parameters must unpickle in a fresh process; "
                              f"schedule='queue' solves in threads of this one)") from None
        if msg[0] == "error":
            raise WorkerError(f"the worker process on core {self.core} failed:\n{msg[1]}")
        return msg

    def close(self, wait: float = 2.0):
        try:
            self.proc.stdin.close()
            self.proc.wait(wait)
        except Exception:
            self.proc.kill()
            self.proc.wait()


class Pool:
    """``n`` worker processes, worker k pinned to the k-th core this process may use
    (modulo their number)."""

    def __init__(self, n: int):
        cores = _cores()
        self.workers = [_Worker(cores[k % len(cores)]) for k in range(n)]

    @property
    def size(self) -> int:
        return len(self.workers)

    def alive(self) -> bool:
        return all(w.proc.poll() is None for w in self.workers)

    def load(self, key, blob: bytes):
        """Load the pickled (payload, in_tree, out_tree) ``blob`` as ``key`` in every
        worker that does not have it (the workers load side by side)."""
        todo = [w for w in self.workers if key not in w.loaded]
        for w in todo:
            w.send(("load", key, blob))
        for w in todo:
            w.receive()
            w.loaded.add(key)

    def run(self, key, fixed, items: Sequence, on_result: Callable[[int, object], None]):
        """Call program ``key`` on (*items[i], *fixed) for every i, each worker taking the
        next i; on_result(i, host output) in this thread as results arrive."""
        for w in self.workers:
            w.send(("fixed", fixed))
        results: queue.Queue = queue.Queue()
        lock = threading.Lock()
        nxt = iter(range(len(items)))

        def feed(w):
            try:
                while True:
                    with lock:
                        i = next(nxt, None)
                    if i is None:
                        return
                    w.send(("run", key, i, items[i]))
                    _, j, out = w.receive()
                    results.put((j, out, None))
            except BaseException as e:          # reaches the caller through the queue
                results.put((None, None, e))

        threads = [threading.Thread(target=feed, args=(w,), daemon=True) for w in self.workers]
        for t in threads:
            t.start()
        for _ in range(len(items)):
            i, out, err = results.get()
            if err is not None:
                raise err
            on_result(i, out)
        for t in threads:
            t.join()

    def close(self):
        for w in self.workers:
            w.close()


_POOL: Optional[Pool] = None


def pool(n: int) -> Pool:
    """The process's pool of ``n`` workers (started, or restarted with another size or
    after a failure)."""
    global _POOL
    if _POOL is not None and (_POOL.size != n or not _POOL.alive()):
        shutdown()
    if _POOL is None:
        _POOL = Pool(n)
    return _POOL


def shutdown():
    """Close the workers (at exit, or after a failure: a worker may be mid-member)."""
    global _POOL
    if _POOL is not None:
        p, _POOL = _POOL, None
        p.close()


atexit.register(shutdown)


def serialise(compiled) -> bytes:
    """A compiled JAX program as bytes that :func:`worker_main` loads; NotSerialisable
    if XLA cannot serialise it."""
    from jax.experimental import serialize_executable as se
    try:
        return pickle.dumps(se.serialize(compiled), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as e:           # XLA's JaxRuntimeError: UNIMPLEMENTED
        raise NotSerialisable(f"{type(e).__name__}: {e}") from e


def run_members(n_workers: int, key, blob_fn: Callable[[], bytes], fixed, items,
                on_result) -> float:
    """Run program ``key`` (its bytes from ``blob_fn()``, called only if a worker lacks
    it) over ``items`` on the pool of n_workers; returns the seconds spent starting
    workers and loading the program. Any failure closes the pool (a worker may be busy
    with a member nobody will collect) and is raised."""
    t = time.perf_counter()
    try:
        p = pool(n_workers)
        if any(key not in w.loaded for w in p.workers):
            p.load(key, blob_fn())
        setup = time.perf_counter() - t
        p.run(key, fixed, items, on_result)
    except BaseException:
        shutdown()
        raise
    return setup


def worker_main():
    """A worker's loop (run by :class:`_Worker`): load programs, call them, reply."""
    proto_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)                                   # stray prints go to stderr
    inp = sys.stdin.buffer
    # (importing this module imported jrider: float64 is on and the pytree types of the
    # arguments are registered)
    import jax
    import jax.numpy as jnp
    from jax.experimental import serialize_executable as se
    # A loaded program calls LAPACK through function pointers that jax fills in when it
    # first lowers a LAPACK operation; without this a program with a Cholesky crashes.
    jax.jit(jnp.linalg.cholesky).lower(np.eye(2))
    programs, fixed = {}, ()

    def reply(msg):
        pickle.dump(msg, proto_out, protocol=pickle.HIGHEST_PROTOCOL)
        proto_out.flush()

    while True:
        try:
            msg = pickle.load(inp)
        except EOFError:
            return
        try:
            if msg[0] == "load":
                programs[msg[1]] = se.deserialize_and_load(*pickle.loads(msg[2]))
                reply(("loaded", msg[1]))
            elif msg[0] == "fixed":
                fixed = tuple(msg[1])
            elif msg[0] == "run":
                _, key, i, args = msg
                out = jax.device_get(programs[key](*args, *fixed))
                reply(("done", i, out))
        except Exception:
            reply(("error", traceback.format_exc()))
