"""The leg's dynamics in anatomical joint coordinates, for the controller and the plant.

Wraps `LegDynamics` with the `JointFrame` mapping so that callers outside the model never see
the paper's frame. Tuples are ordered (knee, ankle).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from exo_ros.model.dynamics import LegDynamics, LegModel
from exo_ros.model.frames import JointFrame

JOINT_NAMES: tuple[str, str] = ("knee", "ankle")


class JointSpaceLeg:
    """Gravity, forward and inverse dynamics in anatomical (knee, ankle) coordinates."""

    __slots__ = ("dynamics", "frame")

    def __init__(self, model: LegModel, frame: JointFrame | None = None) -> None:
        self.dynamics = LegDynamics(model)
        self.frame = frame or JointFrame()

    @property
    def model(self) -> LegModel:
        """The underlying constant model."""
        return self.dynamics.model

    def gravity_torque(self, knee: float, ankle: float) -> tuple[float, float]:
        """Joint torques (N·m) that hold the leg still at this pose."""
        q1, q2 = self.frame.to_model(knee, ankle)
        g1, g2 = self.dynamics.gravity(q1, q2)
        return -g1, g2

    def gravity_by_joint(self, positions: Mapping[str, float]) -> dict[str, float]:
        """`gravity_torque` keyed by joint name: for callers that hold joints by name (the
        driver's e-stop support).
        """
        return dict(zip(JOINT_NAMES, self.gravity_torque(positions["knee"], positions["ankle"]),
                        strict=True))

    def forward(
        self,
        position: tuple[float, float],
        velocity: tuple[float, float],
        torque: tuple[float, float],
    ) -> tuple[float, float]:
        """Joint accelerations (rad/s²) under the given joint torques."""
        q1, q2 = self.frame.to_model(*position)
        qdd1, qdd2 = self.dynamics.forward(
            q1, q2, -velocity[0], velocity[1], -torque[0], torque[1]
        )
        return -qdd1, qdd2

    def inverse(
        self,
        position: tuple[float, float],
        velocity: tuple[float, float],
        acceleration: tuple[float, float],
    ) -> tuple[float, float]:
        """Joint torques (N·m) that produce the given motion."""
        q1, q2 = self.frame.to_model(*position)
        t1, t2 = self.dynamics.inverse(
            q1, q2, -velocity[0], velocity[1], -acceleration[0], acceleration[1]
        )
        return -t1, t2

    def energy(self, position: tuple[float, float], velocity: tuple[float, float]) -> float:
        """Total mechanical energy (J)."""
        q1, q2 = self.frame.to_model(*position)
        return self.dynamics.energy(q1, q2, -velocity[0], velocity[1])

    def max_inertia(self, ankle_range: tuple[float, float],
                    samples: int = 13) -> tuple[float, float]:
        """Largest (knee, ankle) inertia (kg·m²) each joint sees with the other one held, over
        the ankle's range (rad): where an integral at that joint has the least margin (its
        Routh bound Kd·Kp/I is lowest there).
        """
        lo, hi = ankle_range
        knee_max = ankle_max = 0.0
        for k in range(samples):
            ankle = lo + (hi - lo) * k / (samples - 1)
            _, q2 = self.frame.to_model(0.0, ankle)
            (m11, _), (_, m22) = self.dynamics.mass_matrix(q2)
            knee_max = max(knee_max, m11)
            ankle_max = max(ankle_max, m22)
        return knee_max, ankle_max

    def min_effective_inertia(self, ankle_range: tuple[float, float],
                              samples: int = 13) -> tuple[float, float]:
        """Smallest (knee, ankle) inertia (kg·m²) each joint sees with the other one free,
        over the ankle's range (rad): what a sampled damper or PD at that joint acts on.
        """
        lo, hi = ankle_range
        knee_min = ankle_min = math.inf
        for k in range(samples):
            ankle = lo + (hi - lo) * k / (samples - 1)
            _, q2 = self.frame.to_model(0.0, ankle)
            (m11, m12), (_, m22) = self.dynamics.mass_matrix(q2)
            det = m11 * m22 - m12 * m12
            knee_min = min(knee_min, det / m22)
            ankle_min = min(ankle_min, det / m11)
        return knee_min, ankle_min
