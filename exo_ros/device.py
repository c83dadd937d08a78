"""The exoskeleton device file: bus settings and the joint ↔ motor mapping, validated once.

Like patient files, device files are ROS 2 parameter YAMLs (``/**: ros__parameters:``) so the
nodes load them with ``--params-file``; `validate_device` turns the flat parameters into
`JointMotorMap`s and fails with one line naming the source and the key.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo_ros.canbus.cia402 import (
    CIA402_MODEL,
    DEFAULT_EDS,
    DEFAULT_EDS_NAME,
    Cia402Spec,
    Mode,
    cia402_spec,
)
from exo_ros.canbus.errors import CanbusError
from exo_ros.canbus.joint_map import JointMotorMap, position_field_problem
from exo_ros.canbus.protocol import VALID_PROTOCOLS
from exo_ros.canbus.specs import (
    FIRMWARE_SPECS,
    FIRMWARES,
    V3_SPEED_UNITS,
    VALID_MODELS,
    MotorSpec,
    motor_spec,
)
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.schema import (
    ConfigError,
    Field,
    config_error,
    read_parameters_file,
    refuse_unknown,
)


@dataclass(frozen=True, slots=True)
class BusConfig:
    """python-can bus settings (`can.Bus(interface=..., channel=..., bitrate=...)`)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000


@dataclass(frozen=True, slots=True)
class Device:
    """A validated device: bus, protocol name and one motor per joint (ordered as `joints`)."""

    bus: BusConfig
    protocol: str
    joints: tuple[str, ...]
    motors: dict[str, JointMotorMap]
    source: str = "<parameters>"
    #: The calibration file whose zero offsets were applied (exo_ros.calibration), if any.
    calibration: str | None = None
    #: The device file says its zeros were homed (`calibration: required`): a missing
    #: calibration file is then an error, never a silent fall-back to the file's zero_offset.
    calibration_required: bool = False

    def torque_limits(self) -> dict[str, float]:
        """Joint torque the device can deliver per joint (N·m): for patient validation."""
        return {j: m.torque_limit for j, m in self.motors.items()}

    def to_parameters(self) -> dict[str, Any]:
        """Flat ROS parameter names → values (inverse of `validate_device`)."""
        out: dict[str, Any] = {
            "bus.interface": self.bus.interface,
            "bus.channel": self.bus.channel,
            "bus.bitrate": self.bus.bitrate,
            "protocol": self.protocol,
            "joints": list(self.joints),
        }
        if self.calibration_required:
            out["calibration"] = "required"
        for joint, m in self.motors.items():
            p = f"motors.{joint}."
            out.update({
                p + "can_id": m.can_id, p + "model": m.spec.model,
                p + "firmware": m.spec.firmware, p + "direction": m.direction,
                p + "zero_offset": m.zero_offset, p + "joint_gear": m.joint_gear,
                p + "torque_scale": m.torque_scale, p + "torque_limit": m.torque_limit,
                p + "temperature_offset_c": m.spec.temperature_offset_c,
            })
            if not m.temperature_reported:
                out[p + "temperature"] = "none"
            if isinstance(m.spec, Cia402Spec):
                out.update(_cia402_parameters(m.spec, p))
            else:
                out.update(_explicit_ranges(m.spec, p))
            lo, hi = m.position_range
            if math.isfinite(lo):
                out[p + "position_min"] = lo
            if math.isfinite(hi):
                out[p + "position_max"] = hi
        return out


#: `calibration` (top level): "optional" (default: the record beside the device file is applied
#: when it exists) or "required" (the zeros were homed with `exo_can zero`: no record = error).
CALIBRATION_CHOICES = ("optional", "required")
#: `motors.<joint>.temperature`: "reported" (default: the replies must carry it) or "none"
#: (6-byte replies accepted knowingly, without over-temperature protection).
TEMPERATURE_CHOICES = ("reported", "none")
#: Per-motor range overrides (symmetric: the field spans ±value) -> MotorSpec (min, max) fields.
RANGE_KEYS = {"p_max": ("p_min", "p_max"), "v_max": ("v_min", "v_max"),
              "t_max": ("t_min", "t_max")}
