"""jrider's constrained least-squares solver: an interior-point method (IPOPT's algorithm)
with the augmented Lagrangian as its fallback.

    sol = solve(nlp, x0=None, params=None, options=SolverOptions(...))

``solve`` is jit-compiled per (NLP structure, options) and may itself be called under
``jax.jit`` / ``jax.vmap`` (over x0 and/or params).

Modules: :mod:`~jrider.solver.interior` (the interior point), :mod:`~jrider.solver.outer`
and :mod:`~jrider.solver.inner` (the augmented Lagrangian's outer loop and inner
Levenberg-Marquardt iteration), :mod:`~jrider.solver.polish` (the KKT-Newton polish),
and their shared parts: :mod:`~jrider.solver.common` (sizes, feasibility, fraction to
the boundary), :mod:`~jrider.solver.qp` (the step QP, the projected start),
:mod:`~jrider.solver.lm` (the projected Levenberg-Marquardt step); the problem
(:mod:`~jrider.solver.nlp`), the options and the result.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jrider.solver.nlp import NLP
from jrider.solver.options import SolverOptions
from jrider.solver.result import KKT, Solution, Status, decided

__all__ = ["solve", "degeneracy", "objective_gradient", "NLP", "SolverOptions", "Solution", "Status", "KKT"]


class _Structure:
    """Hashable static handle for an NLP's structure: its functions (by identity), size
    and affine matrix (by value), not its default params. NLPs that differ only in
    ``params`` (``dataclasses.replace(nlp, params=...)``) share one compilation."""

    __slots__ = ("obj", "key")

    def __init__(self, nlp):
        A = None if nlp.linear_A is None else np.asarray(nlp.linear_A, np.float64)
        self.obj = dataclasses.replace(nlp, params=None)
        self.key = (nlp.n_params, nlp.residual, nlp.equality, nlp.inequality, nlp.linear_b,
                    nlp.stacked, nlp.stacked_jacobian, nlp.stacked_compact, nlp.stacked_hessian,
                    nlp.inequality_pairs,
                    None if A is None else (A.shape, A.tobytes()))

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _Structure) and other.key == self.key


def _solve_al(handle, options, x0, params):
    from jrider.solver.outer import solve_impl
    return solve_impl(handle.obj, x0, params, options)


def _solve_interior(handle, options, x0, params, warm):
    from jrider.solver.interior import interior_point
    return interior_point(handle.obj, x0, params, options, warm=warm)


def _interior_unpolished(handle, options, x0, params, warm):
    from jrider.solver.interior import interior_point
    return interior_point(handle.obj, x0, params, options, warm=warm, polish=False)


def _polish_end(handle, options, end, sol, params):
    from jrider.solver.interior import polish_end
    return polish_end(handle.obj, end, sol, params, options)


def _solve_auto(handle, options, x0, params, warm):
    """Both methods in one trace: the augmented Lagrangian where the interior point gave
    no verdict (a lax.cond: a select of both under vmap)."""
    sol = _solve_interior(handle, options, x0, params, warm)
    return jax.lax.cond(decided(sol.status), lambda: sol,
                        lambda: _solve_al(handle, options, x0, params))


_solve_jit = jax.jit(_solve_al, static_argnums=(0, 1))
_solve_interior_jit = jax.jit(_solve_interior, static_argnums=(0, 1))
_solve_auto_jit = jax.jit(_solve_auto, static_argnums=(0, 1))
_interior_unpolished_jit = jax.jit(_interior_unpolished, static_argnums=(0, 1))
_polish_end_jit = jax.jit(_polish_end, static_argnums=(0, 1))


def _traced(tree) -> bool:
    return any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(tree))


def _solve_interior_host(handle, options, x0, params, warm) -> Solution:
    """The interior point from concrete inputs: the end-of-loop polish is a program of
    its own, compiled and run only when the loop's end needs it (few solves do)."""
    from jrider.solver.interior import needs_polish
    sol, end = _interior_unpolished_jit(handle, options, x0, params, warm)
    if needs_polish(np.asarray(sol.status), np.asarray(sol.max_violation), options):
        sol = _polish_end_jit(handle, options, end, sol, params)
    return sol


