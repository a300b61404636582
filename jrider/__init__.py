"""jrider: a biomechanical horse-rider model and trajectory optimiser in JAX."""
from jrider import (
    _config,  # noqa: F401  (enables float64 before anything else)
    inverse,
    saddle,
    sweep,  # callable module: jrider.sweep(problem, ...)
)
from jrider import solver as _solver
from jrider._version import __version__
from jrider.inverse import Target, WeightFit, fit_weights
from jrider.physics import (
    BaseState,
    DynamicsResult,
    RiderModel,
    data,
    default_model,
    foot_com_offset,
    forward_kinematics,
    inverse_dynamics,
    make_model,
    rider_com_offset,
    rnea,
    to_mjcf,
    to_urdf,
)
from jrider.problem import (
    CoarseStart,
    Conditions,
    PiecewisePolynomial,
    Problem,
    ProblemParams,
    Refined,
    Tolerances,
    boundary_values,
    coarse_start,
    refine,
    sitting_trot,
    sudden_stop,
)
from jrider.report.sensitivity import Sensitivity, sensitivity
from jrider.solver import KKT, NLP, Solution, SolverOptions, Status, degeneracy, objective_gradient
from jrider.sweep import multistart


def solve(problem, *, x0=None, params=None, options=None) -> Solution:
    """Solve a :class:`Problem` (or a bare :class:`NLP`) with jrider's solver (the interior
    point, with the augmented Lagrangian as its fallback); see :func:`jrider.solver.solve`.
    x0 defaults to a = 0 (:func:`coarse_start` gives another start). Check ``sol.status`` /
    ``sol.converged``. Differentiable in ``params`` (jvp, grad, jacfwd, vjp, under jit and
    vmap; :mod:`jrider.solver.implicit`): NaN derivatives where it did not converge."""
    nlp = problem.nlp if isinstance(problem, Problem) else problem
    if params is None and isinstance(problem, Problem):
        params = problem.params
    return _solver.solve(nlp, x0=x0, params=params, options=options)

__all__ = [
    "BaseState", "NLP", "RiderModel", "default_model", "make_model", "forward_kinematics",
    "rider_com_offset", "foot_com_offset", "DynamicsResult", "inverse_dynamics", "rnea",
    "to_urdf", "to_mjcf", "saddle", "PiecewisePolynomial", "boundary_values", "Problem",
    "ProblemParams", "sitting_trot", "sudden_stop", "solve", "Solution", "SolverOptions",
    "Status", "KKT", "data", "sweep", "multistart", "coarse_start", "CoarseStart", "refine", "Refined", "Tolerances",
    "Conditions", "sensitivity", "Sensitivity", "degeneracy", "objective_gradient", "fit_weights", "Target", "WeightFit", "inverse", "__version__",
]
