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

from exo_ros.errors import ExoError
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


class ConfigError(ExoError, ValueError):
    """A configuration value is missing or invalid; the message names source, key and range."""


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



#: (key, type, default or None when required, (lo, hi) or choices, description)
PATIENT_SCHEMA: tuple[tuple[str, type, Any, Any, str], ...] = (
    ("patient.id", str, None, None, "patient identifier (no personal data)"),
    ("patient.mass_kg", float, None, (20.0, 250.0), "body mass, kg"),
    ("patient.height_m", float, None, (0.8, 2.3), "body height, m"),
    ("patient.side", str, None, ("left", "right"), "side of the injured (slave) leg"),
    ("patient.segment_table", str, "paper", tuple(sorted(SEGMENT_TABLES)), "segment mass table"),
    ("patient.thigh_pitch", float, 0.0, (-math.pi / 2, math.pi / 2), "thigh above horizontal, rad"),
    ("added_mass.shank_kg", float, 0.13, (0.0, 10.0), "exoskeleton mass on the shank, kg"),
    ("added_mass.foot_kg", float, 0.70, (0.0, 10.0), "exoskeleton mass on the foot, kg"),
    ("friction.knee", float, 0.3, (0.0, 5.0), "viscous knee friction, N·m·s/rad"),
    ("friction.ankle", float, 0.3, (0.0, 5.0), "viscous ankle friction, N·m·s/rad"),
    *((f"segments.{key}", float, NOT_MEASURED, (0.0, hi),
       f"measured {what}: {lo:g}..{hi:g}; 0 = not measured (estimated from mass and height)")
      for key, (lo, hi, what) in SEGMENT_RANGES.items()),
    ("model.gravity_scale.knee", float, 1.0, GRAVITY_SCALE_RANGE,
     "identified scale of the gravity moment only the knee carries, g(m1 lc1 + m2 L1); "
     "1 = the body model (exo_model identify)"),
    ("model.gravity_scale.ankle", float, 1.0, GRAVITY_SCALE_RANGE,
     "identified scale of the foot's gravity moment about the ankle, g m2 lc2 (both joints "
     "carry it); 1 = the body model (exo_model identify)"),
)


def patient_schema(motor_torque_limits: Mapping[str, float] | None = None
                   ) -> list[tuple[str, type, Any, Any, str]]:
    """Every patient parameter as (key, type, default or None, range or choices, description):
    the one schema the file validation and the nodes' declared parameters share.
    """
    motor = {j: PAPER_MOTOR_TORQUE for j in JOINT_NAMES}
    motor.update(motor_torque_limits or {})
    schema = list(PATIENT_SCHEMA)
    for joint in JOINT_NAMES:
        schema.extend(_joint_schema(joint, motor[joint]))
    return schema


def _joint_schema(joint: str, motor_limit: float) -> tuple[tuple[str, type, Any, Any, str], ...]:
    lo, hi = POSITION_BOUNDS[joint]
    p = f"joint_limits.{joint}."
    return (
        (p + "min_position", float, None, (lo, hi), "lower position limit, rad"),
        (p + "max_position", float, None, (lo, hi), "upper position limit, rad"),
        (p + "max_velocity", float, None, (0.01, MAX_JOINT_VELOCITY), "velocity limit, rad/s"),
        (p + "max_effort", float, None, (0.0, motor_limit), "torque limit, N·m (≤ motor)"),
    )


def _fail(source: str, key: str, message: str) -> ConfigError:
    return ConfigError(f"{source}: {key}: {message}")


