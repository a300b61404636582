"""Solver options: a frozen, hashable dataclass, so it can be a ``jit`` static argument."""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True, kw_only=True)
class SolverOptions:
    """Options of :func:`jrider.solver.solve` (all keyword-only, all hashable).

    Tolerances (all on the *scaled* problem: cost divided by its value J0 at the start,
    constraints as the NLP gives them, which it scales to O(1)):

    tol_stationarity:    ||grad_a L||_inf <= tol * max(1, ||grad f~||_inf), L the scaled
                         Lagrangian f~ + lam.h + mu.g + nu.(A a - b), f~ = |r|^2 / J0.
    tol_feasibility:     max(|h|, g+, (A a - b)+) <= tol.
    tol_complementarity: max(|min(-g, mu)|, |min(b - A a, nu)|) <= tol; the interior
                         point, once its barrier parameter can fall no further, accepts
                         IPOPT's products max((-g)+ mu, (b - A a)+ nu) <= tol instead.

    method:               "auto" (default): the interior-point method
                          (:mod:`jrider.solver.interior`, IPOPT's algorithm with exact
                          Hessians and a feasibility restoration), and, for a start where
                          it gives no verdict (neither CONVERGED nor INFEASIBLE: STALLED,
                          MAX_ITERATIONS, NON_FINITE), the augmented Lagrangian from the
                          same start (the Solution is then the augmented Lagrangian's, its
                          counts included). "interior": the interior point alone.
                          "augmented_lagrangian": the augmented Lagrangian alone. The
                          interior point is the default because on the trot it reaches
                          optima as low as the augmented Lagrangian's in a fraction of
                          its iterations and time. Under ``jit`` or ``vmap`` of
                          :func:`jrider.solver.solve` "auto" traces both methods (the
                          fallback is a ``lax.cond``, a select under vmap: the augmented
                          Lagrangian then runs for every member); called on concrete
                          arrays it runs and compiles the fallback only when needed.
    interior_dual_step:   how far the interior point's equality multipliers y move along
                          their Newton direction: "primal" (default; the primal step length,
                          as IPOPT's alpha_for_y default) or "full" (the whole step, IPOPT's
                          alpha_for_y=full). "full" converges from more random starts, in
                          fewer iterations, with the same best objective over the starts,
                          so it suits a multistart (``multistart(problem,
                          options=SolverOptions(interior_dual_step="full"))``); from a = 0
                          it reaches other, higher optima of the trot, hence not the
                          default.
    interior_max_iter:    Newton iterations of the interior-point method, restoration
                          steps included.

    Outer (augmented-Lagrangian) loop:

    max_outer:            outer iterations before MAX_ITERATIONS.
    max_inner:            inner iterations per outer iteration (a cap, not a stopping rule).
    penalty_init:         initial penalty of every nonlinear constraint.
    penalty_growth:       factor applied to a constraint's penalty when its violation did
                          not fall by ``violation_decrease``.
    violation_decrease:   required ratio new/old violation (0.25: fall by 4x).
    penalty_max:          penalty cap (1e4: a higher cap leaves the inner problems worse
                          conditioned, with no lower objective).
    multiplier_max:       safeguarding box |lam| <= max, 0 <= mu <= max (scaled units).
    inner_tol_init:       first inner tolerance (relative, like tol_stationarity); it is
                          multiplied by ``inner_tol_decrease`` every outer iteration, down
                          to the stationarity/complementarity tolerance.
    infeasible_patience:  outer iterations without a 1% fall of the best violation, with
                          every violated constraint's penalty at its cap, before INFEASIBLE.
    infeasible_violation: ... and only if that best violation exceeds this: then the
                          feasibility restoration starts (below). A violation stuck below
                          it is an inner solve that stopped short, not infeasibility: the
                          solve goes on (MAX_ITERATIONS if it never converges). 1e-3 lies
                          well above the violations at which feasible trot problems stall
                          for a few outer iterations (~1e-5) and well below those of
                          infeasible ones (~0.5). The interior point's restoration uses the
                          same threshold for its verdict, and the interior point begins
                          its restoration early at an iterate this far from feasible
                          whose barrier steps stall (:mod:`jrider.solver.interior`).
    feasibility_restoration: when the augmented Lagrangian is stuck as above, minimise the
                          violation alone (|h|^2/2 + |g+|^2/2 under A a <= b), first from
                          its point, then, if that fails, from the start: INFEASIBLE only
                          if both end above ``infeasible_violation`` (at stationary points
                          of the violation, or with less than 1 % fall per round of
                          ``max_inner`` steps); otherwise the augmented Lagrangian goes on
                          from the restored point (from the start's afresh) and that solve
                          never reports INFEASIBLE. A stall of the augmented Lagrangian
                          only shows a stationary point of the augmented Lagrangian, which
                          a feasible problem can have too. False: the verdict as soon as it
                          is stuck.

    Inner loop:

    inner_method:  "lm": projected Levenberg-Marquardt on the stacked augmented-Lagrangian
                   residual; the affine limits A a <= b are kept exactly by a small dense QP
                   per step (at n <= 100 the dense step is cheap; the only method).
    hessian:       model Hessian of the inner step: "gauss_newton" (2 JRᵀJR only),
                   "constraints" (+ the PHR-multiplier-weighted constraint Hessians, by
                   :meth:`NLP.hessian` of lam.h + mu.g: the curvature that decides a
                   constraint-dominated optimum) or "exact" (+ the residuals' second
                   order too: Newton on the AL), or "secant" (GN + a structured
                   Dennis-Gay-Welsch secant approximation of both second-order parts,
                   built from the Jacobians the LM step computes anyway: no extra
                   evaluation, no extra trace; each step uses GN or GN+S, whichever
                   predicted the last step better, as NL2SOL does). Made positive
                   definite by the absolute values of its eigenvalues if needed.
                   Default "secant": on the trot it reaches lower optima than
                   Gauss-Newton, in fewer inner iterations and less time than the exact
                   models, which also compile second derivatives.
    damping:       "marquardt" (tau * diag(H), each coordinate damped by its own
                   curvature) or "levenberg" (tau * max(diag H) * I).
    damping_init:  initial relative LM damping.
    inequality_model: how the step's model sees the PHR penalty of the nonlinear
                   inequalities, rho/2 max(0, g + mu/rho)^2: "piecewise" (each row
                   linearised inside the max, the kinks kept: the QP decides which rows
                   the step switches on or off) or "active" (Gauss-Newton curvature of the
                   rows active at the current point only, the kinks ignored). Default
                   "piecewise": the model is exact across the kinks a step crosses, and
                   on the trot it converges where "active" crawls to MAX_ITERATIONS or
                   calls a feasible weighting INFEASIBLE.
    kink_margin:   ("active" only) inequalities with g + mu/rho > -kink_margin enter the model Hessian
                   (0: only those inside the penalty's active region).
    damping_max:   relative damping at which the inner solve gives up (no descent left).
    qp_max_iter, qp_tol: interior-point QP of each LM step.
    active_tol:    an inequality counts as active when g >= -active_tol or mu > 0.

    Acceleration (:mod:`jrider.solver.polish`):

    kkt_newton_steps: Newton steps on the KKT system of the active set, with the exact
                   Hessian of the Lagrangian, tried after every outer iteration (ALGENCAN
                   practice); a point that passes the same first-order tests (and has
                   multipliers >= 0) ends the solve as CONVERGED, otherwise the augmented
                   Lagrangian goes on from where it was. The interior point uses the same
                   steps to polish an undecided, nearly feasible end. 0 disables it (and
                   its Hessian compile). It certifies points at which the augmented
                   Lagrangian alone stalls short of the stationarity tolerance.
    """

    tol_stationarity: float = 1e-8
    tol_feasibility: float = 1e-8
    tol_complementarity: float = 1e-8
    max_outer: int = 40
    max_inner: int = 200
    penalty_init: float = 10.0
    penalty_growth: float = 10.0
    violation_decrease: float = 0.25
    penalty_max: float = 1e4
    multiplier_max: float = 1e8
    inner_tol_init: float = 1e-2
    inner_tol_decrease: float = 0.1
    infeasible_patience: int = 3
    infeasible_violation: float = 1e-3
    feasibility_restoration: bool = True
    inner_method: str = "lm"
    hessian: str = "secant"
    damping: str = "marquardt"
    damping_init: float = 1e-3
    inequality_model: str = "piecewise"
    kink_margin: float = 0.0
    damping_max: float = 1e14
    qp_max_iter: int = 50
    qp_tol: float = 1e-12
    active_tol: float = 1e-6
    kkt_newton_steps: int = 5
    interior_max_iter: int = 500
    interior_dual_step: str = "primal"
    method: str = "auto"

    def __post_init__(self):
        if self.method not in ("auto", "interior", "augmented_lagrangian"):
            raise ValueError(f"method must be 'auto', 'interior' or 'augmented_lagrangian', "
                             f"not {self.method!r}")
        if self.interior_max_iter < 1:
            raise ValueError("interior_max_iter must be >= 1")
        if self.interior_dual_step not in ("primal", "full"):
            raise ValueError(f"interior_dual_step must be 'primal' or 'full', "
                             f"not {self.interior_dual_step!r}")
        if self.inner_method != "lm":
            raise ValueError(f"inner_method must be 'lm' (the only one implemented), "
                             f"not {self.inner_method!r}")
        if self.hessian not in ("gauss_newton", "constraints", "exact", "secant"):
            raise ValueError(f"hessian must be 'gauss_newton', 'constraints', 'exact' or "
                             f"'secant', not {self.hessian!r}")
        if self.inequality_model not in ("piecewise", "active"):
            raise ValueError(f"inequality_model must be 'piecewise' or 'active', "
                             f"not {self.inequality_model!r}")
        if self.damping not in ("marquardt", "levenberg"):
            raise ValueError(f"damping must be 'marquardt' or 'levenberg', not {self.damping!r}")
        for name in ("tol_stationarity", "tol_feasibility", "tol_complementarity",
                     "penalty_init", "penalty_max", "multiplier_max", "inner_tol_init",
                     "infeasible_violation"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        if not isinstance(self.feasibility_restoration, bool):
            raise ValueError(f"feasibility_restoration must be True or False, "
                             f"not {self.feasibility_restoration!r}")
        if self.kkt_newton_steps < 0:
            raise ValueError("kkt_newton_steps must be >= 0")
        if not self.penalty_growth > 1:
            raise ValueError("penalty_growth must exceed 1")
