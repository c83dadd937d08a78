"""Homing that survives a power cycle: the last clean shutdown's pose, and the lost-zero check.

An AK motor measures its output through its own gear with a single-turn rotor encoder: after a
power cycle it may count one rotor revolution more or less, so the output reading jumps by
``2π / gear`` (at the joint: 60° for 6:1, 40° for 9:1, 36° for 10:1, divided again by any
external ``joint_gear``). Inside the frame's mechanical range such a jump looks like a real pose
and gravity compensation computed from it pushes the leg the wrong way. So the pose at every
clean shutdown is written to a small file, and at the next start-up each joint is compared with
it: a difference close to a whole number of revolutions is a lost zero, anything else is a leg
that was moved while the power was off (legitimate; it is not reported).

The pose file (YAML, beside the device file: ``<device>.last_pose.yaml``)::

    clean_shutdown: 2026-12-17T12:00:00+00:00
    joints: {knee: 0.31, ankle: -0.02}    # joint rad at the shutdown

Pure functions and file I/O only (no bus, no ROS).
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

from exo_ros.canbus.errors import CanbusError

__all__ = [
    "POSE_FILE_SUFFIX",
    "HomingProblem",
    "PoseFileError",
    "check_homing",
    "forget_joint",
    "homing_problems",
    "joint_revolution",
    "pose_path_for",
    "read_shutdown_pose",
    "write_shutdown_pose",
]

#: The pose file sits beside the device file: ``exoskeleton.yaml`` → ``exoskeleton.last_pose.yaml``.
POSE_FILE_SUFFIX = ".last_pose.yaml"

#: Default tolerance of the jump test at the joint: a relaxed joint settles a little when the
#: power goes, and a revolution is never less than a few times this.
DEFAULT_TOLERANCE_RAD = math.radians(5.0)


class PoseFileError(CanbusError):
    """The last-shutdown pose file exists but cannot be read; the message names it."""


def joint_revolution(gear_ratio: float, joint_gear: float = 1.0) -> float:
    """One motor (rotor) revolution seen at the joint, rad: ``2π / (gear_ratio · joint_gear)``.

    Example:
        >>> round(math.degrees(joint_revolution(6.0)), 6), round(math.degrees(joint_revolution(9)))
        (60.0, 40)
    """
    if not (math.isfinite(gear_ratio) and gear_ratio > 0 and math.isfinite(joint_gear)
            and joint_gear > 0):
        raise ValueError(f"gear ratios must be > 0, got {gear_ratio}, {joint_gear}")
    return 2.0 * math.pi / (gear_ratio * joint_gear)


@dataclasses.dataclass(frozen=True, slots=True)
class HomingProblem:
    """A lost zero: the joint reads ``revolutions`` whole motor revolutions off its stored pose."""

    joint: str
    stored: float  # joint rad at the last clean shutdown
    measured: float  # joint rad now
    revolutions: int
    revolution: float  # one motor revolution at the joint, rad

    @property
    def jump(self) -> float:
        """Measured - stored, rad."""
        return self.measured - self.stored

    @property
    def message(self) -> str:
        """One line: the joint, the jump, and what it means."""
        return (f"{self.joint} reads {math.degrees(self.measured):+.1f}°, it was "
                f"{math.degrees(self.stored):+.1f}° at the last clean shutdown: a jump of "
                f"{math.degrees(self.jump):+.1f}° = {self.revolutions:+d} × "
                f"{math.degrees(self.revolution):.0f}° (motor revolutions through the gear): "
                "lost zero")

    def recovery(self, can_id: int | None = None) -> str:
        """What to do: a guided re-home, or set the zero again at the reference pose."""
        which = f" --id {can_id}" if can_id is not None else ""
        return (f"do not trust the {self.joint} reading: move the joint to its reference pose "
                f"and re-home (exo_can zero{which}), or if the joint did not move while off, "
                f"correct the zero by {math.degrees(-self.jump):+.0f}° and run exo_can "
                "selftest again")


def check_homing(stored: float, measured: float, gear: float, *, joint: str = "joint",
                 tolerance: float = DEFAULT_TOLERANCE_RAD) -> HomingProblem | None:
    """Compare a joint with its last-clean-shutdown pose; a HomingProblem for a lost zero.

    ``gear`` is the whole reduction from rotor to joint (the motor's gear ratio × joint_gear).
    A difference within ``tolerance`` of a non-zero multiple of ``2π / gear`` is a lost zero;
    a difference within ``tolerance`` of zero, or not near any multiple (the leg was moved while
    off), is not. The tolerance is capped at a quarter revolution so the two never overlap.

    Example:
        >>> check_homing(0.0, math.radians(60.5), 6.0, joint="ankle").revolutions
        1
        >>> check_homing(0.0, math.radians(20.0), 6.0) is None
        True
    """
    for name, value in (("stored", stored), ("measured", measured)):
        if not math.isfinite(value):
            raise ValueError(f"{name} pose must be finite, got {value}")
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be > 0, got {tolerance}")
    revolution = joint_revolution(gear)
    tol = min(tolerance, revolution / 4.0)
    jump = measured - stored
    k = round(jump / revolution)
    if k == 0 or abs(jump - k * revolution) > tol:
        return None
    return HomingProblem(joint, stored, measured, int(k), revolution)


#: Environment variable naming a directory for the pose files instead of beside the device
#: file (a read-only lab configuration; the test suite, which must not write into the source).
POSE_DIR_ENV = "EXO_ROS_POSE_DIR"


def pose_path_for(device_file: str | Path) -> Path:
    """The pose file beside a device file: ``config/exoskeleton.yaml`` →
    ``config/exoskeleton.last_pose.yaml``; in ``$EXO_ROS_POSE_DIR`` when that is set, named
    after the device file and a hash of its path (``exoskeleton-1a2b3c4d.last_pose.yaml``).
    """
    path = Path(device_file)
    directory = os.environ.get(POSE_DIR_ENV)
    if not directory:
        return path.with_name(path.stem + POSE_FILE_SUFFIX)
    # One directory for many device files: the name carries the device file's own path.
    tag = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:8]
    return Path(directory) / f"{path.stem}-{tag}{POSE_FILE_SUFFIX}"


def write_shutdown_pose(path: str | Path, pose: Mapping[str, float],
                        when: datetime.datetime | None = None) -> None:
    """Write the pose (joint rad) at a clean shutdown, atomically (a crash mid-write leaves the
    previous file, never half a file).
    """
    import yaml  # lazy: the canbus core imports without PyYAML
    joints = {}
    for joint, value in pose.items():
        if not math.isfinite(value):
            raise ValueError(f"pose of {joint} must be finite, got {value}")
        joints[str(joint)] = float(value)
    when = when or datetime.datetime.now(datetime.UTC)
    text = ("# written by the CAN driver at a clean shutdown; compared at the next start-up\n"
            + yaml.safe_dump({"clean_shutdown": when.isoformat(), "joints": joints},
                             sort_keys=False))
    write_text_atomically(path, text)


def write_text_atomically(path: str | Path, text: str) -> None:
    """Replace `path` with `text` in one rename: a crash mid-write leaves the previous file,
    never half a file (the pose file here, the calibration file in exo_ros.calibration).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_shutdown_pose(path: str | Path) -> dict[str, float] | None:
    """The stored pose (joint rad), None when there is no file; PoseFileError when it is
    unreadable (a start-up must not silently skip the check on a corrupt file).
    """
    import yaml
    path = Path(path)
    if not path.exists():
        return None
    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise PoseFileError(f"{path}: cannot read the last-shutdown pose: "
                          f"{' '.join(str(exc).split())}") from None
    joints = document.get("joints") if isinstance(document, dict) else None
    if not isinstance(joints, dict) or not joints:
        raise PoseFileError(f"{path}: expected 'joints: {{name: rad}}'")
    out: dict[str, float] = {}
    for joint, value in joints.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
                value):
            raise PoseFileError(f"{path}: joints.{joint}: expected a finite number, got {value!r}")
        out[str(joint)] = float(value)
    return out


def homing_problems(stored: Mapping[str, float], measured: Mapping[str, float],
                    gears: Mapping[str, float], *, tolerance: float = DEFAULT_TOLERANCE_RAD
                    ) -> list[HomingProblem]:
    """:func:`check_homing` for every joint present in all three mappings (start-up use)."""
    out = []
    for joint, now in measured.items():
        if joint in stored and joint in gears and math.isfinite(now):
            problem = check_homing(stored[joint], now, gears[joint], joint=joint,
                                   tolerance=tolerance)
            if problem is not None:
                out.append(problem)
    return out


def forget_joint(path: str | Path, joint: str) -> bool:
    """Drop ``joint`` from the pose file after it was re-homed (its old pose is in the old
    zero's units and would look like a jump); the file goes when no joint is left. True if
    something was dropped.
    """
    path = Path(path)
    pose = read_shutdown_pose(path)
    if pose is None or joint not in pose:
        return False
    del pose[joint]
    if pose:
        write_shutdown_pose(path, pose)
    else:
        path.unlink()
    return True