#: The frame's mechanical range at a joint lies within one turn either way (rad).
FRAME_BOUND = 2 * math.pi

#: The device's top-level fields (every one has a default).
DEVICE_SCHEMA: tuple[Field, ...] = (
    Field("bus.interface", str, "python-can interface: socketcan, virtual, udp_multicast, ...",
          "socketcan", nonempty=True),
    Field("bus.channel", str, "CAN channel: can0, vcan0, a virtual channel name or a multicast "
          "group", "can0", nonempty=True),
    Field("bus.bitrate", int, "bit rate (bit/s); ignored by virtual buses", 1_000_000,
          unit="bit/s", lo=10_000, hi=8_000_000),
    Field("protocol", str, "CAN protocol of the motors", "ak_mit",
          choices=tuple(sorted(VALID_PROTOCOLS))),
    Field("joints", list, "joint order of the device: " + ", ".join(JOINT_NAMES),
          list(JOINT_NAMES)),
    Field("calibration", str, "required: the zeros were homed (exo_can zero) and a missing "
          "homing record is an error; optional: the record is applied when present",
          "optional", choices=CALIBRATION_CHOICES),
)


def motor_schema(joint: str, spec: MotorSpec | None = None,
                 torque_ceiling: float | None = None) -> tuple[Field, ...]:
    """The fields of `motors.<joint>.*`. The zero offset's and the torque limit's bounds
    depend on the motor (its MIT position field; its torque range × joint_gear ×
    torque_scale): without `spec` / `torque_ceiling` those bounds are left open.
    """
    p = f"motors.{joint}."
    zero_lo, zero_hi = (spec.p_min, spec.p_max) if spec is not None else (None, None)
    return (
        Field(p + "can_id", int, f"{joint} motor's CAN id", lo=1, hi=0x7F),
        Field(p + "model", str, f"{joint} motor model: " + ", ".join(sorted(VALID_MODELS)),
              nonempty=True),
        Field(p + "firmware", str, f"{joint} motor firmware: the framing and the MIT ranges",
              "legacy", choices=FIRMWARES),
        Field(p + "direction", int, f"{joint} joint = direction × (motor − zero_offset) / "
              "joint_gear: 1 or -1", 1, lo=-1, hi=1),
        Field(p + "zero_offset", float, f"{joint} motor position at joint zero, motor rad "
              "(a homing record's wins)", 0.0, unit="rad", lo=zero_lo, hi=zero_hi),
        Field(p + "joint_gear", float, f"{joint}: extra reduction between motor output and "
              "joint", 1.0, lo=0.01, hi=100.0),
        Field(p + "torque_scale", float, f"{joint}: calibrated true torque / reported torque",
              1.0, lo=0.1, hi=10.0),
        Field(p + "torque_limit", float, f"{joint} torque limit at the joint, N·m (never above "
              "the motor's range)", unit="N·m", lo=0.0, hi=torque_ceiling),
        Field(p + "temperature_offset_c", float, f"{joint}: °C the firmware adds to its "
              "temperature reading", 0.0, unit="°C", lo=-100.0, hi=100.0),
        Field(p + "temperature", str, f"{joint}: reported (8-byte replies required) or none "
              "(6-byte replies, NO over-temperature protection)", "reported",
              choices=TEMPERATURE_CHOICES),
        Field(p + "position_min", float, f"{joint} frame's mechanical range, lower end at the "
              "joint, rad", unit="rad", lo=-FRAME_BOUND, hi=FRAME_BOUND),
        Field(p + "position_max", float, f"{joint} frame's mechanical range, upper end at the "
              "joint, rad", unit="rad", lo=-FRAME_BOUND, hi=FRAME_BOUND),
        *(Field(p + key, float, f"{joint} MIT {what} range ±value, from the motor's manual "
                "(default: the model's and firmware's)", None, unit=unit, lo=0.01, hi=1e4)
          for key, what, unit in (("p_max", "position", "rad"), ("v_max", "velocity", "rad/s"),
                                  ("t_max", "torque", "N·m"))),
        Field(p + "v3_speed_unit", str, f"{joint}, V3 only: the velocity field's unit",
              None, choices=V3_SPEED_UNITS),
        Field(p + "eds", str, f"{joint}, protocol cia402: the drive's EDS/DCF file (relative "
              "to the device file; default: the shipped generic_cia402.eds)", None),
        Field(p + "rated_torque_nm", float, f"{joint}, cia402: the drive's motor rated torque "
              "(0x6076), the per-mille base of every torque", None, unit="N·m", lo=0.001,
              hi=1e4),
        Field(p + "counts_per_rad", float, f"{joint}, cia402: position actual (0x6064) units "
              "per rad at the drive output", None, lo=1e-6, hi=1e9),
        Field(p + "velocity_units_per_rad_s", float, f"{joint}, cia402: velocity actual "
              "(0x606C) units per rad/s (default: counts_per_rad, increments/s)", None,
              lo=1e-6, hi=1e9),
        Field(p + "mode", int, f"{joint}, cia402: modes of operation (0x6060): 10 cyclic "
              "synchronous torque, 4 profile torque (drives without CST)",
              int(Mode.CYCLIC_SYNCHRONOUS_TORQUE), lo=4, hi=10),
    )


