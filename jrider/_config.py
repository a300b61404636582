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
