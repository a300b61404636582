"""The riding conditions: what keeps the rider on the horse, the feet in the stirrups,
the hands on the reins and the eyes on the way ahead.

Each is a named, switchable part of a problem (:class:`Conditions`, static: it sets the
rows), with its numbers as traced :class:`~jrider.problem.core.ProblemParams` leaves
(vary them in a sweep without a recompile):

=========  ==========================================================================
seat       seed eq. 6.17: the rider's CoM keeps its t0 distance from M4 along x.
stirrup    seed eq. 6.18: the foot's CoM keeps its t0 position relative to M4.
           ``"vector"`` (x and y, as the equation writes it), ``"vertical"`` (y only,
           as its text says, "along the y-axis"), or ``"off"``.
rein       the wrist (joint F) keeps its distance to the bit, a point fixed in the
           saddle frame ahead of the rider, within +- ``rein_band`` of ``rein_length``.
           Six experienced riders in sitting trot varied that distance by 15 +- 3 mm
           over the stride (Terada, Clayton & Kato 2006, Equine and Comparative Exercise
           Physiology 3): the default band is +- 7.5 mm, a 15 mm range.
gaze       the head's pitch in the world frame stays within +- ``gaze_band`` of
           ``gaze_pitch``. In walking, running and hopping the head's pitch is held
           within about 20 deg peak to peak while the trunk moves (Pozzo, Berthoz &
           Lefort 1990, Exp Brain Res 82: 97-106; 20 deg is also the threshold of head
           stabilisation used by Dunbar et al. 2004, J Exp Biol 207: 4427): the default
           band is +- 10 deg.
=========  ==========================================================================

seat and stirrup are *drifts* (a quantity minus its t0 value: equalities on the grid,
bands of ``position_band`` at the path times); rein and gaze are *bands* about a fixed
reference, on the grid and at the path times. The defaults put the bit
``DEFAULT_REIN_LENGTH`` ahead of the wrist (along the saddle's x axis) and the gaze
reference at the head's pitch, both in the boundary posture with the saddle at t0.
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics import model as _m
from jrider.physics.kinematics import foot_com_offset, link_angles, link_origin_offsets, rider_com_offset
from jrider.problem.trajectory import without_path_times

STIRRUP = ("vector", "vertical", "off")
#: m: the default distance from the wrist to the bit (a forearm-and-rein length ahead).
DEFAULT_REIN_LENGTH = 0.55
#: m: default half-width of the rein band (a 15 mm range).
DEFAULT_REIN_BAND = 7.5e-3
#: rad: default half-width of the gaze band.
DEFAULT_GAZE_BAND = math.radians(10.0)
WRIST = _m.LINK_NAMES.index("hand")        # the wrist is the hand's origin, joint F
HEAD = _m.LINK_NAMES.index("head")
#: links from the base to the hand: the arm's reach from the L5 joint is their lengths
_REACH_JOINTS = tuple(_m.JOINT_NAMES.index(j) for j in ("T12", "D", "E", "F"))
_L5 = _m.JOINT_NAMES.index("L5")
#: the scale rows are divided by: drifts (functions.EQUALITY_SCALE is this) and the rein
#: in 1 cm, the gaze in 0.1 rad
POSITION_SCALE = 0.01
GAZE_SCALE = 0.1


@dataclasses.dataclass(frozen=True)
class Conditions:
    """Which riding conditions a problem imposes (see the module docstring).

    seat: bool; stirrup: one of STIRRUP; rein: bool; gaze: bool."""

    seat: bool = True
    stirrup: str = "vector"
    rein: bool = True
    gaze: bool = True

    def __post_init__(self):
        if self.stirrup not in STIRRUP:
            raise ValueError(f"unknown stirrup condition {self.stirrup!r}; choose one of {STIRRUP}")
        for name in ("seat", "rein", "gaze"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise TypeError(f"condition {name} must be True or False, got {getattr(self, name)!r}")

    @classmethod
    def thesis(cls) -> "Conditions":
        """The seed's conditions as jrider solves them: seat, and the stirrup along y."""
        return cls(seat=True, stirrup="vertical", rein=False, gaze=False)

    @classmethod
    def riding(cls) -> "Conditions":
        """Every condition: seat, stirrup (vector), rein, gaze."""
        return cls()

    @property
    def drifts(self) -> tuple:
        """Names of the drift conditions imposed, in row order."""
        out = ("seat x",) if self.seat else ()
        if self.stirrup == "vector":
            out += ("stirrup x",)
        if self.stirrup != "off":
            out += ("stirrup y",)
        return out

    @property
    def bands(self) -> tuple:
        """Names of the band conditions imposed, in row order."""
        return (("rein",) if self.rein else ()) + (("gaze",) if self.gaze else ())

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


# ------------------------------------------------------------------ the quantities
def drift_quantities(conditions: Conditions, model, saddle_angle, th):
    """(T, n_drift) [m]: the quantities whose drift from t0 the drift conditions bound,
    at the saddle angles (T,) and joint angles th (T, 10)."""
    cols = []
    if conditions.seat:
        cols.append(rider_com_offset(model, saddle_angle, th)[..., 0])
    if conditions.stirrup != "off":
        f = foot_com_offset(model, saddle_angle, th)
        if conditions.stirrup == "vector":
            cols.append(f[..., 0])
        cols.append(f[..., 1])
    if not cols:
        return jnp.zeros(jnp.shape(saddle_angle) + (0,))
    return jnp.stack(cols, axis=-1)