MOTOR_FIELDS = tuple(f.name.rsplit(".", 1)[1] for f in motor_schema("joint"))


def device_schema(device: Device | None = None) -> list[Field]:
    """Every device field, the motors' bounds those of `device`'s motors when given: the one
    schema the file validation and the nodes' declared parameters share.
    """
    fields = list(DEVICE_SCHEMA)
    for joint in (device.joints if device is not None else JOINT_NAMES):
        if device is None:
            fields.extend(motor_schema(joint))
            continue
        m = device.motors[joint]
        fields.extend(motor_schema(joint, m.spec,
                                   m.spec.torque_abs_max * m.joint_gear * m.torque_scale))
    return fields


def _explicit_ranges(spec: Any, prefix: str) -> dict[str, Any]:
    """The range and speed-unit keys that differ from the registry (for `to_parameters`), so
    that a firmware changed on top of a device file is not pinned to the old firmware's ranges.
    """
    base = FIRMWARE_SPECS.get((spec.model, spec.firmware))
    out: dict[str, Any] = {}
    for key, (lo, hi) in RANGE_KEYS.items():
        if base is None or getattr(base, hi) != getattr(spec, hi) or (
                getattr(base, lo) != getattr(spec, lo)):
            out[prefix + key] = getattr(spec, hi)
    if spec.v3_speed_unit != "deg_s10":
        out[prefix + "v3_speed_unit"] = spec.v3_speed_unit
    return out


#: The keys a cia402 motor needs besides the common ones (the others are AK-only).
CIA402_REQUIRED = ("rated_torque_nm", "counts_per_rad", "t_max")
#: AK-only keys a cia402 motor refuses (they would be silently ignored).
CIA402_REFUSED = ("firmware", "p_max", "v3_speed_unit", "temperature_offset_c", "temperature")


def _cia402_parameters(spec: Cia402Spec, prefix: str) -> dict[str, Any]:
    """A CiA 402 motor's own keys (for `to_parameters`)."""
    out: dict[str, Any] = {prefix + "rated_torque_nm": spec.rated_torque_nm,
                           prefix + "counts_per_rad": spec.counts_per_rad,
                           prefix + "velocity_units_per_rad_s": spec.velocity_units_per_rad_s,
                           prefix + "mode": int(spec.mode), prefix + "t_max": spec.t_max,
                           prefix + "v_max": spec.v_max}
    if Path(spec.eds).name != Path(DEFAULT_EDS_NAME).name:
        out[prefix + "eds"] = spec.eds
    return out


