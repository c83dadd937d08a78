"""The leg's frames from its URDF and the joint angles: what /tf_static and /tf carry.

The URDF is the one `exo_ros.urdf.leg_urdf` generates (fixed `thigh_mount`, revolute `knee`
and `ankle`); any URDF tree of fixed, revolute and continuous joints reads the same way. Each
joint's transform is parent → child: its origin (xyz, then rpy as URDF fixed axes, R = Rz Ry Rx)
followed by the rotation by the joint angle about its axis. Quaternions are (x, y, z, w), as
geometry_msgs/Quaternion orders them.

Example:
    >>> legs = LegKinematics.from_urdf(leg_urdf(patient))
    >>> [t.child for t in legs.moving({"knee": 0.3, "ankle": 0.0})]
    ['shank', 'foot']
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass

from exo_ros.schema import ConfigError

Vector = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]

#: The joint types a leg's URDF may hold (prismatic/planar/floating are not in a leg).
SUPPORTED_TYPES = ("fixed", "revolute", "continuous")


@dataclass(frozen=True, slots=True)
class Transform:
    """parent → child: a translation (m) and a unit quaternion (x, y, z, w)."""

    parent: str
    child: str
    translation: Vector
    rotation: Quaternion


@dataclass(frozen=True, slots=True)
class UrdfJoint:
    """One joint of the URDF: its origin, axis (unit) and type."""

    name: str
    kind: str
    parent: str
    child: str
    xyz: Vector
    rpy: Vector
    axis: Vector = (1.0, 0.0, 0.0)


def quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """The rotation a then b in the rotated frame (a ⊗ b), both (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> Quaternion:
    """URDF's rpy (fixed axes x, y, z; R = Rz(yaw) Ry(pitch) Rx(roll)) as a quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def quaternion_about(axis: Vector, angle: float) -> Quaternion:
    """A rotation by `angle` (rad) about the unit `axis`."""
    s = math.sin(angle / 2)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2))


def rotate(q: Quaternion, v: Vector) -> Vector:
    """`v` rotated by the unit quaternion `q`."""
    x, y, z, _ = quaternion_multiply(quaternion_multiply(q, (*v, 0.0)),
                                     (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def compose(a: Transform, b: Transform) -> Transform:
    """a.parent → b.child from a (parent → x) and b (x → child)."""
    moved = rotate(a.rotation, b.translation)
    translation = (a.translation[0] + moved[0], a.translation[1] + moved[1],
                   a.translation[2] + moved[2])
    return Transform(a.parent, b.child, translation, quaternion_multiply(a.rotation, b.rotation))


def _floats(text: str | None, default: Vector, what: str) -> Vector:
    if text is None:
        return default
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        raise ConfigError(f"URDF: {what} {text!r} is not three numbers") from None
    if len(values) != 3 or not all(map(math.isfinite, values)):
        raise ConfigError(f"URDF: {what} {text!r} is not three finite numbers")
    return (values[0], values[1], values[2])


def parse_joints(urdf: str) -> list[UrdfJoint]:
    """The URDF's joints in document order; ConfigError naming the joint for anything a leg's
    URDF cannot hold (an unknown type, a zero axis, a missing parent or child).
    """
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as exc:
        raise ConfigError(f"URDF is not XML: {exc}") from None
    joints = []
    for element in root.findall("joint"):  # not the joints of a <ros2_control> tag
        name = element.get("name", "")
        kind = element.get("type", "")
        if kind not in SUPPORTED_TYPES:
            raise ConfigError(f"URDF joint {name!r}: type {kind!r} not one of "
                              f"{', '.join(SUPPORTED_TYPES)}")
        parent, child = element.find("parent"), element.find("child")
        if parent is None or child is None or not parent.get("link") or not child.get("link"):
            raise ConfigError(f"URDF joint {name!r}: needs a parent and a child link")
        origin = element.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0),
                      f"joint {name!r} origin xyz")
        rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0),
                      f"joint {name!r} origin rpy")
        axis_element = element.find("axis")
        axis = _floats(axis_element.get("xyz") if axis_element is not None else None,
                       (1.0, 0.0, 0.0), f"joint {name!r} axis")
        norm = math.sqrt(sum(a * a for a in axis))
        if norm < 1e-9:
            raise ConfigError(f"URDF joint {name!r}: zero axis")
        joints.append(UrdfJoint(name, kind, str(parent.get("link")), str(child.get("link")),
                                xyz, rpy, (axis[0] / norm, axis[1] / norm, axis[2] / norm)))
    return joints


@dataclass(frozen=True)
class LegKinematics:
    """The URDF's joints, split into the fixed ones (/tf_static) and the moving ones (/tf).

    `prefix` goes before every frame name ("master/" for the master leg's ghost), so two legs
    from one URDF live side by side in one TF tree.
    """

    fixed: tuple[UrdfJoint, ...]
    movable: tuple[UrdfJoint, ...]
    prefix: str = ""

    @classmethod
    def from_urdf(cls, urdf: str, prefix: str = "") -> LegKinematics:
        """The kinematics of a URDF text (see `parse_joints`)."""
        joints = parse_joints(urdf)
        return cls(tuple(j for j in joints if j.kind == "fixed"),
                   tuple(j for j in joints if j.kind != "fixed"), prefix)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The moving joints' names, in URDF order."""
        return tuple(j.name for j in self.movable)

    def _transform(self, joint: UrdfJoint, angle: float) -> Transform:
        rotation = quaternion_from_rpy(*joint.rpy)
        if joint.kind != "fixed":
            rotation = quaternion_multiply(rotation, quaternion_about(joint.axis, angle))
        return Transform(self.prefix + joint.parent, self.prefix + joint.child, joint.xyz,
                         rotation)

    def static(self) -> list[Transform]:
        """The fixed joints' transforms (published once, latched)."""
        return [self._transform(j, 0.0) for j in self.fixed]

    def moving(self, positions: Mapping[str, float]) -> list[Transform]:
        """The moving joints' transforms at `positions` (rad, by joint name). A joint without
        a finite position is left out: its child frame then ages in the viewer instead of
        showing a made-up angle.
        """
        out = []
        for joint in self.movable:
            angle = positions.get(joint.name)
            if angle is not None and math.isfinite(angle):
                out.append(self._transform(joint, angle))
        return out

    def chain(self, positions: Mapping[str, float], tip: str) -> Transform | None:
        """Root → `tip` (a link name without the prefix) at `positions`, or None if `tip` is
        not in the tree or a joint on the way has no position.
        """
        by_child = {t.child: t for t in [*self.static(), *self.moving(positions)]}
        frame = self.prefix + tip
        if frame not in by_child:
            return None
        path: list[Transform] = []
        while frame in by_child and len(path) <= len(by_child):  # bounded: no cycle hangs
            path.append(by_child[frame])
            frame = by_child[frame].parent
        total = path[-1]
        for step in reversed(path[:-1]):
            total = compose(total, step)
        return total


def prefixed_urdf(urdf: str, prefix: str, robot_name: str | None = None) -> str:
    """The URDF with `prefix` before every link name (and joint name), for a second copy of
    the leg in one scene (the master's ghost).
    """
    root = ET.fromstring(urdf)
    if robot_name is not None:
        root.set("name", robot_name)
    for link in root.iter("link"):
        link.set("name", prefix + link.get("name", ""))
    for joint in root.findall("joint"):
        joint.set("name", prefix + joint.get("name", ""))
        for tag in ("parent", "child"):
            element = joint.find(tag)
            if element is not None:
                element.set("link", prefix + element.get("link", ""))
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
