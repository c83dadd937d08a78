"""Patient files: one ROS 2 parameters YAML per patient, validated in one place.

Every node and every CLI reads the patient through `validate_patient` (or `load_patient_file`),
so a missing, mistyped or out-of-range value fails the same way everywhere: one line naming the
file, the key and the allowed range, never a traceback.

Layout (keys under ``/**: ros__parameters:`` so every node reads the same file)::

    patient: {id, mass_kg, height_m, side, segment_table, thigh_pitch}
    added_mass: {shank_kg, foot_kg}
    friction: {knee, ankle}                       # viscous, N·m·s/rad
    joint_limits:
      knee:  {min_position, max_position, max_velocity, max_effort}
      ankle: {min_position, max_position, max_velocity, max_effort}
    segments:                                     # optional: measured values, 0 = not measured
      shank: {length_m, mass_kg, com_m, inertia_kgm2}
      foot:  {length_m, mass_kg, com_m, inertia_kgm2}
    model:                                        # optional: written by `exo_model identify`
      gravity_scale: {knee, ankle}

A measured segment field replaces the anthropometric estimate of that field only (see
`exo_ros.model.anthropometry.compute_anthropometry`). Every field is declared as a ROS
parameter, so "not measured" must be a value: 0.0 (every measured quantity is positive; a
value between 0 and the field's physical range is refused, NaN is never accepted).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo_ros.model.anthropometry import (
    SEGMENT_FIELDS,
    SEGMENT_TABLES,
    AddedMasses,
    Anthropometry,
    MeasuredSegments,
    SegmentMeasurement,
    compute_anthropometry,
)
from exo_ros.model.dynamics import LegModel
from exo_ros.model.frames import JointFrame
from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
from exo_ros.schema import (
    Field,
    config_error,
    read_parameters_file,
    refuse_unknown,
)

#: The paper's motors: 15 N·m peak after the gear (AK60-6 class).
PAPER_MOTOR_TORQUE = 15.0

#: Physiological bounds no patient limit may exceed (rad), wider than any normal range.
KNEE_POSITION_BOUNDS = (math.radians(-10.0), math.radians(150.0))
ANKLE_POSITION_BOUNDS = (math.radians(-60.0), math.radians(40.0))
POSITION_BOUNDS = {"knee": KNEE_POSITION_BOUNDS, "ankle": ANKLE_POSITION_BOUNDS}
MAX_JOINT_VELOCITY = 10.0  # rad/s
#: A patient range of motion must exceed this: the safety layer's soft limits lie 5° inside
#: each end (exo_ros.safety.limits.DEFAULT_MARGIN).
MIN_RANGE_OF_MOTION = math.radians(10.0)


SEGMENTS = ("shank", "foot")
#: The value of a segment field that was not measured (every measured one is positive).
NOT_MEASURED = 0.0
#: Physical range of each measured segment field (lo, hi) and what it is; the body segment
#: alone (the exoskeleton is `added_mass`).
SEGMENT_RANGES: dict[str, tuple[float, float, str]] = {
    "shank.length_m": (0.15, 0.70, "shank length, knee to ankle joint centre, m"),
    "shank.mass_kg": (0.3, 15.0, "shank mass without the exoskeleton, kg"),
    "shank.com_m": (0.03, 0.60, "shank centre of mass from the knee, m"),
    "shank.inertia_kgm2": (5e-4, 0.5, "shank inertia about its centre of mass, kg·m²"),
    "foot.length_m": (0.08, 0.40, "foot lever, ankle to toe tip (the model's L2), m"),
    "foot.mass_kg": (0.1, 5.0, "foot mass without the exoskeleton, kg"),
    "foot.com_m": (0.01, 0.35, "foot centre of mass from the ankle, m"),
    "foot.inertia_kgm2": (1e-4, 0.1, "foot inertia about its centre of mass, kg·m²"),
}
#: Identified gravity scales must stay in this range (beyond it the model, not a scale, is wrong).
GRAVITY_SCALE_RANGE = (0.5, 2.0)


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Hard limits of one joint in anatomical SI units (ros2_control names)."""

    min_position: float
    max_position: float
    max_velocity: float
    max_effort: float