def bit_offset(saddle_angle, bit):
    """The bit relative to M4 (T, 2), world frame, from its saddle-frame position (2,)."""
    c, s = jnp.cos(saddle_angle), jnp.sin(saddle_angle)
    return jnp.stack([c * bit[0] - s * bit[1], s * bit[0] + c * bit[1]], axis=-1)


def rein_distance(model, saddle_angle, th, bit):
    """|wrist - bit| (T,) [m]."""
    d = link_origin_offsets(model, saddle_angle, th)[..., WRIST, :] - bit_offset(saddle_angle, bit)
    return jnp.sqrt(jnp.sum(d * d, axis=-1))


def head_pitch(model, saddle_angle, th):
    """The head's link angle in the world frame (T,) [rad]."""
    return link_angles(model, saddle_angle, th)[..., HEAD]


def band_quantities(conditions: Conditions, model, saddle_angle, th, p):
    """(T, n_band) the band conditions' excursions from their references: wrist-to-bit
    distance minus rein_length [m], head pitch minus gaze_pitch [rad]."""
    cols = []
    if conditions.rein:
        cols.append(rein_distance(model, saddle_angle, th, p.rein_bit) - p.rein_length)
    if conditions.gaze:
        cols.append(head_pitch(model, saddle_angle, th) - p.gaze_pitch)
    if not cols:
        return jnp.zeros(jnp.shape(saddle_angle) + (0,))
    return jnp.stack(cols, axis=-1)


def band_scales(conditions: Conditions) -> np.ndarray:
    """(n_band,) what each band row is divided by."""
    return np.array(([POSITION_SCALE] if conditions.rein else []) + ([GAZE_SCALE] if conditions.gaze else []))


def band_widths(conditions: Conditions, p):
    """(n_band,) the half-widths: rein_band [m], gaze_band [rad]."""
    w = ([p.rein_band] if conditions.rein else []) + ([p.gaze_band] if conditions.gaze else [])
    return jnp.stack([jnp.asarray(x, jnp.float64) for x in w]) if w else jnp.zeros((0,))


# ------------------------------------------------------------------ defaults, checks
def default_references(model, saddle_angle0: float, posture, rein_length=None, bit=None) -> dict:
    """The rein and gaze references of the posture (10,) with the saddle at angle
    saddle_angle0: {"rein_bit" (2,) saddle frame [m], "rein_length" [m], "gaze_pitch"
    [rad]}. rein_length defaults to DEFAULT_REIN_LENGTH, the bit to that far ahead of the wrist
    along the saddle's x axis."""
    th = jnp.asarray(posture, jnp.float64)[None]
    ang = jnp.asarray([saddle_angle0], jnp.float64)
    wrist_world = np.asarray(link_origin_offsets(model, ang, th)[0, WRIST])
    c, s = math.cos(saddle_angle0), math.sin(saddle_angle0)
    wrist_saddle = np.array([c * wrist_world[0] + s * wrist_world[1], -s * wrist_world[0] + c * wrist_world[1]])
    length = DEFAULT_REIN_LENGTH if rein_length is None else float(rein_length)
    bit = wrist_saddle + np.array([length, 0.0]) if bit is None else np.asarray(bit, np.float64)
    return {"rein_bit": bit, "rein_length": length,
            "gaze_pitch": float(np.asarray(head_pitch(model, ang, th))[0])}


def check_reach(model, bit, rein_length, rein_band) -> None:
    """Raise ValueError if no posture puts the wrist within the rein band of the bit:
    the bit's distance from the L5 joint, less the arm's and trunk's reach, exceeds
    rein_length + rein_band (or the bit is too close for the rein to be taut)."""
    bit = np.asarray(bit, np.float64)
    placement = np.asarray(model.joint_placement)
    reach = float(sum(np.linalg.norm(placement[j]) for j in _REACH_JOINTS))
    dist = float(np.linalg.norm(bit - placement[_L5]))
    if dist > reach + rein_length + rein_band or dist < rein_length - rein_band - reach:
        raise ValueError(
            f"the arm cannot reach the rein: the bit at ({bit[0]:.3f}, {bit[1]:.3f}) m (saddle "
            f"frame) is {dist:.3f} m from the L5 joint, the trunk and arm reach {reach:.3f} m, "
            f"and the rein is {rein_length:.3f} +- {rein_band:.4f} m")


class Excursions(NamedTuple):
    """The conditions along a trajectory, for the dense checks. drift (T, n_drift) [m]:
    |quantity - its t0 value|, in Conditions.drifts order; drift_value (T, n_drift) the
    quantities; band (T, n_band): |excursion| - half-width (> 0 = broken) [m or rad], in
    Conditions.bands order; band_value (T, n_band) the excursions."""

    drift: np.ndarray
    drift_value: np.ndarray
    band: np.ndarray
    band_value: np.ndarray


def _quantities(conditions: Conditions, model, saddle_angle, th, p):
    return (drift_quantities(conditions, model, saddle_angle, th),
            band_quantities(conditions, model, saddle_angle, th, p), band_widths(conditions, p))


# one program per (conditions, T): op by op, the dense checks of a report or a sweep's
# members cost seconds of dispatch
_quantities_jit = jax.jit(_quantities, static_argnums=0)


def excursions(conditions: Conditions, model, saddle_angle, th, p) -> Excursions:
    """The :class:`Excursions` at the saddle angles (T,) and joint angles (T, 10), the
    first time being t0."""
    q, v, width = jax.device_get(_quantities_jit(
        conditions, model, jnp.asarray(saddle_angle, jnp.float64), jnp.asarray(th, jnp.float64),
        without_path_times(p)))
    return Excursions(np.abs(q - q[:1]), q, np.abs(v) - width, v)
