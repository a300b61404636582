"""The rider model: static topology (numpy) and physical parameters (traced JAX arrays).

Following MuJoCo MJX's model/data split, the tree (parents, which link a load acts on)
is fixed numpy data, and every physical number is a leaf of the :class:`RiderModel`
pytree, so ``jax.vmap``/``jax.grad`` over anthropometry, loads or gravity need no
recompilation.

Frames: each link's frame has its origin at its proximal joint (link 1: saddle marker M4)
and u1 along the link's axis toward its distal end (link 1: forward along the saddle).
Link angles: phi_child = phi_parent + theta_joint + offset_joint. World frame: x forward,
y down (gravity +y).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jrider import _config  # noqa: F401
from jrider.physics import data

N_LINKS = 11
N_JOINTS = 10
LINK_NAMES = data.LINK_NAMES
JOINT_NAMES = data.JOINT_NAMES
LINK_PARENT = np.array(data.LINK_PARENT, dtype=np.int32)
#: parent link of each joint (joint j's child is link j + 1)
JOINT_PARENT = LINK_PARENT[1:]

# Ancestry: ANCESTRY[i, j] = 1 if joint j lies on the path from link 1 to link i.
ANCESTRY = np.zeros((N_LINKS, N_JOINTS))
for _i in range(1, N_LINKS):
    _k = _i
    while _k > 0:
        ANCESTRY[_i, _k - 1] = 1.0
        _k = int(LINK_PARENT[_k])
#: SUBTREE[j, k] = 1 if link k is carried by joint j (k in the subtree of link j + 1).
SUBTREE = ANCESTRY.T.copy()

# External loads: which link each force acts on, and in which link's frame its direction
# is given (-1: world frame); which magnitude (LOAD_KINDS) scales it.
LOAD_KINDS = ("stirrup", "knee_friction", "rein")
LOAD_NAMES = ("stirrup_on_foot", "stirrup_on_saddle", "knee_friction", "rein")
LOAD_LINK = np.array([3, 0, 1, 8], dtype=np.int32)
LOAD_FRAME = np.array([3, 3, -1, 8], dtype=np.int32)
LOAD_KIND = np.array([0, 0, 1, 2], dtype=np.int32)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RiderModel:
    """Physical parameters of the 11-link planar rider (SI units, every field traced).

    mass (11,) kg; inertia (11,) kg m^2 planar, about each CoM; com (11, 2) m in link frame;
    joint_placement (10, 2) m: joint j's origin in its parent's frame; joint_offset (10,) rad;
    saddle_mass () kg, saddle_com (2,) m (link-1 frame), saddle_inertia () kg m^2 (added to
    link 1 in the dynamics; the saddle is not part of the rider's CoM);
    load_point (4, 2) m in the frame of the loaded link (LOAD_LINK); load_direction (4, 2)
    unit vectors in the frame LOAD_FRAME (-1 = world); load_magnitude (3,) N for
    LOAD_KINDS; gravity (2,) m/s^2, world frame.
    Leading batch axes on every leaf are allowed (a batch of riders for ``vmap``).
    """

    mass: jax.Array
    inertia: jax.Array
    com: jax.Array
    joint_placement: jax.Array
    joint_offset: jax.Array
    saddle_mass: jax.Array
    saddle_com: jax.Array
    saddle_inertia: jax.Array
    load_point: jax.Array
    load_direction: jax.Array
    load_magnitude: jax.Array
    gravity: jax.Array

    link_names = LINK_NAMES
    joint_names = JOINT_NAMES
    load_names = LOAD_NAMES

    @property
    def rider_mass(self):
        """Total mass of the rider's segments (saddle excluded), kg."""
        return jnp.sum(self.mass, axis=-1)

    def replace(self, **changes) -> "RiderModel":
        return dataclasses.replace(self, **changes)

    def with_loads(self, *, stirrup=None, knee_friction=None, rein=None) -> "RiderModel":
        """A copy with some load magnitudes (N) changed; the others are kept."""
        mag = self.load_magnitude
        for i, v in enumerate((stirrup, knee_friction, rein)):
            if v is not None:
                mag = mag.at[..., i].set(v)
        return self.replace(load_magnitude=mag)


def scaled_model(model: RiderModel, *, body_mass=1.0, height=1.0) -> RiderModel:
    """The rider scaled by geometric similarity (Winter 2009, ch. 4: segment masses are
    fixed fractions of body mass, segment lengths of stature): body_mass and height are
    factors of ``model``'s body mass and stature. Masses scale by body_mass; lengths (CoM
    positions, joint placements, load points) by height; inertias by body_mass height^2;
    the stirrup and knee-friction forces, which bear the rider's weight, by body_mass;
    the rein tension, the saddle and gravity are kept. Factors may be traced (vmap)."""
    m, h = jnp.asarray(body_mass, jnp.float64), jnp.asarray(height, jnp.float64)
    if not isinstance(m, jax.core.Tracer) and not isinstance(h, jax.core.Tracer):
        for name, v in (("body_mass", m), ("height", h)):
            if not (np.all(np.isfinite(np.asarray(v))) and np.all(np.asarray(v) > 0)):
                raise ValueError(f"scaled_model: {name} must be a factor > 0, got {np.asarray(v)}")
    weight_borne = jnp.array([1.0, 1.0, 0.0])          # LOAD_KINDS: stirrup, knee friction, rein
    return model.replace(
        mass=model.mass * m, inertia=model.inertia * m * h ** 2, com=model.com * h,
        joint_placement=model.joint_placement * h, load_point=model.load_point * h,
        load_magnitude=model.load_magnitude * (1.0 + weight_borne * (m - 1.0)))


def joint_index(name: str) -> int:
    """Index of a joint in q by name (case-insensitive), e.g. 'L5' -> 3."""
    names = [n.lower() for n in JOINT_NAMES]
    if name.lower() not in names:
        raise KeyError(f"unknown joint name {name!r}; known joints: {', '.join(JOINT_NAMES)}")
    return names.index(name.lower())


def link_index(name: str) -> int:
    """Index of a link by name, e.g. 'foot' -> 3."""
    if name not in LINK_NAMES:
        raise KeyError(f"unknown link name {name!r}; known links: {', '.join(LINK_NAMES)}")
    return LINK_NAMES.index(name)


def _cm(x):
    return 0.01 * np.asarray(x, dtype=np.float64)


def _default_arrays(bilateral: bool, saddle: bool, loads: bool):
    d = data
    k = 2.0 if bilateral else 1.0
    seg = ("pelvis",) + LINK_NAMES[1:]
    mass = np.array([d.SEGMENT_MASS_KG[s] * (k if s in d.BILATERAL_LINKS else 1.0) for s in seg])
    inertia = 1e-4 * np.array(
        [d.SEGMENT_IYY_KGCM2[s] * (k if s in d.BILATERAL_LINKS else 1.0) for s in seg])
    length = {s: 0.01 * d.SEGMENT_LENGTH_CM[s] for s in d.SEGMENT_LENGTH_CM}

    com = np.zeros((N_LINKS, 2))
    com[0] = (0.0, -_cm(d.PELVIS_COM_HEIGHT_CM))     # up is -u2 on link 1
    for i, s in enumerate(LINK_NAMES[1:], start=1):
        com[i] = (d.COM_FRACTION[s] * length[s], 0.0)

    placement = np.zeros((N_JOINTS, 2))
    placement[0] = (0.0, -_cm(d.HIP_HEIGHT_CM))        # A on link 1
    placement[1] = (length["thigh"], 0.0)              # B on thigh
    placement[2] = (length["shank"], 0.0)              # C on shank
    placement[3] = (0.0, -_cm(d.L5_HEIGHT_CM))         # L5 on link 1
    placement[4] = (length["abdomen"], 0.0)            # T12 on abdomen
    placement[5] = (_cm(d.SHOULDER_ON_TRUNK_CM), 0.0)  # D on trunk
    placement[6] = (length["upper_arm"], 0.0)          # E on upper arm
    placement[7] = (length["forearm"], 0.0)            # F on forearm
    placement[8] = (length["trunk"], 0.0)              # T1 on trunk
    placement[9] = (length["neck"], 0.0)               # CS1 on neck

    if saddle:
        sm = d.SADDLE_MASS_KG
        sl, sh = _cm(d.SADDLE_LENGTH_CM), _cm(d.SADDLE_HEIGHT_CM)
        s_com = np.array([0.0, sh / 2.0])              # below the seat
        s_inertia = sm * (sl ** 2 + sh ** 2) / 12.0    # uniform rectangle
    else:
        sm, s_com, s_inertia = 0.0, np.zeros(2), 0.0

    # Stirrup: normal to the sole, into the foot, at the ball C'. In the foot frame u1 runs
    # C -> C'; the sole (heel -> ball) lies at -gamma from u1 with tan(gamma) = h / instep.
    gamma = math.atan2(d.ANKLE_HEIGHT_CM, d.FOOT_INSTEP_CM)
    sole_normal = np.array([-math.sin(gamma), -math.cos(gamma)])
    load_point = np.array([
        (length["foot"], 0.0),            # ball of the foot C'
        tuple(_cm(d.STIRRUP_BAR_CM)),     # stirrup bar K on link 1
        (length["thigh"], 0.0),           # knee B on the thigh
        (com[8, 0], 0.0),                 # rein held in the fist, at the hand's CoM [assume]
    ])
    load_direction = np.array([sole_normal, -sole_normal, (1.0, 0.0), (1.0, 0.0)])
    magnitude = np.array([d.STIRRUP_FORCE_N, d.KNEE_FRICTION_N, d.REIN_FORCE_N])
    if not loads:
        magnitude = np.zeros(3)
    return dict(
        mass=mass, inertia=inertia, com=com, joint_placement=placement,
        joint_offset=np.deg2rad(np.array(d.JOINT_OFFSET_DEG)),
        saddle_mass=np.float64(sm), saddle_com=s_com, saddle_inertia=np.float64(s_inertia),
        load_point=load_point, load_direction=load_direction, load_magnitude=magnitude,
        gravity=np.array(d.GRAVITY),
    )


def default_model(*, loads: bool = True, bilateral: bool = True, saddle: bool = True) -> RiderModel:
    """The seed's medium-size male aviator on a saddle (see :mod:`jrider.physics.data`).

    loads: apply the seed's stirrup (260 N), knee friction (8.8 N) and rein (3.53 N) forces,
        as the seed does, to the (lumped) foot, thigh and hand: they are not doubled;
        ``False`` keeps the structure with zero magnitudes (no recompile when switching).
    bilateral: limb links stand for both sides (mass and inertia doubled; rider
        81.4 kg); ``False`` models one side's limbs.
    saddle: lump a 7 kg rectangular saddle into link 1 (``False``: pelvis only).
    """
    return make_model(**_default_arrays(bilateral, saddle, loads))


def make_model(**fields) -> RiderModel:
    """Build a RiderModel from arrays, checking shapes and signs before any computation."""
    shapes = {
        "mass": (N_LINKS,), "inertia": (N_LINKS,), "com": (N_LINKS, 2),
        "joint_placement": (N_JOINTS, 2), "joint_offset": (N_JOINTS,),
        "saddle_mass": (), "saddle_com": (2,), "saddle_inertia": (),
        "load_point": (len(LOAD_NAMES), 2), "load_direction": (len(LOAD_NAMES), 2),
        "load_magnitude": (len(LOAD_KINDS),), "gravity": (2,),
    }
    missing = set(shapes) - set(fields)
    unknown = set(fields) - set(shapes)
    if missing or unknown:
        raise TypeError(f"RiderModel fields: missing {sorted(missing)}, unknown {sorted(unknown)}")
    out = {}
    for name, shape in shapes.items():
        v = fields[name]
        if isinstance(v, jax.core.Tracer):
            out[name] = v
            continue
        arr = np.asarray(v, dtype=np.float64)
        if arr.shape[arr.ndim - len(shape):] != shape or arr.ndim < len(shape):
            raise ValueError(f"RiderModel.{name} must have trailing shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"RiderModel.{name} has non-finite values: {arr}")
        if name in ("mass", "inertia", "saddle_mass", "saddle_inertia", "load_magnitude"):
            bad = np.argwhere(arr < 0)
            if bad.size:
                where = tuple(bad[0])
                label = LINK_NAMES[where[-1]] if name in ("mass", "inertia") else where
                raise ValueError(f"RiderModel.{name} must be >= 0: {label} = {arr[tuple(bad[0])]}")
        out[name] = jnp.asarray(arr)
    return RiderModel(**out)


def check_joint_vector(name: str, x, *, n: int = N_JOINTS) -> jax.Array:
    """Check a joint-space array (..., 10): shape, and finiteness when concrete."""
    if isinstance(x, jax.core.Tracer):
        if x.shape[-1:] != (n,):
            raise ValueError(f"{name} must have trailing dimension {n} (joints "
                             f"{', '.join(JOINT_NAMES)}), got shape {x.shape}")
        return x
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != n:
        raise ValueError(f"{name} must have trailing dimension {n} (joints "
                         f"{', '.join(JOINT_NAMES)}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        idx = tuple(np.argwhere(~np.isfinite(arr))[0])
        raise ValueError(f"{name} has a non-finite value at index {idx} "
                         f"(joint {JOINT_NAMES[idx[-1]]}): {arr[idx]}")
    return jnp.asarray(arr)


def joint_dict_to_vector(values: dict, default: Sequence[float]) -> np.ndarray:
    """{'A': 0.9, ...} -> (10,) array, filling the rest from ``default``; unknown names raise."""
    out = np.array(default, dtype=np.float64)
    for k, v in values.items():
        out[joint_index(k)] = v
    return out
