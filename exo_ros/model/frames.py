"""The one mapping between anatomical joint coordinates and the model's (paper's) frame.

Anatomical (everything outside the model: topics, YAML, CLI):
  knee  = flexion, 0 = straight leg, + = flexion (heel towards the buttock);
  ankle = dorsiflexion, 0 = foot at a right angle to the shank, + = toes up;
  thigh_pitch = angle of the thigh (hip → knee) above the horizontal, counter-clockwise seen with
  the patient facing +x; 0 = seated with the thigh horizontal, −π/2 = standing.
Model frame: θ1 = shank from the horizontal, θ2 = foot relative to the shank (in line = 0).

  θ1 = thigh_pitch − knee,  θ2 = ankle + π/2
Torques follow from equal power (τ·q̇ is frame-independent): τ_knee = −τ1, τ_ankle = τ2, so a
positive torque always pushes towards positive joint motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

HALF_PI = 0.5 * math.pi


@dataclass(frozen=True, slots=True)
class JointFrame:
    """Converts joint angles, velocities and torques between the anatomical and model frames."""

    thigh_pitch: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.thigh_pitch) and abs(self.thigh_pitch) <= math.pi):
            raise ValueError(f"thigh_pitch={self.thigh_pitch} rad outside [-pi, pi]")

    def to_model(self, knee: float, ankle: float) -> tuple[float, float]:
        """Anatomical angles (rad) → (θ1, θ2)."""
        return self.thigh_pitch - knee, ankle + HALF_PI

    def from_model(self, q1: float, q2: float) -> tuple[float, float]:
        """(θ1, θ2) → anatomical (knee, ankle) angles (rad)."""
        return self.thigh_pitch - q1, q2 - HALF_PI

    @staticmethod
    def velocity_to_model(knee_rate: float, ankle_rate: float) -> tuple[float, float]:
        """Anatomical joint rates (rad/s) → (θ̇1, θ̇2)."""
        return -knee_rate, ankle_rate

    @staticmethod
    def velocity_from_model(qd1: float, qd2: float) -> tuple[float, float]:
        """(θ̇1, θ̇2) → anatomical (knee, ankle) rates (rad/s)."""
        return -qd1, qd2

    # Angles, rates and torques share the same sign flip on the knee.
    acceleration_to_model = velocity_to_model
    acceleration_from_model = velocity_from_model

    @staticmethod
    def torque_to_model(knee_torque: float, ankle_torque: float) -> tuple[float, float]:
        """Anatomical joint torques (N·m) → (τ1, τ2)."""
        return -knee_torque, ankle_torque

    @staticmethod
    def torque_from_model(tau1: float, tau2: float) -> tuple[float, float]:
        """(τ1, τ2) → anatomical (knee, ankle) torques (N·m)."""
        return -tau1, tau2
