"""The leg in a bag or a live view: /robot_description, /master/robot_description, /tf_static
and /tf, as CDR bytes from the joint states' CDR bytes (no rclpy: rosbags' typestore).

/robot_description is the patient's generated URDF (std_msgs/String, transient local, as
robot_state_publisher offers it); /master/robot_description the same leg with every link under
``master/`` and a translucent colour: the master's pose as a ghost over the patient's leg,
fixed to it at `base_link` (identity), so tracking error shows as the gap between the two.
/tf carries thigh → shank → foot from /slave/joint_states (the measured angles) and the
``master/`` chain from /master/joint_states, each at most `tf_rate_hz` (a modest rate: the 3D
view needs no 500 Hz, and a bag stays small). The stamps are the joint states' own.

Example:
    >>> legs = LegTopics(leg_urdf(patient), tf_rate_hz=50.0)
    >>> [topic for topic, _ in legs.latched(stamp_ns=0)]
    ['/robot_description', '/master/robot_description', '/tf_static']
    >>> legs.on_joint_states("/slave/joint_states", log_ns, cdr)  # /tf bytes, or None
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from exo_ros.view.kinematics import LegKinematics, Transform, prefixed_urdf

ROBOT_DESCRIPTION = "/robot_description"
MASTER_DESCRIPTION = "/master/robot_description"
TF = "/tf"
TF_STATIC = "/tf_static"
SLAVE_STATES = "/slave/joint_states"
MASTER_STATES = "/master/joint_states"
#: The master leg's frames in the one TF tree: ``master/thigh`` etc.
MASTER_PREFIX = "master/"
#: The ghost's colour (RGBA): a light blue at a third of opacity.
GHOST_RGBA = (0.35, 0.65, 1.0, 0.35)
#: The derived topics and their types (what a bag and exo_view add to the session's topics).
LEG_TOPICS: dict[str, str] = {
    ROBOT_DESCRIPTION: "std_msgs/msg/String",
    MASTER_DESCRIPTION: "std_msgs/msg/String",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    TF: "tf2_msgs/msg/TFMessage",
}
#: Topics whose one message must reach late joiners (transient local in a bag's QoS).
LATCHED_LEG_TOPICS = (ROBOT_DESCRIPTION, MASTER_DESCRIPTION, TF_STATIC)
DEFAULT_TF_RATE_HZ = 50.0

_JOINT_STATE = "sensor_msgs/msg/JointState"
_TF_MESSAGE = "tf2_msgs/msg/TFMessage"
_STRING = "std_msgs/msg/String"


@functools.lru_cache(maxsize=1)
def typestore() -> Typestore:
    """Rosbags' ROS 2 Jazzy types (String, TFMessage and JointState are all in it)."""
    return get_typestore(Stores.ROS2_JAZZY)


