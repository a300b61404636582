"""Shared timing helper of the benchmarks: first call (compile + run) apart from the
median of warm repeats."""
import statistics
import time

import jax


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


def print_and_save(results, table, path=None) -> int:
    """Print ``table(results)`` after a blank line and, if ``path``, write ``results`` there as
    JSON: the end of every benchmark script. Returns 0, the scripts' exit status."""
    import json
    print("\n" + table(results))
    if path:
        with open(path, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0
