"""Plain data types shared along the pipeline (model + saddle -> problem -> solver).

All are NamedTuples, hence JAX pytrees: they pass through ``jit``/``vmap`` unchanged and
may carry arbitrary leading batch axes.
"""
from __future__ import annotations

from typing import NamedTuple

import jax


class BaseState(NamedTuple):
    """Motion of link 1 (saddle + pelvis) at saddle marker M4, world frame (x fwd, y down).

    position, velocity, acceleration: (..., 2) in m, m/s, m/s^2 (of point M4).
    angle, rate, angular_acceleration: (...,) in rad, rad/s, rad/s^2 (angle of link 1's u1
    axis from world +x toward +y).
    """

    position: jax.Array
    velocity: jax.Array
    acceleration: jax.Array
    angle: jax.Array
    rate: jax.Array
    angular_acceleration: jax.Array
