"""The batch axis of a sweep, laid over a 1-D device mesh.

One code path for every layout: the batch of a sweep is split along a mesh axis named
``"batch"`` (``jax.sharding.Mesh`` over ``jax.devices()``), and each device runs the
vmapped solver on its own slice with ``jax.shard_map``, so the members of one device
never wait for another device's while-loop iterations. Chunk sizes are rounded up to a
multiple of the device count.

* one CPU:      a 1-device mesh by default; the sweep's default schedule there is not
  the mesh but a queue of one worker per core (``schedule="processes"``, worker
  processes pinned to a core each, from PROCESSES_FROM members; ``"queue"``, threads,
  below), which keeps every core busy with no device split. The mesh matters for
  ``schedule="refill"``/``"chunks"`` (a ``chunk`` given on a CPU):
* every core of the CPU: ``jrider.sweep.use_cpu_devices(os.cpu_count())`` right after
  ``import jrider`` (before JAX's first computation) splits the host into that many JAX
  devices, one member solving on each at once (``jrider sweep`` and ``jrider trot
  --starts`` do it by default, ``--cpu-devices``), so that a chunk keeps every core
  busy (docs/sweep.md).
  ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` does the same from the
  environment (the tests' sharded-equals-unsharded check uses it).
* several GPUs on one host: nothing to do; ``jax.devices()`` lists them all.
* several hosts: start the same script on every host and, before any other JAX call,

      import jax
      jax.distributed.initialize(coordinator_address="host0:1234",
                                 num_processes=N, process_id=i)   # or no arguments
                                                                  # under SLURM / TPU pods
      import jrider
      res = jrider.sweep(problem, weights=W)                      # same W on every host

  Every process must build the same design (same seed or the same file). The mesh then
  spans ``jax.devices()`` (all hosts' devices); each process feeds only its addressable
  shards (``jax.make_array_from_callback``) and the results are gathered to every
  process (``multihost_utils.process_allgather``), so every host gets the whole
  :class:`~jrider.sweep.SweepResult`. Write files from process 0 only
  (``jax.process_index() == 0``).
"""
from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "batch"


def use_cpu_devices(n: int) -> int:
    """Split the host CPU into ``n`` JAX devices (``jax_num_cpu_devices``), so that a
    sweep's mesh solves ``n`` members at once. Call it before JAX's first computation;
    once the CPU backend runs, its device count is fixed and a different ``n`` is a
    RuntimeError (the same ``n`` is accepted). Returns the CPU device count."""
    n = int(n)
    if n < 1:
        raise ValueError(f"use_cpu_devices: n = {n}; it must be >= 1")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        have = len(jax.devices("cpu"))
        if have != n:
            raise RuntimeError(
                f"use_cpu_devices({n}): JAX's CPU backend already runs with {have} "
                f"device(s); call it right after `import jrider`, before any JAX "
                f"computation") from None
    return len(jax.devices("cpu"))


def batch_mesh(devices: Optional[Sequence[Any]] = None) -> Mesh:
    """A 1-D mesh with axis ``"batch"`` over ``devices`` (default: every device JAX sees,
    on every host)."""
    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise ValueError("no devices for the batch mesh")
    return Mesh(np.asarray(devs, dtype=object), (AXIS,))


def n_devices(mesh: Mesh) -> int:
    return int(mesh.devices.size)


def round_chunk(chunk: int, n_dev: int) -> int:
    """Smallest multiple of ``n_dev`` that is >= chunk (and >= n_dev)."""
    chunk = max(int(chunk), 1)
    return int(math.ceil(chunk / n_dev) * n_dev)


def batch_spec() -> PartitionSpec:
    return PartitionSpec(AXIS)


def shard_leading(tree, mesh: Mesh):
    """Place every leaf (host numpy, leading axis divisible by the device count) on the
    mesh, split along its leading axis. Works on several hosts: each process supplies
    only its addressable shards from its own (identical) copy of the data."""
    sharding = NamedSharding(mesh, batch_spec())

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])
    return jax.tree_util.tree_map(put, tree)


def replicate(tree, mesh: Mesh):
    """Place every leaf, whole, on every device of the mesh."""
    sharding = NamedSharding(mesh, PartitionSpec())

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])
    return jax.tree_util.tree_map(put, tree)


def gather(tree):
    """Bring a (possibly multi-host) sharded result to host numpy on every process."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))
