"""Numerical configuration applied on import: jrider computes in float64 throughout."""
import os

import jax

jax.config.update("jax_enable_x64", True)


def default_cache_dir() -> str:
    """Where the command line keeps compiled XLA programs: $JRIDER_CACHE_DIR, else
    $XDG_CACHE_HOME/jrider/xla, else ~/.cache/jrider/xla."""
    env = os.environ.get("JRIDER_CACHE_DIR")
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jrider", "xla")


def enable_compilation_cache(path: str, *, min_compile_secs: float = 1.0) -> None:
    """Keep every XLA program that took over ``min_compile_secs`` to compile in ``path``
    (JAX's persistent compilation cache), so a later process with the same problem
    shapes, options and JAX version loads it instead of compiling again. The library
    never turns this on by itself; the ``jrider`` command does (``--no-cache`` off)."""
    os.makedirs(path, exist_ok=True)
    changed = jax.config.jax_compilation_cache_dir != path
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_secs))
    if changed:
        # JAX opens its cache once, on the first compile: one opened on another folder
        # would go on being used
        try:
            from jax._src import compilation_cache
            compilation_cache.reset_cache()
        except (ImportError, AttributeError):
            pass


#: XLA's CPU code generation without its fusion emitters: the solver's programs compile
#: in one half to two thirds of the time and run as fast (benchmarks/compile.py
#: --fusion-emitters compares both). Known to jaxlib 0.6 to 0.10; an XLA that does not
#: know a flag of XLA_FLAGS stops the process, so it is added only for those versions.
FAST_CPU_COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"
_FAST_CPU_COMPILE_JAXLIB = ((0, 6), (0, 11))


def _jaxlib_version() -> tuple:
    import jaxlib
    return tuple(int(p) for p in jaxlib.__version__.split(".")[:2])


def use_fast_cpu_compile() -> bool:
    """Add :data:`FAST_CPU_COMPILE_FLAG` to ``XLA_FLAGS`` for this process and the
    processes it starts, unless ``XLA_FLAGS`` already sets ``xla_cpu_use_fusion_emitters``
    (the user's choice stands) or this jaxlib is not one known to have the flag. XLA reads
    its flags when JAX's backend starts: call it before JAX's first computation (the
    ``jrider`` command does). Returns whether the flag is now set in ``XLA_FLAGS``."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" in flags:
        return FAST_CPU_COMPILE_FLAG in flags.split()
    low, high = _FAST_CPU_COMPILE_JAXLIB
    if not (low <= _jaxlib_version() < high):
        return False
    from jax._src import xla_bridge
    if xla_bridge.backends_are_initialized():
        return False                      # too late for this process: XLA has read its flags
    os.environ["XLA_FLAGS"] = (flags + " " + FAST_CPU_COMPILE_FLAG).strip()
    return True
