"""The one place where joint units become motor units and back (sign, zero, gearing, torque scale).

Definitions, with motor values as the firmware reports them (output of the motor's own gearbox,
position already unwrapped) and ``G = joint_gear``, ``d = direction``, ``s = torque_scale``:

* position   ``q   = d (theta - zero_offset) / G``    <=>  ``theta = zero_offset + d G q``
* velocity   ``dq  = d omega / G``                    <=>  ``omega = d G dq``
* torque     ``tau = d G s tau_m``                    <=>  ``tau_m = d tau / (G s)``
* gains      ``kp_m = kp / (G**2 s)``, ``kd_m = kd / (G**2 s)``  (joint N·m/rad -> motor; d**2 = 1)

``s`` is the calibration "true torque / reported torque": the firmware's torque estimate and its
commanded torque share units, so one factor corrects both directions. Every frame type (command,
DLC-6 and DLC-8 reply, protocol feedback) goes through these two functions only, so the sign can
never be applied twice or forgotten.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Protocol

from exo_ros.canbus.ak_mit import MitCommand
from exo_ros.canbus.specs import MotorSpec, motor_spec

__all__ = [
    "JointMotorMap",
    "MotorReading",
    "clamp_effort",
    "joint_to_motor_command",
    "joint_to_motor_damping",
    "motor_position_span",
    "motor_to_joint_state",
    "position_field_problem",
]


class MotorReading(Protocol):
    """Anything with motor-side position, velocity and torque (MitReply, Feedback)."""

    @property
    def position(self) -> float: ...  # noqa: D102
    @property
    def velocity(self) -> float: ...  # noqa: D102
    @property
    def torque(self) -> float: ...  # noqa: D102


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class JointMotorMap:
    """How one joint is driven by one motor.

    Example:
        >>> m = JointMotorMap.from_model("AK80-9", joint="knee", can_id=1, direction=-1,
        ...                              torque_limit=10.0)
        >>> joint_to_motor_command(m, 0.5, 0.0, 2.0, 0.0, 0.0).p_des
        -0.5
    """

    joint: str
    can_id: int
    spec: MotorSpec
    torque_limit: float  # joint side, N·m; effort is clamped to ±torque_limit
    direction: int = 1  # +1 or -1: joint positive = motor positive?
    zero_offset: float = 0.0  # motor position (rad) at joint zero
    joint_gear: float = 1.0  # motor output rad per joint rad (external reduction)
    torque_scale: float = 1.0  # true output torque / firmware-reported torque
    #: The frame's mechanical range at the joint, rad (anatomical angle): a reading outside it
    #: at start-up means a lost or shifted zero, never a real pose. Unbounded by default.
    position_range: tuple[float, float] = (-math.inf, math.inf)
    #: Whether the motor's replies carry its temperature (8-byte replies). False only when the
    #: device file says ``temperature: none``: the driver then runs without thermal protection.
    temperature_reported: bool = True

    def __post_init__(self) -> None:
        """Refuse maps that would silently invert, scale by zero, or ask for impossible torque."""
        if not isinstance(self.joint, str) or not self.joint:
            raise ValueError(f"JointMotorMap.joint must be a non-empty string, got {self.joint!r}")
        where = f"JointMotorMap({self.joint})"
        if isinstance(self.can_id, bool) or not isinstance(self.can_id, int) or not (
            1 <= self.can_id <= 0x7FF
        ):
            raise ValueError(f"{where}.can_id must be an int in 1..0x7FF, got {self.can_id!r}")
        if not isinstance(self.spec, MotorSpec):
            raise TypeError(f"{where}.spec must be a MotorSpec, got {self.spec!r}")
        if self.direction not in (1, -1) or isinstance(self.direction, bool):
            raise ValueError(f"{where}.direction must be +1 or -1, got {self.direction!r}")
        for name in ("zero_offset", "joint_gear", "torque_scale", "torque_limit"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value
            ):
                raise ValueError(f"{where}.{name} must be a finite number, got {value!r}")
        for name in ("joint_gear", "torque_scale", "torque_limit"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{where}.{name} must be > 0, got {getattr(self, name)}")
        if not isinstance(self.temperature_reported, bool):
            raise ValueError(f"{where}.temperature_reported must be a bool, got "
                             f"{self.temperature_reported!r}")
        lo, hi = self.position_range
        if not (isinstance(lo, int | float) and isinstance(hi, int | float) and lo < hi
                and not math.isnan(lo) and not math.isnan(hi)):
            raise ValueError(f"{where}.position_range must be (min, max) with min < max, got "
                             f"{self.position_range!r}")
        if self.torque_limit > self.max_joint_torque:
            raise ValueError(
                f"{where}.torque_limit {self.torque_limit} N·m exceeds what {self.spec.model} can "
                f"command at the joint: {self.max_joint_torque:.6g} N·m "
                f"(min(|t_min|, t_max) × joint_gear × torque_scale)"
            )

    @classmethod
    def from_model(cls, model: str, **fields: Any) -> JointMotorMap:
        """Build a map from a registry model name (``fields`` as the dataclass, which checks
        each one).
        """
        return cls(spec=motor_spec(model), **fields)

    @property
    def max_joint_torque(self) -> float:
        """Largest symmetric joint torque the motor's torque field can express, N·m."""
        return self.spec.torque_abs_max * self.joint_gear * self.torque_scale


