"""A Dask cluster as the sweep's engine (``sweep(..., client=Client)``, schedule "dask").

The client process compiles the single-member solve once, as for the "processes"
schedule, and serialises it (``jax.experimental.serialize_executable``); the bytes go to
the cluster once per sweep, as the result of a task that the member tasks depend on
(each worker fetches it once), and each worker process loads them once and keeps the
loaded program for later tasks and sweeps. The members go to the workers as
tasks of up to :data:`TASK_MEMBERS` members (:func:`task_size`); their results come back
as tasks complete.

A task whose worker is lost (killed, crashed, cut off) is run again on another worker by
the scheduler itself (``distributed.scheduler.allowed-failures`` times at most, then the
sweep fails with Dask's KilledWorker); the scheduler counts those runs (its tasks'
``suspicious`` counts), and the sweep reports them.

What every worker needs: the same versions of jrider, jax and jaxlib as the client, and
a CPU that runs the client's compiled code (the same instruction set); one thread per
worker process (``--nthreads 1``) with ``NPROC=1`` in its environment runs each member's
solve on one core, as the processes schedule does (:data:`WORKER_ENV`).
"""
from __future__ import annotations

import hashlib
import time
import uuid
from typing import Callable, NamedTuple, Optional, Sequence

import numpy as np

from jrider.sweep.processes import WORKER_ENV

__all__ = ["TASK_MEMBERS", "WORKER_ENV", "ClusterRun", "available", "local_cluster",
           "connect", "worker_threads", "task_size", "run_members"]

#: the most members per task: tasks short enough to balance the workers' loads at the
#: end of a sweep, long enough that the cost of a task (about 10 ms: scheduling, moving
#: its members and results) is small against its members' solves
TASK_MEMBERS = 16


class ClusterRun(NamedTuple):
    """setup_seconds: sending the program and the fixed arguments; tasks: tasks
    submitted; reruns: runs of tasks again after their worker was lost (the scheduler's
    count)."""

    setup_seconds: float
    tasks: int
    reruns: int


def available() -> bool:
    """Whether dask.distributed is installed (the [dask] extra)."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ImportError("a Dask sweep needs dask.distributed: pip install 'jrider[dask]'") from None
    return distributed


def connect(address: str, timeout: float = 10.0):
    """A Client of the scheduler at ``address``; a clear OSError within ``timeout`` s
    where none answers."""
    distributed = _distributed()
    try:
        return distributed.Client(address, timeout=timeout)
    except (OSError, TimeoutError) as e:
        raise OSError(f"no Dask scheduler answered at {address!r} within {timeout:g} s ({e})") from None


def local_cluster(n_workers: int):
    """A Client of a new LocalCluster of ``n_workers`` worker processes, one thread each,
    with WORKER_ENV in their environment (close it with ``client.close();
    client.cluster.close()``)."""
    distributed = _distributed()
    if int(n_workers) < 1:
        raise ValueError(f"a local Dask cluster needs >= 1 workers, got {n_workers}")
    cluster = distributed.LocalCluster(n_workers=int(n_workers), threads_per_worker=1,
                                       processes=True, dashboard_address=":0",
                                       env=dict(WORKER_ENV))
    return distributed.Client(cluster)


def worker_threads(client) -> int:
    """The threads of the cluster's workers, all together (>= 1)."""
    workers = client.scheduler_info().get("workers", {})
    return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))


