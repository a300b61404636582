"""A trajectory's angles and inverse dynamics at static times.

The angles at times fixed when a problem is built are affine maps of (a, b)
(:meth:`PiecewisePolynomial.design_matrices`); the saddle's motion and the rider model
come from the traced parameters ``p`` (:class:`jrider.problem.core.ProblemParams`).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics.dynamics import DynamicsResult, rnea_rows
from jrider.physics.kinematics import foot_com_offset, rider_com_offset
from jrider.physics.types import BaseState
from jrider.problem.parameterisation import AffineMap, boundary_values

__all__ = ["Evaluation", "SaddleRows", "Motion", "saddle_rows", "dynamics_at", "evaluate"]


class Evaluation(NamedTuple):
    """Trajectory quantities at a set of times t (T,): angles/rates/accelerations (T, 10),
    torques (T, 10), horse_force (T, 2), horse_moment (T,), base (BaseState over T),
    rider_com and foot_com (T, 2) relative to M4."""

    t: jax.Array
    theta: jax.Array
    theta_dot: jax.Array
    theta_ddot: jax.Array
    torques: jax.Array
    horse_force: jax.Array
    horse_moment: jax.Array
    base: BaseState
    rider_com: jax.Array
    foot_com: jax.Array


class SaddleRows(NamedTuple):
    """The saddle's state at T times: base (vector fields (T, 2)) and rows, the same in
    the component-first layout of jrider.physics.dynamics.rnea_rows ((2, T))."""

    base: BaseState
    rows: BaseState


class Motion(NamedTuple):
    """Angles, rates, accelerations (T, 10) at T times, the saddle's state there
    (BaseState, fields (T, 2) / (T,)) and the inverse dynamics (rows layout: torques
    (10, T), horse_force (2, T), horse_moment (T,))."""

    theta: jax.Array
    theta_dot: jax.Array
    theta_ddot: jax.Array
    base: BaseState
    result: DynamicsResult


def saddle_rows(p, t) -> SaddleRows:
    """The saddle's state at the times t (T,) [s] of p.saddle, in both layouts."""
    base = p.saddle.state(jnp.asarray(t))
    rows = BaseState(base.position.T, base.velocity.T, base.acceleration.T,
                     base.angle, base.rate, base.angular_acceleration)
    return SaddleRows(base, rows)


def dynamics_at(maps, t, a, b, p, rnea=rnea_rows) -> Motion:
    """The motion and inverse dynamics at the times t (T,) [s], from the angle maps there
    (AffineMap per order 0, 1, 2), the parameters a (n,) and boundary values b (10, 2, 3).
    rnea: jrider.physics.dynamics.rnea_rows or its compact form."""
    th, thd, thdd = (m(a, b) for m in maps)
    base, rows = saddle_rows(p, t)
    out = rnea(p.model, rows, th.T, thd.T, thdd.T)
    return Motion(th, thd, thdd, base, out)


def evaluate(spec, t, a, p) -> Evaluation:
    """The :class:`Evaluation` of a (n,) at times t (T,) [s] in [spec.t0, spec.tf]."""
    t = np.ascontiguousarray(t, np.float64)
    return _evaluate_jit(design_at(spec, t.tobytes()), t, a, without_path_times(p))


@functools.lru_cache(maxsize=4)
def design_at(spec, times: bytes) -> tuple:
    """spec.design_matrices at the float64 times given by their bytes, as device arrays,
    kept: a dense check evaluates one grid many times (a refined sweep, every member of
    every round), and building its maps (3 x (10 T, n) for T = 1201) cost more than
    evaluating it."""
    maps = spec.design_matrices(np.frombuffer(times, np.float64))
    return tuple(AffineMap(jnp.asarray(m.G), jnp.asarray(m.H)) for m in maps)


def without_path_times(p):
    """ProblemParams p with no path times. They say where limits are imposed, not what
    the motion is; without them, one compilation of a dense evaluation serves problems
    of every number of path slots."""
    return p if np.shape(p.path_times) == (0,) else p.replace(path_times=np.zeros(0))


def _evaluate_impl(maps, t, a, p) -> Evaluation:
    b = boundary_values(p.posture, p.rate, p.acceleration)
    th, thd, thdd, base, out = dynamics_at(maps, t, a, b, p)
    return Evaluation(
        t=jnp.asarray(t), theta=th, theta_dot=thd, theta_ddot=thdd, torques=out.torques.T,
        horse_force=out.horse_force.T, horse_moment=out.horse_moment, base=base,
        rider_com=rider_com_offset(p.model, base.angle, th),
        foot_com=foot_com_offset(p.model, base.angle, th))


# The maps and times are arguments, not constants: one compilation per shape.
_evaluate_jit = jax.jit(_evaluate_impl)
