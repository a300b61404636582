"""Suite-wide fixtures, and the ``slow`` marker: tests that repeat on the real problem
what quicker tests check (minutes each on 2 cores) run only with ``JRIDER_SLOW=1``."""
import gc
import os

import jax
import pytest

from jrider._config import use_fast_cpu_compile

# the command's compile setting (before any computation; the worker processes inherit it):
# most of the suite's time is compilation
use_fast_cpu_compile()


def pytest_configure(config):
    """One persistent compilation cache for the whole run, in a temporary folder: the test
    files build the same problems (the thesis trot at 4 and 8 pieces, the riding trot) in
    different worker processes, and each program is then compiled once, not once per
    file. The workers inherit the folder from the first process, which removes it."""
    if os.environ.get("JRIDER_TEST_XLA_CACHE") is None:
        import tempfile
        folder = tempfile.mkdtemp(prefix="jrider-test-xla-")
        os.environ["JRIDER_TEST_XLA_CACHE"] = folder
        config._jrider_cache_created = folder
    jax.config.update("jax_compilation_cache_dir", os.environ["JRIDER_TEST_XLA_CACHE"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def pytest_unconfigure(config):
    folder = getattr(config, "_jrider_cache_created", None)
    if folder is not None:
        import shutil
        shutil.rmtree(folder, ignore_errors=True)


#: the test files that take longest (compilation, mostly), in decreasing order: they run
#: first, so that the parallel workers finish together instead of one of them starting a
#: long file while the others have nothing left. (pytest-xdist would otherwise order the
#: files by their number of tests, which puts several long files of few tests last:
#: pyproject.toml turns that off with --no-loadscope-reorder.)
LONGEST_FIRST = ("test_solver.py", "test_sweep.py", "test_refine.py", "test_cluster.py", "test_implicit.py",
                 "test_solver_rider.py", "test_cli.py", "test_problem.py", "test_sensitivity_50.py",
                 "test_conditions.py", "test_dynamics.py", "test_report.py", "test_exchange.py",
                 "test_dynamics_pairs.py", "test_parameterisation.py")


def _file_rank(item) -> int:
    name = os.path.basename(str(item.fspath))
    return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)


def pytest_collection_modifyitems(config, items):
    items.sort(key=_file_rank)          # stable: a file's own tests keep their order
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
