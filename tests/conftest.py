"""Suite-wide fixtures, and the ``slow`` marker: tests that repeat on the real problem
what quicker tests check (minutes each on 2 cores) run only with ``JRIDER_SLOW=1``."""
import gc
import os

import jax
import pytest


def pytest_collection_modifyitems(config, items):
    if os.environ.get("JRIDER_SLOW"):
        return
    skip = pytest.mark.skip(reason="slow: set JRIDER_SLOW=1")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True, scope="module")
def _compiled_programs_freed_after_each_module():
    """Free every compiled XLA program once a test module is done. XLA's CPU runtime maps
    each compiled kernel into its own memory mappings: tests/test_solver.py alone leaves
    about 24 800 of them (1 000 after jax.clear_caches()), and the whole suite in one
    process passed the kernel's limit (vm.max_map_count, 65 530 here), after which LLVM
    segfaulted inside a later compile. Clearing the caches between modules keeps the
    count far below it."""
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture(scope="module")
def persistent_cache_left_as_found():
    """The commands turn on JAX's persistent compilation cache for the whole process;
    in-process runs of them must not leave it on for the rest of the suite (the library
    never turns it on itself)."""
    from jax._src import compilation_cache
    before = {k: getattr(jax.config, k) for k in ("jax_compilation_cache_dir",
                                                   "jax_persistent_cache_min_compile_time_secs")}
    yield
    for k, v in before.items():
        jax.config.update(k, v)
    compilation_cache.reset_cache()
