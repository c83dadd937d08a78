"""Patient-specific dynamic model of shank + foot (no ROS import)."""

from exo_ros.model.anthropometry import (
    SEGMENT_TABLES,
    AddedMasses,
    Anthropometry,
    SegmentTable,
    compute_anthropometry,
    segment_table,
)
from exo_ros.model.dynamics import Coefficients, LegDynamics, LegModel
from exo_ros.model.frames import JointFrame
from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg

__all__ = [
    "JOINT_NAMES",
    "SEGMENT_TABLES",
    "AddedMasses",
    "Anthropometry",
    "Coefficients",
    "JointFrame",
    "JointSpaceLeg",
    "LegDynamics",
    "LegModel",
    "SegmentTable",
    "compute_anthropometry",
    "segment_table",
]
