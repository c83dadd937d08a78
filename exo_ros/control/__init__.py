"""Master–slave control law and holding-torque checks (scalar math, no ROS import)."""

from exo_ros.control.engage import EngageBlend
from exo_ros.control.law import MAX_KD, MAX_KP, ControlGains, Controller, Mode
from exo_ros.control.model_check import GravityCheck, GravityVerdict
from exo_ros.control.saturation import HoldingCheck, holding_feasible

__all__ = [
    "MAX_KD",
    "MAX_KP",
    "ControlGains",
    "Controller",
    "EngageBlend",
    "GravityCheck",
    "GravityVerdict",
    "HoldingCheck",
    "Mode",
    "holding_feasible",
]
