"""What the ``jrider`` subcommands share: the usage error, number parsing, the device,
the compilation cache, the start and progress lines."""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

from jrider.problem.start import COARSE_PIECES

START_KINDS = ("auto", "zero", "coarse")
#: --start auto: the coarse start from this many pieces, where it measured lower optima
#: in fewer iterations on the trot (docs/problem.md, "Starts").
COARSE_FROM = 12


class UsageError(Exception):
    """Bad input: reported as one line 'jrider: error: ...', exit status 2."""


class Parser(argparse.ArgumentParser):
    # One line per error (argparse prints the whole usage first by default).
    def error(self, message):
        raise UsageError(f"{message} (see '{self.prog} --help')")


def numbers(text: str, what: str):
    import re
    cleaned = "\n".join(line.split("#", 1)[0] for line in text.splitlines())
    items = [s for s in re.split(r"[,\s;]+", cleaned) if s]
    try:
        vals = [float(s) for s in items]
    except ValueError:
        bad = next(s for s in items if not _is_float(s))
        raise UsageError(f"{what}: not a number: {bad!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise UsageError(f"{what}: numbers must be finite")
    return vals


def _is_float(s):
    try:
        float(s)
        return True
    except ValueError:
        return False


def _jax_started() -> bool:
    """Whether JAX's backends already run (their platform and CPU device count are then
    fixed). A private JAX call: if it moves, assume they run and change nothing."""
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except Exception:
        return True


def check_device(args):
    """Select the JAX platform before JAX initialises (--cpu/--gpu); UsageError if absent."""
    import jax
    if not (args.gpu or args.cpu):
        return None
    want = "gpu" if args.gpu else "cpu"
    if not _jax_started():
        jax.config.update("jax_platforms", "cuda,rocm" if want == "gpu" else "cpu")
    try:
        devs = jax.devices(want)
    except RuntimeError:
        devs = []
    if not devs:
        raise UsageError("--gpu: JAX finds no GPU here (install jax[cuda12] and check "
                         "nvidia-smi), or run without --gpu" if want == "gpu" else
                         "--cpu: JAX finds no CPU device")
    return devs[0]


def use_cpu_devices(args, wanted: bool = True):
    """Split the CPU into ``--cpu-devices`` JAX devices (default: one per core) for work
    that is a batch of independent solves (sweeps, --starts); must run before JAX's first
    computation. Without --cpu-devices, a JAX that already runs is left as it is (the
    in-process tests). Returns the CPU device count set, or None."""
    n = getattr(args, "cpu_devices", None)
    if n is not None and n < 1:
        raise UsageError(f"--cpu-devices must be >= 1, got {n}")
    if not wanted:
        return None
    if n is None:
        if _jax_started():
            return None
        n = os.cpu_count() or 1
    from jrider.sweep.sharding import use_cpu_devices as split
    try:
        return split(n)
    except RuntimeError as e:
        raise UsageError(f"--cpu-devices {n}: {e}") from None


def use_cache(args):
    """Turn on JAX's persistent compilation cache unless --no-cache; returns its folder
    (None when off). A folder that cannot be made is a UsageError."""
    if getattr(args, "no_cache", False):
        return None
    from jrider._config import default_cache_dir, enable_compilation_cache
    path = default_cache_dir()
    try:
        enable_compilation_cache(path)
    except OSError as e:
        raise UsageError(f"compilation cache folder {path}: {e.strerror}; set "
                         f"JRIDER_CACHE_DIR or add --no-cache") from None
    return path


def resolve_start(start: str, case: str, pieces: int) -> str:
    """"zero" or "coarse": what --start ("auto", "zero", "coarse") means for a case ("trot"
    or "stop") and a piece count (auto: coarse for the trot from COARSE_FROM pieces).
    ValueError for coarse with too few pieces (both commands' check)."""
    if start == "coarse" and pieces <= COARSE_PIECES:
        raise ValueError(f"--start coarse needs --pieces > {COARSE_PIECES}, got {pieces}")
    if start != "auto":
        return start
    return "coarse" if case == "trot" and pieces >= COARSE_FROM else "zero"


class Progress:
    """Progress lines '[  12.3 s] message' on stderr (silent with --quiet)."""

    def __init__(self, quiet: bool):
        self.quiet, self.t0 = quiet, time.perf_counter()

    def __call__(self, message: str):
        if not self.quiet:
            print(f"[{time.perf_counter() - self.t0:7.1f} s] {message}", file=sys.stderr, flush=True)


COMPILE_TIME = {"s": 0.0}
_LISTENING = []
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
                   "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")


def listen_compile_time():
    # jax.monitoring reports every trace/lowering/compile duration: summed over a call
    # they give its compile time without solving twice.
    if _LISTENING:
        return
    import jax

    def listener(name, duration, **_):
        if name in _COMPILE_EVENTS:
            COMPILE_TIME["s"] += duration
    jax.monitoring.register_event_duration_secs_listener(listener)
    _LISTENING.append(listener)


def tolerances_record(tol) -> dict:
    """summary.json's record of the refinement's Tolerances (angle in degrees)."""
    return dict(angle_deg=math.degrees(tol.angle), torque_Nm=tol.torque, position_m=tol.position,
                step_s=tol.step)
