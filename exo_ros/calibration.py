"""The homing record beside the device file: each motor's zero, written by `exo_can zero`.

The shipped device file is a template and is never edited by a tool; a lab's homing lives in
``<device>.calibration.yaml`` next to the lab's device file (or a path given explicitly)::

    # written by exo_can zero
    calibration:
      knee:
        can_id: 1
        model: AK70-10
        protocol: ak_mit
        firmware: unknown
        method: set_zero        # set_zero: the motor's own zero was set | host: only recorded
        zero_pose: 0.0          # joint rad where the joint stood when it was homed
        zero_offset: 0.0        # motor rad at joint zero: replaces motors.knee.zero_offset
        date: 2026-12-17T12:00:00+00:00

Precedence for ``zero_offset`` (highest first): a ``motors.<joint>.zero_offset`` ROS parameter
given to a node explicitly, then this file, then the device file. A record whose ``can_id`` or
``model`` differs from the device file's motor is refused (a swapped motor keeps no one's zero).
"""

from __future__ import annotations

import dataclasses
import datetime
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from exo_ros.canbus.homing import forget_joint, write_text_atomically
from exo_ros.canbus.joint_map import position_field_problem
from exo_ros.device import Device, read_device_file
from exo_ros.schema import ConfigError, read_yaml

__all__ = [
    "CALIBRATION_SUFFIX",
    "METHODS",
    "ZeroRecord",
    "apply_calibration",
    "calibrate",
    "calibration_path_for",
    "load_device_file",
    "read_calibration",
    "record_zero",
    "write_zero_record",
]

CALIBRATION_SUFFIX = ".calibration.yaml"
#: ``set_zero``: the motor's zero was set at the pose (SET_ZERO); ``host``: the motor's reading
#: at the pose was recorded, its own zero untouched (firmware whose zero does not survive power).
METHODS = ("set_zero", "host")
_FIELDS = ("can_id", "model", "protocol", "firmware", "method", "zero_pose", "zero_offset",
           "date")


def calibration_path_for(device_file: str | Path) -> Path:
    """``config/exoskeleton.yaml`` → ``config/exoskeleton.calibration.yaml``."""
    path = Path(device_file)
    return path.with_name(path.stem + CALIBRATION_SUFFIX)


@dataclasses.dataclass(frozen=True, slots=True)
class ZeroRecord:
    """One motor's homing: where its zero is and how and when it was set."""

    joint: str
    can_id: int
    model: str
    zero_offset: float  # motor rad at joint zero
    zero_pose: float = 0.0  # joint rad at homing
    method: str = "set_zero"
    protocol: str = "ak_mit"
    firmware: str = "unknown"
    date: str = ""

    def to_yaml(self) -> dict[str, Any]:
        """The record's mapping in the file (without the joint, which is its key)."""
        out = {name: getattr(self, name) for name in _FIELDS}
        out["date"] = self.date or datetime.datetime.now(datetime.timezone.utc).isoformat(
            timespec="seconds")
        return out


def _record(path: Path, joint: str, raw: Any) -> ZeroRecord:
    where = f"{path}: calibration.{joint}"
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a mapping")
    unknown = sorted(set(raw) - set(_FIELDS))
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key")
    for key in ("can_id", "model", "zero_offset"):
        if key not in raw:
            raise ConfigError(f"{where}.{key}: missing")
    can_id = raw["can_id"]
    if isinstance(can_id, bool) or not isinstance(can_id, int):
        raise ConfigError(f"{where}.can_id: expected an integer, got {can_id!r}")
    numbers = {}
    for key in ("zero_offset", "zero_pose"):
        value = raw.get(key, 0.0)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
                value):
            raise ConfigError(f"{where}.{key}: expected a finite number, got {value!r}")
        numbers[key] = float(value)
    method = raw.get("method", "set_zero")
    if method not in METHODS:
        raise ConfigError(f"{where}.method: {method!r} is not one of {', '.join(METHODS)}")
    return ZeroRecord(joint, can_id, str(raw["model"]), numbers["zero_offset"],
                      numbers["zero_pose"], method, str(raw.get("protocol", "ak_mit")),
                      str(raw.get("firmware", "unknown")), str(raw.get("date", "")))


def read_calibration(path: str | Path) -> dict[str, ZeroRecord]:
    """The records of a calibration file, by joint; ConfigError naming the file and key."""
    path = Path(path)
    document = read_yaml(path)
    section = document.get("calibration") if isinstance(document, Mapping) else None
    if not isinstance(section, Mapping):
        raise ConfigError(f"{path}: expected 'calibration: {{joint: record}}'")
    return {str(j): _record(path, str(j), raw) for j, raw in section.items()}