@dataclass(frozen=True, slots=True)
class Patient:
    """A validated patient: identity, anthropometry inputs and per-joint limits."""

    id: str
    mass_kg: float
    height_m: float
    side: str
    segment_table: str
    thigh_pitch: float
    added: AddedMasses
    friction: tuple[float, float]
    limits: dict[str, JointLimits]
    source: str = "<parameters>"
    segments: MeasuredSegments = dataclasses.field(default_factory=MeasuredSegments)
    #: Identified gravity corrections (knee, ankle), 1 = none: see `LegModel.gravity_scale1`.
    gravity_scale: tuple[float, float] = (1.0, 1.0)

    def anthropometry(self) -> Anthropometry:
        """Segment parameters: the measured fields, the anthropometric estimate for the rest."""
        return compute_anthropometry(self.mass_kg, self.height_m, self.added,
                                     self.segment_table, self.segments)

    def leg_model(self) -> LegModel:
        """The controller's model of the leg (model frame): the body, with the identified
        gravity scales.
        """
        return self._model(self.gravity_scale)

    def body_model(self) -> LegModel:
        """The leg as the body is described (measured and estimated segments, friction),
        without the identified gravity scales: what a simulated leg is built from, so that a
        session re-run with an identified file meets the same leg with a corrected model.
        """
        return self._model((1.0, 1.0))

    def _model(self, gravity_scale: tuple[float, float]) -> LegModel:
        return LegModel.from_anthropometrics(
            self.mass_kg,
            self.height_m,
            added=self.added,
            table=self.segment_table,
            friction=self.friction,
            measured=self.segments,
            gravity_scale=gravity_scale,
        )

    def joint_space_leg(self) -> JointSpaceLeg:
        """The patient's model in anatomical joint coordinates."""
        return JointSpaceLeg(self.leg_model(), JointFrame(self.thigh_pitch))

    def to_parameters(self) -> dict[str, Any]:
        """Flat ROS parameter names → values, the inverse of `validate_patient`."""
        out: dict[str, Any] = {
            "patient.id": self.id,
            "patient.mass_kg": self.mass_kg,
            "patient.height_m": self.height_m,
            "patient.side": self.side,
            "patient.segment_table": self.segment_table,
            "patient.thigh_pitch": self.thigh_pitch,
            "added_mass.shank_kg": self.added.shank_kg,
            "added_mass.foot_kg": self.added.foot_kg,
            "friction.knee": self.friction[0],
            "friction.ankle": self.friction[1],
        }
        for joint, lim in self.limits.items():
            for field in JointLimits.__slots__:
                out[f"joint_limits.{joint}.{field}"] = getattr(lim, field)
        for segment in SEGMENTS:
            measured = getattr(self.segments, segment)
            for field in SEGMENT_FIELDS:
                value = getattr(measured, field)
                out[f"segments.{segment}.{field}"] = NOT_MEASURED if value is None else value
        for joint, scale in zip(JOINT_NAMES, self.gravity_scale, strict=True):
            out[f"model.gravity_scale.{joint}"] = scale
        return out