def _dispatch(handle, options, x0, params, warm) -> Solution:
    """The solve by ``options.method``, from concrete or traced inputs."""
    if options.method == "augmented_lagrangian":
        return _solve_jit(handle, options, x0, params)
    traced = _traced((x0, params, warm))
    if options.method == "interior":
        if traced:
            return _solve_interior_jit(handle, options, x0, params, warm)
        return _solve_interior_host(handle, options, x0, params, warm)
    if traced:
        return _solve_auto_jit(handle, options, x0, params, warm)
    sol = _solve_interior_host(handle, options, x0, params, warm)
    if np.all(decided(np.asarray(sol.status))):
        return sol
    return _solve_jit(handle, options, x0, params)


def _tangent(handle, sol, params, dparams):
    """The tangent of a*, the residual and the multipliers (objective: NaN-free zeros
    here; its own program is :func:`_objective_tangent`)."""
    from jrider.solver.implicit import factors, tangent
    tan = tangent(handle.obj, sol, params, factors(handle.obj, sol, params), dparams)
    return tan._replace(objective=jnp.zeros_like(tan.objective))


def _objective_tangent(handle, sol, params, dparams):
    from jrider.solver.implicit import objective_tangent
    return objective_tangent(handle.obj, sol, params, dparams)


# two programs: the gradient of J* alone needs no factorisation, and under jit the
# unused one is removed
_tangent_jit = jax.jit(_tangent, static_argnums=0)
_objective_tangent_jit = jax.jit(_objective_tangent, static_argnums=0)


def _degeneracy(handle, sol, params):
    from jrider.solver.implicit import factors
    return factors(handle.obj, sol, params).degeneracy


_degeneracy_jit = jax.jit(_degeneracy, static_argnums=0)


def _objective_gradient(handle, sol, params):
    from jrider.solver.implicit import objective_gradient as _gradient
    return _gradient(handle.obj, sol, params)


_objective_gradient_jit = jax.jit(_objective_gradient, static_argnums=0)


def objective_gradient(nlp, sol: Solution, *, params=None):
    """dJ*/dparams of a solution (a pytree like params) by the envelope theorem: the
    gradient of the Lagrangian in the parameters at the optimum, equal to
    ``jax.grad`` of ``solve(...).objective`` for the cost of one gradient of the
    problem's functions (no Hessian). NaN where ``sol`` did not converge."""
    params = nlp.params if params is None else params      # a Problem's own, or the NLP's
    nlp = getattr(nlp, "nlp", nlp)
    return _objective_gradient_jit(_Structure(nlp), sol, params)


def degeneracy(nlp, sol: Solution, *, params=None):
    """What makes the derivative of ``sol`` ill-defined: a
    :class:`~jrider.solver.implicit.Degeneracy` (weakly active constraints, a dependent
    active set, a singular or indefinite reduced Hessian; ``.degenerate`` any of them).
    Costs one Hessian of the Lagrangian and an SVD of the active Jacobian, which is why
    a solve does not compute it. vmap it over a batched Solution."""
    params = nlp.params if params is None else params      # a Problem's own, or the NLP's
    nlp = getattr(nlp, "nlp", nlp)
    return _degeneracy_jit(_Structure(nlp), sol, params)


def _zero_tangent(x):
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, jax.dtypes.float0)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _differentiable(handle, options, x0, params, warm) -> Solution:
    return _dispatch(handle, options, x0, params, warm)


@_differentiable.defjvp
def _differentiable_jvp(handle, options, primals, tangents):
    """The tangent of a solution by the implicit function theorem
    (:mod:`jrider.solver.implicit`); the start's tangent does not enter (a* is locally
    independent of x0). Diagnostic fields (max_violation, kkt, cost_scale, counts,
    status, active sets) carry zero tangents."""
    x0, params, warm = primals
    sol = _dispatch(handle, options, x0, params, warm)
    tan = _tangent_jit(handle, sol, params, tangents[1])
    tan = tan._replace(objective=_objective_tangent_jit(handle, sol, params, tangents[1]))
    zero = jax.tree_util.tree_map(_zero_tangent, sol)
    return sol, zero._replace(**tan._asdict())