def clamp_effort(joint_map: JointMotorMap, effort: float) -> tuple[float, bool]:
    """Clamp a joint effort to ±torque_limit; returns (value, was_clamped). NaN is refused."""
    if effort != effort:
        raise ValueError(f"effort for joint {joint_map.joint} is NaN")
    limit = joint_map.torque_limit
    if effort > limit:
        return limit, True
    if effort < -limit:
        return -limit, True
    return effort, False


def joint_to_motor_command(
    joint_map: JointMotorMap,
    position: float,
    velocity: float,
    effort: float,
    kp: float = 0.0,
    kd: float = 0.0,
) -> MitCommand:
    """Joint impedance target (rad, rad/s, N·m, N·m/rad, N·m·s/rad) -> motor command.

    The effort is clamped to ±torque_limit first; position, velocity and gain ranges are left to
    the codec, which clamps and reports them. NaN in any argument raises ``ValueError``.
    """
    for name, value in (("position", position), ("velocity", velocity), ("kp", kp), ("kd", kd)):
        if value != value:
            raise ValueError(f"{name} for joint {joint_map.joint} is NaN")
    effort, _ = clamp_effort(joint_map, effort)
    d = joint_map.direction
    g = joint_map.joint_gear
    gs = g * joint_map.torque_scale
    ggs = g * gs
    return MitCommand(
        joint_map.zero_offset + d * g * position,
        d * g * velocity,
        kp / ggs,
        kd / ggs,
        d * effort / gs,
    )


def joint_to_motor_damping(joint_map: JointMotorMap, effort: float, kd: float) -> MitCommand:
    """Joint damping (N·m·s/rad) and feed-forward torque (N·m) -> a motor command with no
    spring: kp = 0 and p_des = v_des = 0 in the motor's own units (with kp = 0 the position
    target means nothing, so it is not the joint's zero mapped through the offset). The
    e-stop's controlled stop sends this. The effort is clamped as in
    `joint_to_motor_command`; a NaN kd raises ``ValueError``.
    """
    if kd != kd:
        raise ValueError(f"kd for joint {joint_map.joint} is NaN")
    effort, _ = clamp_effort(joint_map, effort)
    gs = joint_map.joint_gear * joint_map.torque_scale
    return MitCommand(0.0, 0.0, 0.0, kd / (joint_map.joint_gear * gs),
                      joint_map.direction * effort / gs)


def motor_to_joint_state(
    joint_map: JointMotorMap, reading: MotorReading
) -> tuple[float, float, float]:
    """Motor reading (reply or feedback) -> joint (position rad, velocity rad/s, effort N·m)."""
    d = joint_map.direction
    g = joint_map.joint_gear
    return (
        d * (reading.position - joint_map.zero_offset) / g,
        d * reading.velocity / g,
        d * g * joint_map.torque_scale * reading.torque,
    )


def motor_position_span(joint_map: JointMotorMap, lo: float, hi: float) -> tuple[float, float]:
    """Motor positions (rad, sorted) of the joint range ``lo``..``hi``: the zero offset,
    direction and gearing applied, as a command's p_des is.
    """
    a = joint_map.zero_offset + joint_map.direction * joint_map.joint_gear * lo
    b = joint_map.zero_offset + joint_map.direction * joint_map.joint_gear * hi
    return (min(a, b), max(a, b))


def position_field_problem(joint_map: JointMotorMap,
                           joint_range: tuple[float, float] | None = None) -> str:
    """Why part of ``joint_range`` (default: the frame's position_range) cannot be expressed
    in the MIT frame's position field, "" when it can (or the range is unbounded).

    A motor-side impedance target outside the field is clamped by the codec to its end, and
    the motor's spring then pulls toward a pose nobody commanded; the unwrapped reading also
    depends on no wrap inside the range.
    """
    lo, hi = joint_range if joint_range is not None else joint_map.position_range
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return ""
    spec = joint_map.spec
    m_lo, m_hi = motor_position_span(joint_map, lo, hi)
    if spec.p_min <= m_lo and m_hi <= spec.p_max:
        return ""
    return (f"{joint_map.zero_offset:g} rad puts {joint_map.joint}'s range "
            f"{math.degrees(lo):.1f}°..{math.degrees(hi):.1f}° at motor positions "
            f"{m_lo:.3f}..{m_hi:.3f} rad, outside the MIT frame's position field "
            f"{spec.p_min:g}..{spec.p_max:g} rad ({spec.model}): the motor cannot be commanded "
            "there. Home it nearer mid-field (exo_can zero, which sets the motor's own zero)")
