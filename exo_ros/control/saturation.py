"""Can the motors hold the leg at a reference? The static torque a pose needs, per joint.

The node reports this in diagnostics ("knee cannot be held at 0° with 15 N·m: needs 19 N·m")
instead of letting a saturated controller silently sag. Not for the tick path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
from exo_ros.patient import JointLimits


@dataclass(frozen=True, slots=True)
class HoldingCheck:
    """Static holding torque of one joint at a pose against its torque limit."""

    joint: str
    angle: float  # rad
    required: float  # N·m, signed (positive = towards positive motion)
    limit: float  # N·m
    ok: bool

    def message(self) -> str:
        """One diagnostic line."""
        deg = math.degrees(self.angle)
        if self.ok:
            return (f"{self.joint} holds {deg:.1f}° with {abs(self.required):.1f} of "
                    f"{self.limit:.1f} N·m")
        return (f"{self.joint} cannot be held at {deg:.1f}° with {self.limit:.1f} N·m "
                f"(needs {abs(self.required):.1f} N·m)")


def holding_feasible(
    leg: JointSpaceLeg,
    q_ref: Sequence[float],
    limits: Mapping[str, JointLimits],
    torque_limits: Sequence[float] | None = None,
) -> tuple[HoldingCheck, HoldingCheck]:
    """(knee, ankle) checks of holding the leg still at `q_ref` (rad).

    The limit per joint is the patient's max_effort, or min(max_effort, torque_limits[i]) when
    motor limits are given. A non-finite reference is reported as not feasible.
    """
    knee, ankle = q_ref
    finite = math.isfinite(knee) and math.isfinite(ankle)
    required = leg.gravity_torque(knee, ankle) if finite else (math.nan, math.nan)
    out = []
    for i, name in enumerate(JOINT_NAMES):
        limit = limits[name].max_effort
        if torque_limits is not None:
            limit = min(limit, torque_limits[i])
        out.append(HoldingCheck(name, q_ref[i], required[i], limit,
                                finite and abs(required[i]) <= limit))
    return out[0], out[1]
