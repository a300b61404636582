"""What every benchmark script shares: the timing helper (first call, compile + run, apart
from the median of warm repeats) and the results file.

Every script ends by writing its results, with the command that produced them, the
commit, the machine and the date, to ``benchmarks/results/<script>.json`` or to the path
given by its ``--json`` option (:func:`save_results`)::

    {"command": [...sys.argv], "commit": {"sha": ..., "dirty": ...},
     "machine": {"platform", "python", "cpu_model", "cpu_cores", "usable_cores",
                 "jax_version", "jaxlib_version", "devices"},
     "date": "2025-01-01T12:00:00+00:00", "results": ...}
"""
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import jax

#: Default folder of the results files (git-ignored).
RESULTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def timed(fn, repeats):
    """(first-call seconds, median warm seconds) of ``fn()`` (blocked until ready)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return first, statistics.median(ts)


def commit_info() -> dict:
    """{"sha": the checked-out commit, "dirty": whether tracked files differ from it};
    both None outside a git checkout."""
    def git(*args):
        return subprocess.run(["git", *args], cwd=_REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
    try:
        sha = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.CalledProcessError):
        return {"sha": None, "dirty": None}
    return {"sha": sha, "dirty": dirty}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict:
    """The machine the results come from: OS, Python, CPU model and cores, JAX and its
    devices."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:                      # not on Linux
        usable = os.cpu_count()
    try:
        import jaxlib
        jaxlib_version = jaxlib.__version__
    except (ImportError, AttributeError):
        jaxlib_version = None
    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpu_model": _cpu_model(), "cpu_cores": os.cpu_count(), "usable_cores": usable,
            "jax_version": jax.__version__, "jaxlib_version": jaxlib_version,
            "devices": [f"{d.platform}:{d.device_kind}" for d in jax.devices()]}


def _jsonable(x):
    """numpy and JAX scalars and arrays as JSON numbers and lists."""
    if hasattr(x, "tolist"):
        return x.tolist()
    if hasattr(x, "item"):
        return x.item()
    return str(x)


def results_path(script=None) -> str:
    """benchmarks/results/<script>.json for the running script (or ``script``)."""
    name = os.path.splitext(os.path.basename(script or sys.argv[0] or "benchmark"))[0]
    return os.path.join(RESULTS_DIR, f"{name}.json")


def save_results(results, path=None, *, script=None) -> str:
    """Write ``results`` with the command, commit, machine and date to ``path`` (default
    :func:`results_path`); returns the path written."""
    path = path or results_path(script)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    record = {"command": list(sys.argv), "commit": commit_info(), "machine": machine_info(),
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "results": results}
    with open(path, "w") as fh:
        json.dump(record, fh, indent=2, default=_jsonable)
        fh.write("\n")
    print(f"results written to {path}")
    return path


def print_and_save(results, table, path=None) -> int:
    """Print ``table(results)`` after a blank line and write ``results`` (see
    :func:`save_results`; ``path``: the script's ``--json``, default
    benchmarks/results/<script>.json): the end of every benchmark script. Returns 0, the
    scripts' exit status."""
    print("\n" + table(results))
    save_results(results, path)
    return 0