def task_size(n_members: int, threads: int) -> int:
    """Members per task: about 16 tasks per worker thread, 1 to TASK_MEMBERS members."""
    return int(np.clip(int(n_members) // (16 * max(1, int(threads))), 1, TASK_MEMBERS))


# ----------------------------------------------------------------- on the workers
_PROGRAMS: dict = {}


def _program(key: str, blob: bytes):
    """The loaded program ``key`` of this worker process (loaded on first use)."""
    if key not in _PROGRAMS:
        import pickle

        import jax
        import jax.numpy as jnp
        from jax.experimental import serialize_executable as se
        # a loaded program calls LAPACK through pointers jax fills in on its first LAPACK
        # lowering (see jrider.sweep.processes.worker_main)
        jax.jit(jnp.linalg.cholesky).lower(np.eye(2))
        _PROGRAMS[key] = se.deserialize_and_load(*pickle.loads(blob))
    return _PROGRAMS[key]


def _value(x):
    return x


def solve_task(key: str, blob: bytes, fixed: tuple, items: list) -> list:
    """One task on a worker: [(member, host output)] of program ``key`` on (*item, *fixed)
    for each (member, item) in ``items``."""
    import jax
    exe = _program(key, blob)
    return [(i, jax.device_get(exe(*item, *fixed))) for i, item in items]


# ----------------------------------------------------------------- on the client
def run_members(client, key, blob_fn: Callable[[], bytes], fixed, items: Sequence,
                on_result: Callable[[int, object], None], *,
                task_members: Optional[int] = None) -> ClusterRun:
    """Run the program (its bytes from ``blob_fn()``) on (*items[i], *fixed) for every i on
    the cluster of ``client``, ``task_members`` members a task; on_result(i, output) here
    as tasks complete (task_members default: :func:`task_size`). A failed task's error
    is raised (the others are cancelled)."""
    distributed = _distributed()
    if task_members is None:
        task_members = task_size(len(items), worker_threads(client))
    t = time.perf_counter()
    blob_f, name = _program_future(client, blob_fn())
    run = uuid.uuid4().hex[:8]
    fixed_f = client.submit(_value, fixed, pure=False, key=f"jrider-fixed-{run}")
    setup = time.perf_counter() - t
    groups = [list(range(s, min(s + task_members, len(items)))) for s in range(0, len(items), task_members)]
    futures = [client.submit(solve_task, name, blob_f, fixed_f, [(i, items[i]) for i in g],
                             pure=False, key=f"jrider-sweep-{run}-{k}")
               for k, g in enumerate(groups)]
    try:
        for fut in distributed.as_completed(futures):
            for i, out in fut.result():
                on_result(i, out)
        reruns = _reruns(client, [f.key for f in futures])
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        del fixed_f
    return ClusterRun(setup, len(futures), reruns)


#: {(client id, program hash): the future of the program's bytes on that cluster}: a
#: sweep in blocks (store=...) and later sweeps send the program once
_SENT: dict = {}


def _program_future(client, blob: bytes):
    """(future of ``blob`` on the cluster, its hash): a task's result, not scattered data,
    so that the scheduler computes it again (from the bytes it holds) where every worker
    that held it is lost; sent once per client and program."""
    import warnings
    name = hashlib.sha256(blob).hexdigest()[:16]
    key = (id(client), name)
    fut = _SENT.get(key)
    if fut is None or fut.client is not client or fut.status in ("error", "cancelled", "lost"):
        with warnings.catch_warnings():
            # the program is one task's argument once per sweep, not data repeated per task
            warnings.filterwarnings("ignore", message="Sending large graph")
            fut = client.submit(_value, blob, pure=False, key=f"jrider-program-{name}-{uuid.uuid4().hex[:8]}")
        _SENT[key] = fut
    return fut, name


def _count_suspicious(dask_scheduler, keys) -> int:
    """On the scheduler: how often the tasks ``keys`` were on a worker that was lost
    (Dask's TaskState.suspicious; each time, the task is run again elsewhere)."""
    tasks = dask_scheduler.tasks
    return int(sum(tasks[k].suspicious for k in keys if k in tasks))


def _reruns(client, keys) -> int:
    """Runs again of the tasks ``keys`` after their worker was lost (asked while the
    futures are held, so that the scheduler still knows the tasks)."""
    return client.run_on_scheduler(_count_suspicious, keys=list(keys))
