"""Synthetic session bags (no ROS graph): for tests, demos and the session runner's checks.

Messages are built and CDR-serialized with rosbags' ROS 2 Jazzy typestore and written either by
rosbags' own rosbag2 writer (a stand-in for ``ros2 bag record``: a different writer of the same
format) or by `BagWriter`, the writer behind ``exo_record``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from exo_ros.recording.metadata import TopicInfo, qos_dict
from exo_ros.recording.schemas import SESSION_TOPICS, definition, typestore

#: (topic, receive time ns, message object of the Jazzy typestore)
Entry = tuple[str, int, Any]


def _time(ns: int) -> Any:
    t = typestore().types["builtin_interfaces/msg/Time"]
    return t(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def joint_state(stamp_ns: int, names: Sequence[str], position: Sequence[float] = (),
                velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> Any:
    """A sensor_msgs/JointState (empty arrays where not given, as ROS allows)."""
    types = typestore().types
    header = types["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id="")
    return types["sensor_msgs/msg/JointState"](
        header=header, name=list(names), position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64))


def diagnostic_array(stamp_ns: int,
                     statuses: Iterable[tuple[str, int, str, Mapping[str, str]]]) -> Any:
    """A diagnostic_msgs/DiagnosticArray from (name, level, message, key/values)."""
    types = typestore().types
    status_t = types["diagnostic_msgs/msg/DiagnosticStatus"]
    kv_t = types["diagnostic_msgs/msg/KeyValue"]
    header = types["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id="")
    return types["diagnostic_msgs/msg/DiagnosticArray"](header=header, status=[
        status_t(level=int(level), name=name, message=message, hardware_id="synthetic",
                 values=[kv_t(key=k, value=str(v)) for k, v in values.items()])
        for name, level, message, values in statuses])


def bool_msg(value: bool) -> Any:
    """A std_msgs/Bool."""
    return typestore().types["std_msgs/msg/Bool"](data=bool(value))


def _type_of(topic: str, msg: Any) -> str:
    return SESSION_TOPICS.get(topic) or msg.__msgtype__


def write_bag(path: str | Path, entries: Iterable[Entry], *, writer: str = "rosbags",
              storage: str = "mcap", custom_data: Mapping[str, str] | None = None) -> Path:
    """Write `entries` into a new bag directory with the chosen writer ("rosbags" or "exo")."""
    path = Path(path)
    entries = sorted(entries, key=lambda e: e[1])
    store = typestore()
    if writer == "exo":
        from exo_ros.recording.bag import BagWriter

        bag = BagWriter(path, custom_data=custom_data)
        channels: dict[str, int] = {}
        for topic, log_ns, msg in entries:
            if topic not in channels:
                msgtype = _type_of(topic, msg)
                msgdef, type_hash = definition(msgtype)
                channels[topic] = bag.add_topic(TopicInfo(topic, msgtype, msgdef, type_hash,
                                                          [qos_dict()]))
            bag.write(channels[topic], log_ns, store.serialize_cdr(msg, msg.__msgtype__))
        bag.close()
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as bag:
        for key, value in (custom_data or {}).items():
            bag.set_custom_data(key, value)
        conns: dict[str, Any] = {}
        for topic, log_ns, msg in entries:
            if topic not in conns:
                conns[topic] = bag.add_connection(topic, _type_of(topic, msg), typestore=store)
            bag.write(conns[topic], log_ns, store.serialize_cdr(msg, msg.__msgtype__))
    return path