def solve(nlp, *, x0=None, params=None, options: SolverOptions | None = None,
          warm_start=False) -> Solution:
    """Solve min |r(a,p)|^2 s.t. h = 0, g <= 0, A a <= b(p) (a :class:`jrider.solver.nlp.NLP`).

    x0: (n,) start (default zeros; projected onto A a <= b if outside); params: the
    parameter pytree (default ``nlp.params``); options: :class:`SolverOptions`.
    warm_start: a bool (or a traced bool scalar: no new compile either way) saying that
    x0 is the solution of a nearby problem (the same one with more constraints, as in
    :func:`jrider.refine`'s later rounds, or other weights). The interior point then
    starts its inequality multipliers at 1 (IPOPT's ``bound_mult_init_val``) rather than
    on the central path (mu0 / slack), and where that attempt ends without a verdict, or
    has none after interior_max_iter // 5 iterations, it starts again from x0 as a cold
    solve does (the Solution counts both attempts' iterations). The augmented
    Lagrangian ignores it.
    Returns a :class:`Solution`; check ``status`` / ``converged``. The method is
    ``options.method`` ("auto": interior point, then the augmented Lagrangian from the
    same start if that ended neither CONVERGED nor INFEASIBLE; see SolverOptions).

    Differentiable in ``params`` (``jax.jvp``, ``jacfwd``, ``grad``, ``vjp``, under
    ``jit`` and ``vmap``): the tangents of params, objective, residual and multipliers
    come from the implicit function theorem on the KKT system of the active set found
    (:mod:`jrider.solver.implicit`); they are NaN where status is not CONVERGED, and
    :func:`degeneracy` says where they are one-sided or not unique. The other fields
    (diagnostics, counts, status, active sets) and x0 carry no derivative.

    Called with concrete arrays, the interior point's end-of-loop KKT polish is compiled
    as a program of its own, only by a solve whose loop ends undecided and nearly feasible
    (results bit-identical to the traced path, which keeps it in the program): most
    solves then compile only the loop's program.
    """
    nlp = getattr(nlp, "nlp", nlp)          # a jrider Problem carries its NLP
    _warn_if_overdetermined(nlp)
    options = SolverOptions() if options is None else options
    params = nlp.params if params is None else params
    x0 = jnp.zeros((nlp.n_params,), jnp.float64) if x0 is None else x0
    return _differentiable(_Structure(nlp), options, jnp.asarray(x0, jnp.float64), params,
                           _warm_flag(warm_start))


def _warn_if_overdetermined(nlp) -> None:
    """A RuntimeWarning where the equality constraints outnumber the unknowns: no point
    satisfies them unless they are dependent (IPOPT refuses such a problem as
    Not_Enough_Degrees_Of_Freedom), so the solve can only end without CONVERGED."""
    ne = nlp.n_equality()
    if ne > nlp.n_params:
        import warnings
        warnings.warn(f"{ne} equality constraints on {nlp.n_params} unknowns: the problem is "
                      "over-determined; expect no CONVERGED solve", RuntimeWarning, stacklevel=3)


def warm_start_flag(warm_start) -> bool:
    """A host-side ``warm_start`` (of :func:`jrider.sweep.sweep`, :func:`jrider.refine`)
    as a bool; a TypeError naming it unless it is a Python or numpy bool."""
    if not isinstance(warm_start, (bool, np.bool_)):
        raise TypeError(f"warm_start must be True or False, got {warm_start!r}")
    return bool(warm_start)


def _warm_flag(warm_start):
    """warm_start as a bool scalar array: a Python or numpy bool, or a bool array of shape ()."""
    if isinstance(warm_start, (bool, np.bool_)):
        return np.asarray(warm_start)
    if getattr(warm_start, "dtype", None) == jnp.bool_ and getattr(warm_start, "shape", None) == ():
        return warm_start
    raise TypeError(f"warm_start must be a bool or a bool scalar array, got {warm_start!r}")