def validate_device(params: Mapping[str, Any], source: str = "<parameters>") -> Device:
    """Validate flat device parameters; raise ConfigError naming source, key and range.

    A key under ``motors.`` that is no field of a joint of the device (``motors.kne.*``, a
    misspelt field) is refused: it would otherwise silently leave a default in use.
    """
    top = {f.name: f.take(params, source) for f in DEVICE_SCHEMA}
    joints = tuple(top["joints"])
    if sorted(joints) != sorted(JOINT_NAMES):
        raise config_error(source, "joints", f"expected {list(JOINT_NAMES)}, got {list(joints)}")
    refuse_unknown((key for key in params if key.startswith("motors.")),
                   {f"motors.{joint}.{field}" for joint in joints for field in MOTOR_FIELDS},
                   source)
    motors = {joint: (_cia402_motor(params, source, joint) if top["protocol"] == "cia402"
                      else _motor(params, source, joint)) for joint in joints}
    ids = [m.can_id for m in motors.values()]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{source}: motors: CAN ids must be distinct, got {ids}")
    bus = BusConfig(top["bus.interface"], top["bus.channel"], top["bus.bitrate"])
    return Device(bus, top["protocol"], joints, motors, source,
                  calibration_required=top["calibration"] == "required")


def _motor(params: Mapping[str, Any], source: str, joint: str) -> JointMotorMap:
    """One joint's motor: the fields whose bounds do not depend on the motor first, then its
    spec, then the zero offset and the torque limit against it.
    """
    p = f"motors.{joint}."

    def take(key: str, spec: MotorSpec | None = None, ceiling: float | None = None) -> Any:
        (field,) = (f for f in motor_schema(joint, spec, ceiling) if f.name == p + key)
        return field.take(params, source)

    model = take("model")
    if model.upper() not in {m.upper() for m in VALID_MODELS}:
        raise config_error(source, p + "model",
                           f"{model!r} is not one of {', '.join(sorted(VALID_MODELS))}")
    offset_c = take("temperature_offset_c")
    firmware = take("firmware")
    overrides: dict[str, Any] = {"temperature_offset_c": offset_c}
    for key, (lo_name, hi_name) in RANGE_KEYS.items():
        value = take(key)
        if value is not None:
            overrides.update({lo_name: -value, hi_name: value})
    unit = take("v3_speed_unit")
    if unit is not None:
        overrides["v3_speed_unit"] = unit
    try:
        spec = motor_spec(model, firmware, **overrides)
    except CanbusError as exc:
        raise ConfigError(f"{source}: {p}firmware: {exc} ({p}p_max, v_max, t_max)") from None
    can_id = take("can_id")
    direction = take("direction")
    if direction == 0:
        raise config_error(source, p + "direction", "must be 1 or -1, got 0")
    gear = take("joint_gear")
    scale = take("torque_scale")
    limit = take("torque_limit", spec, spec.torque_abs_max * gear * scale)
    if limit <= 0.0:
        raise ConfigError(f"{source}: {p}torque_limit: must be positive")
    zero = take("zero_offset", spec)
    # The frame's mechanical range (required: no silent ±inf): within one turn either way.
    for key in ("position_min", "position_max"):
        if p + key not in params:
            raise ConfigError(
                f"{source}: {p}{key}: missing: give the frame's mechanical range at the "
                "joint in rad (e.g. position_min: -0.1745, position_max: 2.7925); a reading "
                "outside it at start-up is refused, and the driver cuts torque past it")
    lo, hi = take("position_min"), take("position_max")
    if not lo < hi:
        raise ConfigError(f"{source}: {p}position_min: {lo:g} must be below "
                          f"position_max {hi:g}")
    reported = take("temperature") == "reported"
    try:
        motor = JointMotorMap(joint=joint, can_id=can_id, spec=spec, torque_limit=limit,
                              direction=direction, zero_offset=zero, joint_gear=gear,
                              torque_scale=scale, position_range=(lo, hi),
                              temperature_reported=reported)
    except (ValueError, TypeError, CanbusError) as exc:
        raise ConfigError(f"{source}: motors.{joint}: {exc}") from None
    problem = position_field_problem(motor)
    if problem:
        raise ConfigError(f"{source}: {p}zero_offset: {problem}")
    return motor


