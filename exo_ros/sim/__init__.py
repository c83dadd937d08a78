"""Simulated plant: the patient's leg moved by emulated AK motors behind a real CAN bus (no ROS)."""

from exo_ros.sim.plant import (
    FrameCounters,
    PlantDivergedError,
    PlantState,
    SimulatedPlant,
    StepScheduler,
    hanging_pose,
)

__all__ = [
    "FrameCounters",
    "PlantDivergedError",
    "PlantState",
    "SimulatedPlant",
    "StepScheduler",
    "hanging_pose",
]
