"""Can the motors hold the leg? Gravity torque over the range of motion against motor limits.

Gravity compensation is only as good as the torque available: with the paper's 15 N·m motors a
90 kg patient's straight knee needs about 19 N·m. This module finds, per joint, where the static
holding torque exceeds the motor's limit, so the CLI and the controller can say so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exo_ros.model.joint_space import JointSpaceLeg


@dataclass(frozen=True)
class JointFeasibility:
    """Worst-case holding torque of one joint over the other joint's range, per angle."""

    joint: str
    torque_limit: float
    angles: np.ndarray  # rad, this joint's grid
    required: np.ndarray  # N·m, max |holding torque| over the other joint's range
    peak_torque: float
    peak_angle: float
    infeasible_ranges: tuple[tuple[float, float], ...]  # rad intervals where required > limit

    @property
    def feasible(self) -> bool:
        """True when the motor can hold the leg everywhere in the range of motion."""
        return not self.infeasible_ranges


def _intervals(angles: np.ndarray, bad: np.ndarray) -> tuple[tuple[float, float], ...]:
    out: list[tuple[float, float]] = []
    start = None
    for i, flag in enumerate(bad):
        if flag and start is None:
            start = i
        if start is not None and (not flag or i == len(bad) - 1):
            end = i if flag else i - 1
            out.append((float(angles[start]), float(angles[end])))
            start = None
    return tuple(out)


def torque_feasibility(
    leg: JointSpaceLeg,
    knee_range: tuple[float, float],
    ankle_range: tuple[float, float],
    torque_limits: tuple[float, float],
    samples: int = 181,
) -> tuple[JointFeasibility, JointFeasibility]:
    """(knee, ankle) feasibility of static holding over the rectangle of joint ranges (rad)."""
    knees = np.linspace(knee_range[0], knee_range[1], samples)
    ankles = np.linspace(ankle_range[0], ankle_range[1], samples)
    grid = np.array([[leg.gravity_torque(k, a) for a in ankles] for k in knees])  # (K, A, 2)
    results = []
    for j, (name, angles, axis) in enumerate((("knee", knees, 1), ("ankle", ankles, 0))):
        required = np.abs(grid[:, :, j]).max(axis=axis)
        peak = int(np.argmax(required))
        limit = float(torque_limits[j])
        results.append(
            JointFeasibility(
                joint=name,
                torque_limit=limit,
                angles=angles,
                required=required,
                peak_torque=float(required[peak]),
                peak_angle=float(angles[peak]),
                infeasible_ranges=_intervals(angles, required > limit),
            )
        )
    return results[0], results[1]
