"""The dynamics' own sine/cosine: accuracy against numpy, exact derivatives."""
import jax
import jax.numpy as jnp
import numpy as np

import jrider  # noqa: F401  (float64)
from jrider.physics._sincos import sincos


def test_sincos_matches_numpy_to_one_ulp():
    x = np.concatenate([np.random.default_rng(0).uniform(-20, 20, 200001),
                        np.arange(-12, 13) * np.pi / 4, [0.0, -0.0, 1e-300]])
    s, c = jax.jit(sincos)(jnp.asarray(x))
    assert s.dtype == jnp.float64
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=2.3e-16)


def test_sincos_derivatives():
    x = jnp.linspace(-7, 7, 101)
    ds = jax.vmap(jax.grad(lambda t: sincos(t)[0]))(x)
    dc = jax.vmap(jax.grad(lambda t: sincos(t)[1]))(x)
    np.testing.assert_allclose(ds, np.cos(x), atol=3e-16)
    np.testing.assert_allclose(dc, -np.sin(x), atol=3e-16)
    d2 = jax.vmap(jax.grad(jax.grad(lambda t: sincos(t)[0])))(x)
    np.testing.assert_allclose(d2, -np.sin(x), atol=3e-16)
