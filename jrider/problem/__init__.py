"""The optimisation problem: joint angles as piecewise polynomials
(:mod:`~jrider.problem.parameterisation`), Gauss quadrature of the cost
(:mod:`~jrider.problem.quadrature`), the problem itself (:mod:`~jrider.problem.core`:
its functions of (a, p) in :mod:`~jrider.problem.functions`, their closed-form
derivatives in :mod:`~jrider.problem.derivatives` and :mod:`~jrider.problem.blocks`, the
trajectory at static times in :mod:`~jrider.problem.trajectory`) and starting points
(:mod:`~jrider.problem.start`); :mod:`~jrider.problem.bernstein` bounds the angles at every
instant, :mod:`~jrider.problem.refine` refines the other limits until they hold at every
instant; :mod:`~jrider.problem.conditions` holds the riding conditions (seat, stirrup,
rein, gaze)."""
from jrider.problem.conditions import Conditions
from jrider.problem.core import (
    ANGLE_BOUNDS,
    FORMULATIONS,
    GRIDS,
    LIMITS,
    PATH_SLOTS,
    POSITION_BAND,
    TERM_NAMES,
    AngleBounds,
    Problem,
    ProblemParams,
    check_params,
    limit_violations,
    normalised_weights,
    sitting_trot,
    sudden_stop,
    unit_weights,
)
from jrider.problem.parameterisation import Boundary, PiecewisePolynomial, boundary_values
from jrider.problem.refine import Refined, Round, Tolerances, refine
from jrider.problem.start import COARSE_PIECES, CoarseStart, coarse_start, projected

__all__ = ["ANGLE_BOUNDS", "AngleBounds", "GRIDS", "TERM_NAMES", "Problem", "ProblemParams",
           "check_params", "limit_violations", "normalised_weights", "sitting_trot", "sudden_stop",
           "unit_weights", "Boundary", "PiecewisePolynomial", "boundary_values", "COARSE_PIECES",
           "CoarseStart", "coarse_start", "projected", "LIMITS", "PATH_SLOTS", "POSITION_BAND",
           "Refined", "Round", "Tolerances", "refine", "Conditions", "FORMULATIONS"]