#: Every patient field but the joint limits (`patient_schema` adds those for the device's motors).
PATIENT_SCHEMA: tuple[Field, ...] = (
    Field("patient.id", str, "patient identifier (no personal data)", nonempty=True),
    Field("patient.mass_kg", float, "body mass, kg", unit="kg", lo=20.0, hi=250.0),
    Field("patient.height_m", float, "body height, m", unit="m", lo=0.8, hi=2.3),
    Field("patient.side", str, "side of the injured (slave) leg", choices=("left", "right")),
    Field("patient.segment_table", str, "segment mass table", "paper",
          choices=tuple(sorted(SEGMENT_TABLES))),
    Field("patient.thigh_pitch", float, "thigh above horizontal, rad", 0.0, unit="rad",
          lo=-math.pi / 2, hi=math.pi / 2),
    Field("added_mass.shank_kg", float, "exoskeleton mass on the shank, kg", 0.13, unit="kg",
          lo=0.0, hi=10.0),
    Field("added_mass.foot_kg", float, "exoskeleton mass on the foot, kg", 0.70, unit="kg",
          lo=0.0, hi=10.0),
    Field("friction.knee", float, "viscous knee friction, N·m·s/rad", 0.3, unit="N·m·s/rad",
          lo=0.0, hi=5.0),
    Field("friction.ankle", float, "viscous ankle friction, N·m·s/rad", 0.3, unit="N·m·s/rad",
          lo=0.0, hi=5.0),
    *(Field(f"segments.{key}", float,
            f"measured {what}: {lo:g}..{hi:g}; 0 = not measured (estimated from mass and "
            "height)", NOT_MEASURED, unit=what.rsplit(", ", 1)[-1], lo=0.0, hi=hi)
      for key, (lo, hi, what) in SEGMENT_RANGES.items()),
    Field("model.gravity_scale.knee", float,
          "identified scale of the gravity moment only the knee carries, g(m1 lc1 + m2 L1); "
          "1 = the body model (exo_model identify)", 1.0,
          lo=GRAVITY_SCALE_RANGE[0], hi=GRAVITY_SCALE_RANGE[1]),
    Field("model.gravity_scale.ankle", float,
          "identified scale of the foot's gravity moment about the ankle, g m2 lc2 (both joints "
          "carry it); 1 = the body model (exo_model identify)", 1.0,
          lo=GRAVITY_SCALE_RANGE[0], hi=GRAVITY_SCALE_RANGE[1]),
)


def patient_schema(motor_torque_limits: Mapping[str, float] | None = None) -> list[Field]:
    """Every patient field (type, default, range or choices, description): the one schema
    the file validation and the nodes' declared parameters share; the joints' torque bounds
    are the device's motors' (`PAPER_MOTOR_TORQUE` without a device).
    """
    motor = {j: PAPER_MOTOR_TORQUE for j in JOINT_NAMES}
    motor.update(motor_torque_limits or {})
    schema = list(PATIENT_SCHEMA)
    for joint in JOINT_NAMES:
        schema.extend(_joint_schema(joint, motor[joint]))
    return schema


def _joint_schema(joint: str, motor_limit: float) -> tuple[Field, ...]:
    lo, hi = POSITION_BOUNDS[joint]
    p = f"joint_limits.{joint}."
    return (
        Field(p + "min_position", float, "lower position limit, rad", unit="rad", lo=lo, hi=hi),
        Field(p + "max_position", float, "upper position limit, rad", unit="rad", lo=lo, hi=hi),
        Field(p + "max_velocity", float, "velocity limit, rad/s", unit="rad/s", lo=0.01,
              hi=MAX_JOINT_VELOCITY),
        Field(p + "max_effort", float, "torque limit, N·m (≤ motor)", unit="N·m", lo=0.0,
              hi=motor_limit),
    )


KNOWN_SECTIONS = ("patient.", "added_mass.", "friction.", "joint_limits.", "segments.",
                  "model.")


