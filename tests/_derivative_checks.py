"""A check shared by the test modules: an NLP's derivatives against central differences."""
import jax
import jax.numpy as jnp
import numpy as np


def assert_derivatives_match_central_differences(nlp, p, *, seed=0, scale=0.05, eps=1e-5):
    """F, J (NLP.stack_and_jacobian) and H (NLP.derivatives: the Hessian of w·F plus
    Jᵀ diag(d) J) at a random point, against central differences of the NLP's own F and
    J along a random unit direction (a wrong entry shows in one), all jitted (jitted
    autodiff of the whole stack, jax.hessian or jvp of its gradient, costs minutes to
    compile). Returns the point a (n,)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=nlp.n_params) * scale
    v = rng.normal(size=nlp.n_params)
    v /= np.linalg.norm(v)
    sj = jax.jit(nlp.stack_and_jacobian)
    der = jax.jit(lambda x, w, d: nlp.derivatives(x, p, lambda F: (w, d)))
    F, J = (np.asarray(x) for x in sj(jnp.asarray(a), p))
    Fp, Jp = (np.asarray(x) for x in sj(jnp.asarray(a + eps * v), p))
    Fm, Jm = (np.asarray(x) for x in sj(jnp.asarray(a - eps * v), p))
    Jv = (Fp - Fm) / (2 * eps)
    np.testing.assert_allclose(J @ v, Jv, rtol=1e-6, atol=1e-7 * np.abs(Jv).max())
    w, d = rng.normal(size=F.size), np.abs(rng.normal(size=F.size))
    F1, J1, H = (np.asarray(x) for x in der(jnp.asarray(a), jnp.asarray(w), jnp.asarray(d)))
    np.testing.assert_allclose(F1, F, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(J1, J, rtol=1e-12, atol=1e-12 * np.abs(J).max())
    Hv = (Jp - Jm).T @ w / (2 * eps) + J.T @ (d * (J @ v))
    np.testing.assert_allclose(H @ v, Hv, rtol=1e-6, atol=1e-7 * np.abs(Hv).max())
    return a