def _cia402_motor(params: Mapping[str, Any], source: str, joint: str) -> JointMotorMap:
    """One joint's CiA 402 drive (``protocol: cia402``): ``model: cia402``, the drive's
    scaling, its peak torque ``t_max`` (N·m at its output) and the common mapping fields.
    """
    p = f"motors.{joint}."

    def take(key: str, ceiling: float | None = None) -> Any:
        (field,) = (f for f in motor_schema(joint, None, ceiling) if f.name == p + key)
        return field.take(params, source)

    model = take("model")
    if model.lower() != CIA402_MODEL:
        raise config_error(source, p + "model", f"protocol cia402 needs model "
                           f"{CIA402_MODEL!r}, got {model!r}")
    for key in CIA402_REQUIRED:
        if params.get(p + key) is None:
            raise config_error(source, p + key, "missing: a cia402 drive needs "
                               + ", ".join(CIA402_REQUIRED) + " (from the drive's manual/EDS)")
    for key in CIA402_REFUSED:
        (field,) = (f for f in motor_schema(joint) if f.name == p + key)
        if p + key in params and params[p + key] != field.default:
            raise config_error(source, p + key, "an AK setting; a cia402 drive has no such "
                               "setting (it guards its own temperature: EMCY and FAULT)")
    eds = take("eds")
    if eds is None:
        try:
            eds = str(config_path(DEFAULT_EDS_NAME))
        except ConfigError:
            eds = DEFAULT_EDS
    elif not Path(eds).is_absolute() and source not in ("<parameters>", ""):
        eds = str(Path(source).resolve().parent / eds)
    if not Path(eds).is_file():
        raise config_error(source, p + "eds", f"no such file: {eds}")
    rated = take("rated_torque_nm")
    counts = take("counts_per_rad")
    speed_units = take("velocity_units_per_rad_s")
    v_max = take("v_max")
    try:
        spec = cia402_spec(rated_torque_nm=rated, peak_torque_nm=take("t_max"),
                           counts_per_rad=counts, velocity_units_per_rad_s=speed_units,
                           mode=take("mode"), eds=eds,
                           max_speed_rad_s=50.0 if v_max is None else v_max)
    except ValueError as exc:
        raise ConfigError(f"{source}: motors.{joint}: {exc}") from None
    gear, scale = take("joint_gear"), take("torque_scale")
    limit = take("torque_limit", spec.torque_abs_max * gear * scale)
    if limit <= 0.0:
        raise ConfigError(f"{source}: {p}torque_limit: must be positive")
    for key in ("position_min", "position_max"):
        if p + key not in params:
            raise ConfigError(f"{source}: {p}{key}: missing: give the frame's mechanical range "
                              "at the joint in rad")
    lo, hi = take("position_min"), take("position_max")
    if not lo < hi:
        raise ConfigError(f"{source}: {p}position_min: {lo:g} must be below "
                          f"position_max {hi:g}")
    direction = take("direction")
    if direction == 0:
        raise config_error(source, p + "direction", "must be 1 or -1, got 0")
    try:
        return JointMotorMap(joint=joint, can_id=take("can_id"), spec=spec, torque_limit=limit,
                             direction=direction, zero_offset=take("zero_offset"),
                             joint_gear=gear, torque_scale=scale, position_range=(lo, hi))
    except (ValueError, TypeError, CanbusError) as exc:
        raise ConfigError(f"{source}: motors.{joint}: {exc}") from None


