"""Message definitions for MCAP schemas: the ``ros2msg`` text rosbag2 writes, from rosbags.

rosbag2's MCAP plugin stores each type's .msg text with its dependencies appended (separated by
``=====`` lines and ``MSG: pkg/Type`` headers); Foxglove and ``ros2 bag play`` decode messages
from it. rosbags' typestore generates exactly that text and the RIHS01 type hash. Types that the
Jazzy typestore lacks are loaded from ``share/<pkg>/msg/<Type>.msg`` of the installed package.
"""

from __future__ import annotations

import functools
import re
import sys
from pathlib import Path

from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

#: The types of a therapy session's topics (the defaults of `exo_record`).
SESSION_TOPICS: dict[str, str] = {
    "/master/joint_states": "sensor_msgs/msg/JointState",
    "/slave/joint_states": "sensor_msgs/msg/JointState",
    "/slave/joint_commands": "sensor_msgs/msg/JointState",
    "/sim/joint_states": "sensor_msgs/msg/JointState",
    "/slave/patient_effort": "sensor_msgs/msg/JointState",
    "/sim/patient_effort": "sensor_msgs/msg/JointState",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/estop": "std_msgs/msg/Bool",
    "/estop/sources": "diagnostic_msgs/msg/DiagnosticArray",
}


@functools.lru_cache(maxsize=1)
def typestore() -> Typestore:
    """A ROS 2 Jazzy typestore (extended in place with any type loaded from disk)."""
    return get_typestore(Stores.ROS2_JAZZY)


def _share_dirs() -> list[Path]:
    dirs = []
    try:
        from ament_index_python.packages import get_search_paths

        dirs += [Path(p) / "share" for p in get_search_paths()]
    except Exception:  # ament_index is optional here
        pass
    dirs.append(Path(sys.prefix) / "share")
    return dirs


def _load_from_share(msgtype: str) -> bool:
    pkg, _, name = msgtype.split("/")
    for share in _share_dirs():
        path = share / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            typestore().register(get_types_from_msg(path.read_text(encoding="utf-8"), msgtype))
            return True
    return False


def definition(msgtype: str) -> tuple[str, str]:
    """(``ros2msg`` text with dependencies, RIHS01 hash); ("", "") for an unknown type."""
    store = typestore()
    for _ in range(64):  # each round loads one missing dependency
        try:
            text, _ = store.generate_msgdef(msgtype, ros_version=2)
            return text, store.hash_rihs01(msgtype)
        except (KeyError, TypesysError) as exc:
            match = re.search(r"[A-Za-z0-9_]+/msg/[A-Za-z0-9_]+", str(exc))
            missing = match.group(0) if match else msgtype
            try:
                loaded = _load_from_share(missing)
            except (OSError, TypesysError):
                loaded = False
            if not loaded:
                return "", ""
    return "", ""
