"""What we want from the robot: each objective or constraint as linear pieces of dq."""

from tasks.base import Bounds, Constraint, Equality, LeastSquares, Objective, sum_objectives
from tasks.ee_tracking import EETracking, ee_tracking, pose_error
from tasks.geometry import RegionDistances, region_distances, segment_point_closest
from tasks.joint_limits import JointLimits, joint_velocity_bounds, scale_to_limits
from tasks.obstacles import ObstacleSet
from tasks.orientation_lock import orientation_lock
from tasks.reference_sample import ReferenceSample
from tasks.regularization import (
    damping_objective,
    posture_objective,
    regularization_objective,
    smoothness_objective,
)
from tasks.repulsion import (
    Repulsion,
    RepulsionParams,
    activation,
    approach_speed,
    closest_repulsion,
    influence_radius,
)
from tasks.velocity_damper import DamperParams, DamperRows, velocity_damper

__all__ = [
    "Bounds",
    "Constraint",
    "DamperParams",
    "DamperRows",
    "EETracking",
    "Equality",
    "JointLimits",
    "LeastSquares",
    "Objective",
    "ObstacleSet",
    "ReferenceSample",
    "RegionDistances",
    "Repulsion",
    "RepulsionParams",
    "activation",
    "approach_speed",
    "closest_repulsion",
    "damping_objective",
    "ee_tracking",
    "influence_radius",
    "joint_velocity_bounds",
    "orientation_lock",
    "pose_error",
    "posture_objective",
    "region_distances",
    "regularization_objective",
    "scale_to_limits",
    "segment_point_closest",
    "smoothness_objective",
    "sum_objectives",
    "velocity_damper",
]
