"""The augmented Lagrangian's loop state and problem context, shared by its outer loop
(:mod:`jrider.solver.outer`) and its inner iteration (:mod:`jrider.solver.inner`)."""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.solver.common import Sizes, sizes
from jrider.solver.nlp import NLP
from jrider.solver.options import SolverOptions
from jrider.solver.result import Solution


@dataclasses.dataclass(frozen=True, eq=False)
class Context:
    """The problem as the augmented Lagrangian's functions see it, fixed for one solve."""

    nlp: NLP
    p: Any                   # the NLP's parameter pytree
    opt: SolverOptions
    sz: Sizes
    A: np.ndarray | None     # (nl, n) static affine limits A a <= b, None if nl = 0
    b: jax.Array             # (nl,)
    eps0: float              # first inner tolerance
    tol_floor: float         # last inner tolerance

    def evaluate(self, a):
        """([r; h; g] (m+ne+ni,), its Jacobian (m+ne+ni, n)) at a."""
        return self.nlp.stack_and_jacobian(a, self.p)


def context(nlp: NLP, p, opt: SolverOptions) -> Context:
    """The augmented Lagrangian's :class:`Context` for ``nlp`` at params p."""
    sz = sizes(nlp, p)
    dt = jnp.float64
    A = None if sz.nl == 0 else np.asarray(nlp.linear_A, dtype=np.float64)
    b = jnp.zeros((0,), dt) if sz.nl == 0 else jnp.ravel(jnp.asarray(nlp.linear_b(p), dt))
    tol_floor = min(opt.tol_stationarity, opt.tol_complementarity)
    eps0 = opt.inner_tol_init if (sz.ne + sz.ni) else tol_floor
    return Context(nlp=nlp, p=p, opt=opt, sz=sz, A=A, b=b, eps0=eps0, tol_floor=tol_floor)


class Iterate(NamedTuple):
    """The current point (finite, inside the affine limits) and the raw values there."""

    x: jax.Array          # (n,)
    F: jax.Array          # (m+ne+ni,) [r; h; g]
    JF: jax.Array         # (m+ne+ni, n)
    inv_J0: jax.Array     # 1 / cost scale


class Outer(NamedTuple):
    """What the outer updates change (scaled units)."""

    lam: jax.Array        # (ne,) equality multipliers
    mu: jax.Array         # (ni,) inequality multipliers, >= 0
    rho_e: jax.Array      # (ne,) penalties
    rho_i: jax.Array      # (ni,)
    viol_e: jax.Array     # (ne,) per-constraint violation at the previous outer update
    viol_i: jax.Array     # (ni,)
    eps: jax.Array        # inner tolerance


class Inner(NamedTuple):
    """The inner Levenberg-Marquardt solve in progress."""

    tau_rel: jax.Array    # relative damping
    nielsen: jax.Array    # Nielsen's growth factor
    S: jax.Array          # (n, n) secant curvature (hessian="secant"), else (0, 0)
    use_S: jax.Array      # NL2SOL switch: the model with S predicted the last step better
    it: jax.Array         # inner iterations of this outer iteration
    stalled: jax.Array    # last accepted step did not move x
    fresh: jax.Array      # x or the step's data changed since the last proposal
    x_nu: jax.Array       # (nl,) best (stat, comp) affine-multiplier estimate at x
    x_stat: jax.Array
    x_comp: jax.Array
    n_nonfinite: jax.Array  # non-finite trial points since the last accepted step


class Test(NamedTuple):
    """The last outer update's first-order test."""

    nu: jax.Array         # (nl,) affine-limit multipliers
    stat: jax.Array
    comp: jax.Array
    feas: jax.Array


class Best(NamedTuple):
    """The least-violation point of the outer updates (returned on INFEASIBLE)."""

    x: jax.Array
    F: jax.Array
    nu: jax.Array
    lam: jax.Array
    mu: jax.Array
    feas: jax.Array
    stat: jax.Array
    comp: jax.Array
    stall: jax.Array      # outer updates without a 1 % fall of best feas


class Progress(NamedTuple):
    """Counters."""

    k: jax.Array          # outer iterations (restoration rounds included)
    inner_total: jax.Array  # inner iterations of the finished outer iterations
    started: jax.Array    # x has been evaluated (the first iteration does that)


class Restoration(NamedTuple):
    """The feasibility restoration (module docstring)."""

    active: jax.Array     # the steps minimise the violation alone
    restored: jax.Array   # a restoration reached violation <= infeasible_violation
    feas: jax.Array       # violation at the start of the current restoration round
    phase: jax.Array      # 1: from where the augmented Lagrangian stalled, 2: from the start
    x_start: jax.Array    # (n,) the projected start


class LoopState(NamedTuple):
    """The augmented Lagrangian's loop state. ``status``, ``done`` and ``pause`` are top
    level: the sweep's scheduler reads and sets ``done`` (a finished solve is frozen)."""

    iterate: Iterate
    outer: Outer
    inner: Inner
    test: Test
    best: Best
    progress: Progress
    status: jax.Array     # Status code
    done: jax.Array
    pause: jax.Array      # an outer update just happened: the end of a round
    resto: Restoration


class Carry(NamedTuple):
    """A solve in progress (a pytree, so it jits and vmaps): the loop state and the
    Solution that state gives (updated at the end of every round)."""

    state: LoopState
    solution: Solution
