"""Batched sweeps over weightings, postures, riders and saddles, and multi-start solves:
on CPUs a work queue of single-member solves in worker processes pinned to one core each
(``schedule="processes"``, from 128 members) or in host threads (``"queue"``), on
accelerators ``vmap`` of the solver over slots that finished members hand on to the next
(``schedule="refill"``), sharded over a 1-D device mesh.

    res = jrider.sweep.sweep(problem, weights=log_uniform_weights(256, seed=0))
    ms = jrider.sweep.multistart(problem, n=64, seed=0)

See docs/sweep.md and :mod:`jrider.sweep.sharding` (several GPUs, several hosts).
"""
from jrider.sweep.batch import prepare_batch
from jrider.sweep.core import SweepResult, member_angles, run_batch, sweep
from jrider.sweep.designs import grid_weights, load_design, log_uniform_weights, simplex_weights
from jrider.sweep.gradients import gradients
from jrider.sweep.multistart import (
    LocalOptimum,
    MultistartResult,
    cluster_optima,
    feasible_starts,
    interior_centre,
    multistart,
)
from jrider.sweep.refined import SLOT_BUCKETS, RefinedSweep, refine_sweep, slot_bucket
from jrider.sweep.schedules import PROCESSES_FROM, SCHEDULES, default_chunk, default_workers, resolve_schedule
from jrider.sweep.sharding import batch_mesh, use_cpu_devices

__all__ = ["sweep", "SweepResult", "gradients", "refine_sweep", "RefinedSweep", "SLOT_BUCKETS", "slot_bucket", "multistart", "MultistartResult", "LocalOptimum",
           "log_uniform_weights", "simplex_weights", "grid_weights", "load_design",
           "feasible_starts", "interior_centre", "cluster_optima", "member_angles", "batch_mesh", "use_cpu_devices",
           "prepare_batch", "run_batch", "default_chunk", "default_workers", "resolve_schedule",
           "SCHEDULES", "PROCESSES_FROM"]


# ``jrider.sweep`` is both this package and, called, :func:`sweep`: the package can be
# exported as ``jrider.sweep`` without a function shadowing it (``jrider.cli.sweep``,
# ``jrider.sweep.designs`` stay reachable).
import sys as _sys
import types as _types


class _CallableModule(_types.ModuleType):
    def __call__(self, *args, **kwargs):
        return sweep(*args, **kwargs)


_sys.modules[__name__].__class__ = _CallableModule