def write_zero_record(path: str | Path, record: ZeroRecord) -> None:
    """Add or replace one joint's record, keeping the others; atomic (never half a file)."""
    import yaml

    path = Path(path)
    records = read_calibration(path) if path.exists() else {}
    records[record.joint] = record
    body = {"calibration": {j: r.to_yaml() for j, r in records.items()}}
    text = ("# written by exo_can zero: each motor's zero (see exo_ros/calibration.py);\n"
            "# applied over the device file's zero_offset by exo_ros.device\n"
            + yaml.safe_dump(body, sort_keys=False, allow_unicode=True))
    write_text_atomically(path, text)


def load_device_file(path: str | Path, calibration: str | Path | None = None) -> Device:
    """Read and validate a device file, then apply its calibration file when there is one.

    The calibration (the zeros written by `exo_can zero`) is ``calibration`` or, by default,
    ``<device>.calibration.yaml`` beside the device file; its ``zero_offset`` replaces the
    device file's (the precedence: this module's docstring). An explicit ``calibration``
    path that does not exist is an error; a missing default file is one only when the device
    file says ``calibration: required``.
    """
    return calibrate(read_device_file(path), path, calibration)


def calibrate(device: Device, device_file: str | Path | None,
              explicit: str | Path | None = None) -> Device:
    """The device with its homing record applied: ``explicit`` (must exist), else the file
    beside ``device_file`` when it exists. A device file that says ``calibration: required``
    (its zeros were homed) without a record is a ConfigError: its own zero_offsets are not the
    homing, and a leg driven from a wrong zero is pushed against its stops.
    """
    if explicit:
        cal = Path(explicit)
        if not cal.exists():
            raise ConfigError(f"{cal}: calibration file not found (calibration_file)")
    elif device_file:
        cal = calibration_path_for(device_file)
        if not cal.exists():
            if device.calibration_required:
                raise ConfigError(
                    f"{device.source}: calibration: required, but {cal} is missing: home the "
                    "motors (exo_can zero --exoskeleton FILE) or restore the record")
            return device
    elif device.calibration_required:
        raise ConfigError(f"{device.source}: calibration: required, but no calibration file is "
                          "known: pass exoskeleton_file:= (the record beside it) or "
                          "calibration_file:=")
    else:
        return device
    return apply_calibration(device, read_calibration(cal), str(cal))


def record_zero(device: Device, joint: str, target: str | Path, *, pose: float = 0.0,
                reading: float | None = None, method: str = "set_zero",
                firmware: str = "unknown", pose_file: str | Path | None = None) -> list[str]:
    """Record a homing of ``joint`` in ``target``: the one path `exo_can zero` and the nodes'
    ``~/zero`` share, so that no zero is set that the next start-up does not apply.

    ``pose`` is the joint's angle at the reference pose (rad); ``reading`` the motor position
    read there (rad), None after a SET_ZERO (the motor then reads 0 at the pose by definition).
    The joint is dropped from the last-shutdown ``pose_file`` (its pose was in the old zero's
    units and would look like a jump). Returns the lines to report.
    """
    m = device.motors[joint]
    offset = (0.0 if reading is None else reading) - m.direction * m.joint_gear * pose
    lines = []
    if pose_file is not None and forget_joint(pose_file, joint):
        lines.append(f"dropped {joint} from {pose_file} (its pose was in the old zero)")
    write_zero_record(target, ZeroRecord(
        joint=joint, can_id=m.can_id, model=m.spec.model, zero_offset=offset, zero_pose=pose,
        method=method, protocol=device.protocol, firmware=firmware))
    lines.append(f"recorded in {target}: {joint} zero_offset {offset:+.4f} rad at pose "
                 f"{math.degrees(pose):+g}° (replaces the device file's zero_offset at every "
                 "start-up)")
    return lines


def apply_calibration(device: Device, records: Mapping[str, ZeroRecord], source: str) -> Device:
    """The device with each recorded joint's ``zero_offset``; ConfigError when a record does
    not belong to the device file's motor for that joint (id or model) or cannot be encoded.
    """
    motors = dict(device.motors)
    for joint, rec in records.items():
        m = motors.get(joint)
        if m is None:
            raise ConfigError(f"{source}: calibration.{joint}: no such joint in {device.source}")
        if rec.can_id != m.can_id or rec.model.upper() != m.spec.model.upper():
            raise ConfigError(
                f"{source}: calibration.{joint}: recorded on motor id {rec.can_id} "
                f"({rec.model}), but {device.source} has id {m.can_id} ({m.spec.model}) for "
                f"{joint}: a swapped motor or a stale file; re-home it (exo_can zero --id "
                f"{m.can_id})")
        if not m.spec.p_min <= rec.zero_offset <= m.spec.p_max:
            raise ConfigError(f"{source}: calibration.{joint}.zero_offset: {rec.zero_offset:g} "
                              f"outside the position field {m.spec.p_min:g}..{m.spec.p_max:g}")
        motors[joint] = dataclasses.replace(m, zero_offset=rec.zero_offset)
        problem = position_field_problem(motors[joint])
        if problem:
            raise ConfigError(f"{source}: calibration.{joint}.zero_offset: {problem}")
    return dataclasses.replace(device, motors=motors, calibration=source)