def ghost_urdf(urdf: str) -> str:
    """The master's ghost: `urdf` under ``master/`` with every visual translucent (the URDF's
    own material colour, which Foxglove and RViz both draw).
    """
    root = ET.fromstring(prefixed_urdf(urdf, MASTER_PREFIX, robot_name=None))
    root.set("name", MASTER_PREFIX.rstrip("/") + "_" + root.get("name", "leg"))
    rgba = " ".join(f"{c:g}" for c in GHOST_RGBA)
    for visual in root.iter("visual"):
        for old in visual.findall("material"):
            visual.remove(old)
        material = ET.SubElement(visual, "material", name="master_ghost")
        ET.SubElement(material, "color", rgba=rgba)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def split_ns(stamp_ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a time in ns."""
    return stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000


def string_cdr(text: str) -> bytes:
    """std_msgs/String as CDR."""
    store = typestore()
    return bytes(store.serialize_cdr(store.types[_STRING](data=text), _STRING))


def tf_message_cdr(transforms: Iterable[Transform], stamp_ns: int) -> bytes:
    """tf2_msgs/TFMessage as CDR, every transform stamped `stamp_ns`."""
    store = typestore()
    types = store.types
    sec, nanosec = split_ns(stamp_ns)
    stamp = types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    items = []
    for t in transforms:
        header = types["std_msgs/msg/Header"](stamp=stamp, frame_id=t.parent)
        items.append(types["geometry_msgs/msg/TransformStamped"](
            header=header, child_frame_id=t.child,
            transform=types["geometry_msgs/msg/Transform"](
                translation=types["geometry_msgs/msg/Vector3"](
                    x=t.translation[0], y=t.translation[1], z=t.translation[2]),
                rotation=types["geometry_msgs/msg/Quaternion"](
                    x=t.rotation[0], y=t.rotation[1], z=t.rotation[2], w=t.rotation[3]))))
    return bytes(store.serialize_cdr(types[_TF_MESSAGE](transforms=items), _TF_MESSAGE))


def decode(data: bytes, msgtype: str) -> Any:
    """A CDR message as rosbags' dataclass (tests, exo_report)."""
    return typestore().deserialize_cdr(data, msgtype)


@dataclass(frozen=True)
class JointSample:
    """What /tf needs of a sensor_msgs/JointState: stamp and positions by name."""

    stamp_ns: int
    positions: dict[str, float]


def joint_sample(data: bytes) -> JointSample:
    """The stamp (0 if unset) and the named positions of a JointState's CDR bytes."""
    msg = decode(data, _JOINT_STATE)
    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    positions = {str(n): float(p) for n, p in zip(msg.name, msg.position, strict=False)}
    return JointSample(stamp, positions)


class LegTopics:
    """The leg's derived messages from the patient's URDF and the session's joint states.

    Not thread-safe: one caller (a subscription callback or a writer thread).
    """

    def __init__(self, urdf: str, *, tf_rate_hz: float = DEFAULT_TF_RATE_HZ,
                 ghost: bool = True) -> None:
        if not (math.isfinite(tf_rate_hz) and tf_rate_hz > 0.0):
            raise ValueError(f"tf_rate_hz {tf_rate_hz!r} must be positive")
        self.urdf = urdf
        self.ghost = ghost
        self.period_ns = int(1e9 / tf_rate_hz)
        self.sources = {SLAVE_STATES: LegKinematics.from_urdf(urdf)}
        if ghost:
            self.sources[MASTER_STATES] = LegKinematics.from_urdf(urdf, MASTER_PREFIX)
        self._last_ns: dict[str, int] = {}

    @property
    def topics(self) -> dict[str, str]:
        """The derived topics this instance writes (name → type)."""
        return {k: v for k, v in LEG_TOPICS.items() if self.ghost or k != MASTER_DESCRIPTION}

    def static_transforms(self) -> list[Transform]:
        """The fixed joints of both legs, and the ghost's root on the leg's root."""
        slave = self.sources[SLAVE_STATES]
        out = slave.static()
        if self.ghost:
            root = self._root(slave)
            out.append(Transform(root, MASTER_PREFIX + root, (0.0, 0.0, 0.0),
                                 (0.0, 0.0, 0.0, 1.0)))
            out += self.sources[MASTER_STATES].static()
        return out

    @staticmethod
    def _root(kinematics: LegKinematics) -> str:
        joints = [*kinematics.fixed, *kinematics.movable]
        children = {j.child for j in joints}
        roots = [j.parent for j in joints if j.parent not in children]
        return roots[0] if roots else "base_link"

    def latched(self, stamp_ns: int) -> list[tuple[str, bytes]]:
        """The one-off messages: the descriptions and /tf_static, stamped `stamp_ns`."""
        out = [(ROBOT_DESCRIPTION, string_cdr(self.urdf))]
        if self.ghost:
            out.append((MASTER_DESCRIPTION, string_cdr(ghost_urdf(self.urdf))))
        out.append((TF_STATIC, tf_message_cdr(self.static_transforms(), stamp_ns)))
        return out

    def on_joint_states(self, topic: str, log_ns: int, data: bytes) -> bytes | None:
        """/tf bytes for this joint state if one is due (at most `tf_rate_hz` per source
        topic, by `log_ns`); None if not due, not a source, or not decodable.
        """
        kinematics = self.sources.get(topic)
        if kinematics is None:
            return None
        last = self._last_ns.get(topic)
        if last is not None and 0 <= log_ns - last < self.period_ns:
            return None
        try:
            sample = joint_sample(data)
        except Exception:  # a malformed message shows as a gap, never as a stop of the writer
            return None
        transforms = kinematics.moving(sample.positions)
        if not transforms:
            return None
        self._last_ns[topic] = log_ns
        return tf_message_cdr(transforms, sample.stamp_ns or log_ns)