def validate_patient(
    params: Mapping[str, Any],
    source: str = "<parameters>",
    motor_torque_limits: Mapping[str, float] | None = None,
    position_ranges: Mapping[str, tuple[float, float]] | None = None,
) -> Patient:
    """Validate flat (dotted) patient parameters; raise ConfigError naming source, key, range.

    Keys outside the patient's sections are ignored (node files may carry their own), but an
    unknown key inside them is an error, because a typo there would silently use a default.
    `position_ranges` (joint → the device frame's mechanical range, rad) must contain the
    patient's range: outside it the frame's stop, not the safety layer, would end a motion.
    """
    schema = patient_schema(motor_torque_limits)
    refuse_unknown((key for key in params if key.startswith(KNOWN_SECTIONS)),
                   {field.name for field in schema}, source)
    values = {field.name: field.take(params, source) for field in schema}
    limits = {}
    for joint in JOINT_NAMES:
        p = f"joint_limits.{joint}."
        lim = JointLimits(*(values[p + f] for f in JointLimits.__slots__))
        if lim.min_position >= lim.max_position:
            raise config_error(
                source,
                p + "min_position",
                f"{lim.min_position:g} must be below max_position {lim.max_position:g}",
            )
        rom = lim.max_position - lim.min_position
        if rom <= MIN_RANGE_OF_MOTION:
            raise config_error(
                source,
                p + "max_position",
                f"range of motion {math.degrees(rom):.1f}° (min_position {lim.min_position:g} .. "
                f"max_position {lim.max_position:g} rad) must be more than "
                f"{math.degrees(MIN_RANGE_OF_MOTION):.0f}° (soft limits 5° inside each end)",
            )
        if lim.max_effort <= 0.0:
            raise config_error(source, p + "max_effort", "must be positive")
        frame = (position_ranges or {}).get(joint)
        if frame is not None:
            for field, value, bound, inside in (
                ("min_position", lim.min_position, "position_min", lim.min_position >= frame[0]),
                ("max_position", lim.max_position, "position_max", lim.max_position <= frame[1]),
            ):
                if not inside:
                    raise config_error(
                        source,
                        p + field,
                        f"{value:g} rad ({math.degrees(value):.1f}°) outside the device frame's "
                        f"mechanical range {math.degrees(frame[0]):.1f}°.."
                        f"{math.degrees(frame[1]):.1f}° (motors.{joint}.{bound})",
                    )
        limits[joint] = lim
    segments = _measured_segments(source, values)
    try:
        compute_anthropometry(values["patient.mass_kg"], values["patient.height_m"],
                              table=values["patient.segment_table"], measured=segments)
    except ValueError as exc:  # a centre of mass outside its segment
        segment = "foot" if str(exc).startswith("foot") else "shank"
        raise config_error(source, f"segments.{segment}.com_m", str(exc)) from None
    return Patient(
        id=values["patient.id"],
        mass_kg=values["patient.mass_kg"],
        height_m=values["patient.height_m"],
        side=values["patient.side"],
        segment_table=values["patient.segment_table"],
        thigh_pitch=values["patient.thigh_pitch"],
        added=AddedMasses(values["added_mass.shank_kg"], values["added_mass.foot_kg"]),
        friction=(values["friction.knee"], values["friction.ankle"]),
        limits=limits,
        source=source,
        segments=segments,
        gravity_scale=(values["model.gravity_scale.knee"], values["model.gravity_scale.ankle"]),
    )


def _measured_segments(source: str, values: Mapping[str, Any]) -> MeasuredSegments:
    """The segments section: 0 = not measured, anything else inside its physical range."""
    out = {}
    for segment in SEGMENTS:
        fields: dict[str, float | None] = {}
        for field in SEGMENT_FIELDS:
            key = f"{segment}.{field}"
            value = values[f"segments.{key}"]
            lo, hi, what = SEGMENT_RANGES[key]
            if value != NOT_MEASURED and not lo <= value <= hi:
                raise config_error(source, f"segments.{key}",
                            f"{value:g} outside the physical range [{lo:g}, {hi:g}] of the "
                            f"{what} (0 = not measured)")
            fields[field] = None if value == NOT_MEASURED else value
        out[segment] = SegmentMeasurement(**fields)
    return MeasuredSegments(**out)


def load_patient_file(
    path: str | Path,
    motor_torque_limits: Mapping[str, float] | None = None,
    position_ranges: Mapping[str, tuple[float, float]] | None = None,
) -> Patient:
    """Read and validate a patient file (see the module docstring for the layout)."""
    return validate_patient(read_parameters_file(path), str(path), motor_torque_limits,
                            position_ranges)
