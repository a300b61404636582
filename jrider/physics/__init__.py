"""The rider as a rigid-body system: its data (:mod:`~jrider.physics.data`), the model
(:mod:`~jrider.physics.model`), kinematics, the Newton-Euler inverse dynamics and its
closed-form derivatives (:mod:`~jrider.physics.dynamics_pairs`), and URDF/MJCF export."""
from jrider.physics import data
from jrider.physics.dynamics import DynamicsResult, inverse_dynamics, rnea
from jrider.physics.export import to_mjcf, to_urdf
from jrider.physics.kinematics import foot_com_offset, forward_kinematics, rider_com_offset
from jrider.physics.model import RiderModel, default_model, make_model, scaled_model
from jrider.physics.types import BaseState

__all__ = ["data", "BaseState", "RiderModel", "default_model", "make_model", "scaled_model", "forward_kinematics",
           "rider_com_offset", "foot_com_offset", "DynamicsResult", "inverse_dynamics", "rnea",
           "to_urdf", "to_mjcf"]