def read_device_file(path: str | Path) -> Device:
    """Read and validate a device file as it is written, its own ``zero_offset``s included.

    What the nodes and tools run on is the device with its homing record applied:
    `exo_ros.calibration.load_device_file` (the one place the record is looked up).
    """
    return validate_device(read_parameters_file(path), str(path))


def session_firmware(device: Device, firmware: str) -> tuple[dict[str, Any], list[str]]:
    """Parameter overrides that make every motor of ``device`` speak ``firmware`` (exo_sim's
    ``--firmware``), and one note per motor whose ranges had to be substituted.

    A motor keeps its model's ranges for that firmware when they are documented and can express
    its torque_limit, and any explicit range of the device file. Otherwise (AK70-10 has no
    reported V3 range; an AK60-6 on V3 tops out at 12 N·m, below a 15 N·m limit) the session
    uses the smallest documented range of that firmware that covers the torque_limit, and the
    note says so: a simulation may substitute, hardware must not (set the ranges from the
    motor's manual). Raises ConfigError when no documented range covers the limit.
    """
    if firmware not in FIRMWARES:
        raise ConfigError(f"firmware {firmware!r} is not one of {', '.join(FIRMWARES)}")
    params = device.to_parameters()
    overrides: dict[str, Any] = {}
    notes: list[str] = []
    for joint, m in device.motors.items():
        p = f"motors.{joint}."
        overrides[p + "firmware"] = firmware
        if any(p + key in params for key in RANGE_KEYS):
            continue  # explicit ranges in the device file win
        needed = m.torque_limit / (m.joint_gear * m.torque_scale)
        own = FIRMWARE_SPECS.get((m.spec.model, firmware))
        if own is not None and own.torque_abs_max >= needed:
            continue
        fits = sorted((s for (_, fw), s in FIRMWARE_SPECS.items()
                       if fw == firmware and s.torque_abs_max >= needed),
                      key=lambda s: s.torque_abs_max)
        if not fits:
            raise ConfigError(f"{device.source}: {p}torque_limit {m.torque_limit:g} N·m: no "
                              f"documented {firmware} range can express it")
        sub = fits[0]
        overrides.update({p + "p_max": sub.p_max, p + "v_max": sub.v_max, p + "t_max": sub.t_max})
        if own is None:
            why = f"has no reported {firmware} range"
            fix = f"set {p}p_max, v_max and t_max from the motor's manual"
        else:
            why = (f"on {firmware} spans only ±{own.t_max:g} N·m, below its torque_limit "
                   f"{m.torque_limit:g} N·m")
            fix = (f"lower {p}torque_limit (and the patient's max_effort) to "
                   f"{own.torque_abs_max * m.joint_gear * m.torque_scale:g} N·m or use a "
                   "motor with a larger range")
        notes.append(f"{joint}: {m.spec.model} {why}; this simulated session uses the "
                     f"{sub.model} {firmware} ranges (P ±{sub.p_max:g} rad, V ±{sub.v_max:g} "
                     f"rad/s, T ±{sub.t_max:g} N·m). On hardware {fix}.")
    return overrides, notes




def config_path(name: str) -> Path:
    """A shipped config file: the ament share dir, the pip prefix, or this checkout.

    Raises ConfigError listing where it looked.
    """
    candidates = [Path(p) / "share" / "exo_ros" / "config" / name
                  for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    candidates.append(Path(sys.prefix) / "share" / "exo_ros" / "config" / name)
    candidates.append(Path(__file__).resolve().parent.parent / "config" / name)
    for path in candidates:
        if path.is_file():
            return path
    raise ConfigError(f"config file {name} not found (looked in "
                      f"{', '.join(str(c.parent) for c in candidates)})")