def _check(source: str, params: Mapping[str, Any], entry: tuple) -> Any:
    key, typ, default, allowed, desc = entry
    if key not in params:
        if default is None:
            return _fail(source, key, f"missing ({desc})")
        return default
    value = params[key]
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return _fail(source, key, f"expected a number ({desc}), got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            return _fail(source, key, f"must be finite, got {value}")
        lo, hi = allowed
        if not lo <= value <= hi:
            return _fail(source, key, f"{value:g} outside the allowed range [{lo:g}, {hi:g}]")
        return value
    if not isinstance(value, str) or not value.strip():
        return _fail(source, key, f"expected a non-empty string ({desc}), got {value!r}")
    if allowed is not None and value not in allowed:
        return _fail(source, key, f"{value!r} is not one of {', '.join(allowed)}")
    return value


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
    known = {entry[0] for entry in schema}
    for key in sorted(params):
        if key.startswith(KNOWN_SECTIONS) and key not in known:
            raise _fail(source, key, "unknown key (check the spelling)")
    values: dict[str, Any] = {}
    for entry in schema:
        value = _check(source, params, entry)
        if isinstance(value, ConfigError):
            raise value
        values[entry[0]] = value
    limits = {}
    for joint in JOINT_NAMES:
        p = f"joint_limits.{joint}."
        lim = JointLimits(*(values[p + f] for f in JointLimits.__slots__))
        if lim.min_position >= lim.max_position:
            raise _fail(
                source,
                p + "min_position",
                f"{lim.min_position:g} must be below max_position {lim.max_position:g}",
            )
        rom = lim.max_position - lim.min_position
        if rom <= MIN_RANGE_OF_MOTION:
            raise _fail(
                source,
                p + "max_position",
                f"range of motion {math.degrees(rom):.1f}° (min_position {lim.min_position:g} .. "
                f"max_position {lim.max_position:g} rad) must be more than "
                f"{math.degrees(MIN_RANGE_OF_MOTION):.0f}° (soft limits 5° inside each end)",
            )
        if lim.max_effort <= 0.0:
            raise _fail(source, p + "max_effort", "must be positive")
        frame = (position_ranges or {}).get(joint)
        if frame is not None:
            for field, value, bound, inside in (
                ("min_position", lim.min_position, "position_min", lim.min_position >= frame[0]),
                ("max_position", lim.max_position, "position_max", lim.max_position <= frame[1]),
            ):
                if not inside:
                    raise _fail(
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
        raise _fail(source, f"segments.{segment}.com_m", str(exc)) from None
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
                raise _fail(source, f"segments.{key}",
                            f"{value:g} outside the physical range [{lo:g}, {hi:g}] of the "
                            f"{what} (0 = not measured)")
            fields[field] = None if value == NOT_MEASURED else value
        out[segment] = SegmentMeasurement(**fields)
    return MeasuredSegments(**out)


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested YAML mapping → flat ROS parameter names (``a: {b: 1}`` → ``a.b``)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def read_yaml(path: str | Path) -> Any:
    """A YAML file's document; ConfigError naming the file (and the line) instead of a
    traceback when it cannot be read or parsed.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return parse_yaml(text, str(path))


def parse_yaml(text: str, source: str) -> Any:
    """A YAML document from text (a patient file stored in a bag, ...); ConfigError naming
    `source` (and the line) when it does not parse.
    """
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{source}: not valid YAML{where}") from None


def read_parameters_file(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Flat parameters of a ROS 2 params YAML: the ``/**`` section, then the node's own section.

    Raises ConfigError (never a YAML traceback) for unreadable or malformed files.
    """
    return parameters_of(read_yaml(path), str(path), node_name)


def parameters_of(document: Any, source: str, node_name: str | None = None) -> dict[str, Any]:
    """Flat parameters of a parsed ROS 2 params document (see `read_parameters_file`)."""
    path = source
    if not isinstance(document, Mapping):
        raise ConfigError(f"{path}: expected a mapping with '/**: ros__parameters:'")
    params: dict[str, Any] = {}
    sections = ["/**"] + ([node_name, "/" + node_name] if node_name else [])
    found = False
    for section in sections:
        block = document.get(section)
        if block is None:
            continue
        if not isinstance(block, Mapping) or not isinstance(block.get("ros__parameters"), Mapping):
            raise ConfigError(f"{path}: {section}: expected a 'ros__parameters:' mapping")
        params.update(flatten(block["ros__parameters"]))
        found = True
    if not found:
        raise ConfigError(f"{path}: no '/**: ros__parameters:' section")
    return params


def load_patient_file(
    path: str | Path,
    motor_torque_limits: Mapping[str, float] | None = None,
    position_ranges: Mapping[str, tuple[float, float]] | None = None,
) -> Patient:
    """Read and validate a patient file (see the module docstring for the layout)."""
    return validate_patient(read_parameters_file(path), str(path), motor_torque_limits,
                            position_ranges)
