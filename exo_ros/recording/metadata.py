"""rosbag2 ``metadata.yaml`` as rosbag2 Jazzy writes it (version 9), without rosbag2.

`ros2 bag info/play` and rosbags read a bag directory through this file, and rosbags matches
each topic here against the MCAP channel by name, type *and* offered QoS, so the QoS written here
must be exactly the channel's (both come from the same `TopicInfo`).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

#: rosbag2 Jazzy's metadata version (9: QoS profiles as a YAML list with policy names).
METADATA_VERSION = 9
STORAGE_IDENTIFIER = "mcap"
ROS_DISTRO = "jazzy"
METADATA_FILE = "metadata.yaml"

#: rmw's "infinite" duration, as rosbag2 writes it ({sec: 9223372036, nsec: 854775807}).
INFINITE_NS = 2**63 - 1


def duration_dict(nanoseconds: int) -> dict[str, int]:
    """A QoS duration as rosbag2 writes it; 0 stays 0 (unspecified)."""
    nanoseconds = min(int(nanoseconds), INFINITE_NS)
    return {"sec": nanoseconds // 1_000_000_000, "nsec": nanoseconds % 1_000_000_000}


def qos_dict(history: str = "keep_last", depth: int = 10, reliability: str = "reliable",
             durability: str = "volatile", deadline_ns: int = 0, lifespan_ns: int = 0,
             liveliness: str = "automatic", lease_ns: int = 0,
             avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One offered QoS profile in rosbag2's v9 form (policy names as rmw spells them)."""
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": duration_dict(deadline_ns),
        "lifespan": duration_dict(lifespan_ns),
        "liveliness": liveliness,
        "liveliness_lease_duration": duration_dict(lease_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def dump_qos_profiles(profiles: Sequence[Mapping[str, Any]]) -> str:
    """The MCAP channel's ``offered_qos_profiles`` string (a YAML list; empty list → "")."""
    if not profiles:
        return ""
    return yaml.safe_dump([dict(p) for p in profiles], default_flow_style=False,
                          sort_keys=False).strip()


def parse_qos_profiles(text: str | Sequence[Mapping[str, Any]] | None) -> list[dict[str, Any]]:
    """Inverse of `dump_qos_profiles`; accepts the already-parsed list of a v9 metadata.yaml."""
    if not text:
        return []
    if isinstance(text, str):
        loaded = yaml.safe_load(text)
        return [dict(p) for p in loaded] if isinstance(loaded, list) else []
    return [dict(p) for p in text]


@dataclass
class TopicInfo:
    """What a bag stores about one topic: the MCAP schema + channel and the metadata entry."""

    name: str
    msgtype: str
    msgdef: str = ""
    type_hash: str = ""
    qos: list[dict[str, Any]] = field(default_factory=list)
    serialization_format: str = "cdr"
    schema_encoding: str = "ros2msg"

    def channel_metadata(self) -> dict[str, str]:
        """MCAP channel user data, the keys rosbag2's MCAP plugin writes."""
        return {"offered_qos_profiles": dump_qos_profiles(self.qos),
                "topic_type_hash": self.type_hash}


@dataclass
class FileStats:
    """Per-file numbers for the ``files:`` list."""

    path: str
    start_ns: int = 0
    end_ns: int = 0
    message_count: int = 0
    topic_counts: dict[str, int] = field(default_factory=dict)


def bag_information(files: Sequence[FileStats], topics: Iterable[TopicInfo],
                    custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (also serialized into the MCAP file)."""
    counted = [f for f in files if f.message_count]
    start = min((f.start_ns for f in counted), default=0)
    end = max((f.end_ns for f in counted), default=0)
    total = sum(f.message_count for f in files)
    topic_list = list(topics)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_IDENTIFIER,
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": [dict(p) for p in t.qos],
                    "type_description_hash": t.type_hash,
                },
                "message_count": sum(f.topic_counts.get(t.name, 0) for f in files),
            }
            for t in topic_list
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.start_ns if f.message_count else 0},
                "duration": {"nanoseconds": max(0, f.end_ns - f.start_ns)},
                "message_count": f.message_count,
            }
            for f in files
        ],
        "custom_data": dict(custom_data or {}),
        "ros_distro": ROS_DISTRO,
    }


class _Dumper(yaml.SafeDumper):
    """Multi-line strings (the stored patient file) as readable literal blocks."""


def _represent_str(dumper: yaml.SafeDumper, value: str) -> yaml.Node:
    style = "|" if "\n" in value else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)


_Dumper.add_representer(str, _represent_str)


def serialize_information(info: Mapping[str, Any]) -> str:
    """YAML text of the mapping alone (the MCAP ``rosbag2`` metadata record's content)."""
    return yaml.dump(dict(info), Dumper=_Dumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True)


def write_metadata(bag_dir: str | Path, info: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically, so a kill mid-write leaves the previous version."""
    path = Path(bag_dir) / METADATA_FILE
    tmp = path.with_name(METADATA_FILE + ".tmp")
    text = yaml.dump({"rosbag2_bagfile_information": dict(info)}, Dumper=_Dumper,
                     default_flow_style=False, sort_keys=False, allow_unicode=True)
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def read_metadata(bag_dir: str | Path) -> dict[str, Any] | None:
    """The ``rosbag2_bagfile_information`` mapping of a bag directory, or None if unreadable."""
    path = Path(bag_dir) / METADATA_FILE
    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return None
    if not isinstance(document, Mapping):
        return None
    info = document.get("rosbag2_bagfile_information")
    return dict(info) if isinstance(info, Mapping) else None
