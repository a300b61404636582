"""jrider: a biomechanical horse-rider model and trajectory optimiser in JAX."""
from jrider import _config  # noqa: F401  (enables float64 before anything else)
from jrider import data
from jrider.types import BaseState
from jrider.nlp import NLP
from jrider.model import RiderModel, default_model, make_model
from jrider.kinematics import forward_kinematics, rider_com_offset, foot_com_offset
from jrider.dynamics import DynamicsResult, inverse_dynamics, rnea
from jrider.export import to_mjcf, to_urdf
from jrider import saddle
from jrider.parameterisation import PiecewisePolynomial, boundary_values
from jrider.problem import Problem, ProblemParams, sitting_trot, sudden_stop
from jrider.solver import KKT, Solution, SolverOptions, Status
from jrider import sweep                    # callable module: jrider.sweep(problem, ...)
from jrider.sweep import multistart
from jrider.start import CoarseStart, coarse_start


def solve(problem, *, x0=None, params=None, options=None) -> Solution:
    """Solve a :class:`Problem` (or a bare :class:`NLP`) with jrider's solver (the interior
    point, with the augmented Lagrangian as its fallback); see :func:`jrider.solver.solve`.
    x0 defaults to a = 0 (:func:`coarse_start` gives another start). Check ``sol.status`` /
    ``sol.converged``."""
    from jrider import solver as _solver
    nlp = problem.nlp if isinstance(problem, Problem) else problem
    if params is None and isinstance(problem, Problem):
        params = problem.params
    return _solver.solve(nlp, x0=x0, params=params, options=options)

__version__ = "0.1.0"
__all__ = [
    "BaseState", "NLP", "RiderModel", "default_model", "make_model", "forward_kinematics",
    "rider_com_offset", "foot_com_offset", "DynamicsResult", "inverse_dynamics", "rnea",
    "to_urdf", "to_mjcf", "saddle", "PiecewisePolynomial", "boundary_values", "Problem",
    "ProblemParams", "sitting_trot", "sudden_stop", "solve", "Solution", "SolverOptions",
    "Status", "KKT", "sweep", "multistart", "coarse_start", "CoarseStart", "__version__",
]
