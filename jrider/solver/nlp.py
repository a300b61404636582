"""The generic smooth nonlinear program that :func:`jrider.solve` consumes.

    minimise    J(a) = |r(a, p)|^2
    subject to  h(a, p) = 0          (nonlinear equalities, scaled to be O(1))
                g(a, p) <= 0         (nonlinear inequalities, scaled to be O(1))
                A a <= b(p)          (affine inequalities, e.g. joint-angle limits)

``a`` is the design vector (n,), ``p`` a pytree of traced problem parameters (weights,
posture, loads, model, saddle...). Every callable is a pure JAX function of (a, p) so
that ``jit``/``vmap``/``grad`` apply over both; ``A`` is static (numpy).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np


def _value_and_jacfwd(fn, a):
    """(fn(a), its jacfwd Jacobian) from one forward-mode pass."""
    JF, F = jax.jacfwd(lambda x: (fn(x),) * 2, has_aux=True)(a)
    return F, JF


@dataclasses.dataclass(frozen=True)
class NLP:
    """A constrained least-squares problem (see module docstring).

    residual:   (a, p) -> (m,)    J = sum(r**2)
    equality:   (a, p) -> (ne,)   or None
    inequality: (a, p) -> (ni,)   or None (nonlinear part only, <= 0 feasible)
    linear_A:   (nl, n) numpy     or None
    linear_b:   p -> (nl,)        or None
    params:     default parameter pytree ``p``
    stacked:    (a, p) -> (m+ne+ni,) = [r; h; g] in one function, or None (then the three
                are concatenated). Give it when r, h and g share work (jrider's problems run
                the inverse dynamics once for the cost's and the torque limits' times): the
                solver differentiates this one function, so its graph, and the compile
                time of every derivative of it, is smaller.
    stacked_jacobian: (a, p) -> ([r; h; g], its Jacobian (m+ne+ni, n)), or None (then
                ``jax.jacfwd`` of ``stack``). Give it when the structure makes the
                Jacobian cheaper than n forward-mode tangents (jrider's problems: the
                per-time Jacobians of the inverse dynamics in closed form, from its pair
                form, jrider.physics.dynamics_pairs, mapped to a joint by joint).
    stacked_compact: the same function as ``stacked``, written to trace to few operations
                rather than to run fast, or None (then ``stack``). The solver uses it
                where compile time dominates run time: second derivatives and the few
                evaluations of the KKT-Newton acceleration. (jrider's problems give
                None: their ``stacked`` is itself the compact form, the inverse
                dynamics on whole link arrays, which with reverse-mode Jacobians runs as
                fast as a link-by-link walk and compiles in a fraction of its time.)
    stacked_hessian: (a, p, w) -> (n, n), the Hessian of w·[r; h; g] in a, or None (then
                ``jax.hessian`` of w·``stack_compact``). Give it when the structure makes
                second derivatives cheaper than n tangents of a gradient (jrider's
                problems: the per-time weighted Hessians of the inverse dynamics in
                closed form, from its pair form, and 10 per-time tangents of the
                equalities' gradient).
    stacked_derivatives: (a, p, weights) -> (F, JF, H): F = [r; h; g], its Jacobian JF,
                and H = the Hessian of w·F in a + JFᵀ diag(d) JF, where (w, d) =
                weights(F) (w not differentiated), or None (then ``stack_and_jacobian``,
                ``hessian`` and the product). The interior point's iteration needs all
                three at one point, its weights depending on F: give it when they share
                work (jrider's problems: the pair form's state once, and the Gram part
                summed over times with the second-order blocks).
    inequality_pairs: True declares that the nonlinear inequalities are two-sided limits,
                g = [u(a) - c1; -u(a) - c2]: the Jacobian's second half is exactly the
                negated first half (the solver's QP then does half the work). A wrong
                declaration gives the solver a wrong model: only set it when it holds.
    """

    n_params: int
    residual: Callable[[Any, Any], Any]
    equality: Optional[Callable[[Any, Any], Any]] = None
    inequality: Optional[Callable[[Any, Any], Any]] = None
    linear_A: Optional[np.ndarray] = None
    linear_b: Optional[Callable[[Any], Any]] = None
    params: Any = None
    stacked: Optional[Callable[[Any, Any], Any]] = None
    stacked_jacobian: Optional[Callable[[Any, Any], Any]] = None
    stacked_compact: Optional[Callable[[Any, Any], Any]] = None
    stacked_hessian: Optional[Callable[[Any, Any, Any], Any]] = None
    stacked_derivatives: Optional[Callable[[Any, Any, Any], Any]] = None
    inequality_pairs: bool = False

    def stack(self, a, p):
        """[r; h; g] (m+ne+ni,) at (a, p)."""
        if self.stacked is not None:
            return self.stacked(a, p)
        parts = [jnp.ravel(self.residual(a, p))]
        for fn in (self.equality, self.inequality):
            if fn is not None:
                parts.append(jnp.ravel(fn(a, p)))
        return jnp.concatenate(parts)

    def stack_and_jacobian(self, a, p):
        """([r; h; g] (m+ne+ni,), its Jacobian (m+ne+ni, n)) from one forward-mode pass."""
        if self.stacked_jacobian is not None:
            return self.stacked_jacobian(a, p)
        return _value_and_jacfwd(lambda x: self.stack(x, p), a)

    def stack_compact(self, a, p):
        """[r; h; g] from ``stacked_compact`` (or ``stack``): for derivatives whose
        compile time matters more than their run time."""
        if self.stacked_compact is not None:
            return self.stacked_compact(a, p)
        return self.stack(a, p)

    def stack_and_jacobian_compact(self, a, p):
        """``stack_compact`` and its ``jacfwd`` Jacobian, from one forward-mode pass."""
        if self.stacked_compact is None:
            return self.stack_and_jacobian(a, p)
        return _value_and_jacfwd(lambda x: self.stacked_compact(x, p), a)

    def hessian(self, a, p, w):
        """(n, n) Hessian in a of w·[r; h; g] (w (m+ne+ni,), not differentiated)."""
        if self.stacked_hessian is not None:
            return self.stacked_hessian(a, p, w)
        return jax.hessian(lambda x: jnp.dot(w, self.stack_compact(x, p)))(a)

    def derivatives(self, a, p, weights):
        """(F (M,), JF (M, n), H (n, n)) at a: F = [r; h; g], JF its Jacobian, H the
        Hessian of w·F plus JFᵀ diag(d) JF, for (w, d) = weights(F), both (M,)."""
        if self.stacked_derivatives is not None:
            return self.stacked_derivatives(a, p, weights)
        F, JF = self.stack_and_jacobian(a, p)
        w, d = weights(F)
        return F, JF, self.hessian(a, p, w) + JF.T @ (d[:, None] * JF)

    # Convenience evaluations at the default parameters.
    def objective(self, a, params=None):
        p = self.params if params is None else params
        r = self.residual(a, p)
        return jnp.sum(r * r)

    def n_equality(self) -> int:
        return 0 if self.equality is None else int(
            np.prod(np.shape(self._eval_shape(self.equality))))

    def n_inequality(self) -> int:
        return 0 if self.inequality is None else int(
            np.prod(np.shape(self._eval_shape(self.inequality))))

    def n_linear(self) -> int:
        return 0 if self.linear_A is None else int(self.linear_A.shape[0])

    def _eval_shape(self, fn):
        a = jax.ShapeDtypeStruct((self.n_params,), jnp.float64)
        return jax.eval_shape(fn, a, self.params)
