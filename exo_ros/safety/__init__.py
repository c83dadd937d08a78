"""Torque safety: soft/hard limits, saturation, slew, ramp-in, watchdogs, faults (no ROS)."""

from exo_ros.safety.layer import (
    MAX_TICK,
    Fault,
    JointSafety,
    Limited,
    RampShape,
    SafetyConfig,
    SafetyLayer,
    SafetyOutput,
    SafetyWarning,
)
from exo_ros.safety.limits import (
    DEFAULT_MARGIN,
    SoftLimits,
    compute_effort_limits,
    effort_bounds,
    references_clipped,
)

__all__ = [
    "DEFAULT_MARGIN",
    "MAX_TICK",
    "Fault",
    "JointSafety",
    "Limited",
    "RampShape",
    "SafetyConfig",
    "SafetyLayer",
    "SafetyOutput",
    "SafetyWarning",
    "SoftLimits",
    "compute_effort_limits",
    "effort_bounds",
    "references_clipped",
]
