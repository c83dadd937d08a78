"""The master leg's motion sources: therapy trajectories and velocity estimation (no ROS).

`trajectory` defines exercises (sine, minimum-jerk, gait-like, hold, scaled) and their YAML
loader and limit check; `velocity` estimates velocity from sampled positions without amplifying
noise or passing stale samples; `can_source` reads a passive master frame over CAN (imported on
demand, it needs python-can).
"""

from exo_ros.master.trajectory import (
    Exercise,
    Gait,
    Hold,
    MinJerk,
    Sample,
    Scaled,
    Sine,
    Waypoint,
    check_limits,
    load_exercise,
    load_exercises,
)
from exo_ros.master.velocity import VelocityEstimate, VelocityEstimator, VelocityFilterConfig

__all__ = [
    "Exercise",
    "Gait",
    "Hold",
    "MinJerk",
    "Sample",
    "Scaled",
    "Sine",
    "VelocityEstimate",
    "VelocityEstimator",
    "VelocityFilterConfig",
    "Waypoint",
    "check_limits",
    "load_exercise",
    "load_exercises",
]
