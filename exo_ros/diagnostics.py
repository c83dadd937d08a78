"""Typed diagnostic records without ROS: what a runtime reports, turned into
diagnostic_msgs/DiagnosticStatus by its node in one function
(`exo_ros.nodes.estop_input.diagnostic_status`). Keys are enums defined once, beside the
record that carries them (`EstopKey` here, the driver's in `exo_ros.canbus.supervisor`), so a
reader (recording/, the controller, tests) imports the key instead of repeating its string.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import Any

from exo_ros.safety.estop import EstopSources

#: The e-stop's topics (the e-stop record's hardware id).
ESTOP_TOPICS = "/estop, /estop/sources"


class Level(IntEnum):
    """A record's level: diagnostic_msgs/DiagnosticStatus's byte values."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


class EstopKey(StrEnum):
    """The fixed keys of an e-stop record (then `source.<name>`, `refused.<why>`, `presses`)."""

    ENGAGED = "engaged"
    HEARTBEAT_TIMEOUT_S = "heartbeat_timeout_s"
    HEARTBEAT_SOURCE = "heartbeat_source"
    HEARTBEAT_LOST = "heartbeat_lost"


@dataclass(frozen=True, slots=True)
class DiagRecord:
    """One diagnostic status without ROS: level, name, message, hardware id, key/values."""

    level: Level
    name: str
    message: str
    hardware_id: str = ""
    values: tuple[tuple[str, str], ...] = ()

    def value(self, key: str) -> str:
        """The value of `key` (KeyError when absent)."""
        for k, v in self.values:
            if k == key:
                return v
        raise KeyError(key)

    def value_map(self) -> dict[str, str]:
        """The values by key (tests, readers)."""
        return dict(self.values)


def values_of(pairs: Mapping[str, Any]) -> tuple[tuple[str, str], ...]:
    """A record's values from a mapping: keys and values as strings, in order."""
    return tuple((str(k), str(v)) for k, v in pairs.items())


def estop_record(sources: EstopSources, name: str, now: float) -> DiagRecord:
    """The e-stop's record: ERROR while engaged, WARN before the first heartbeat with the
    deadman on, else OK (no e-stop publisher in a simulated session is not news). The values
    list every source with its state and age, and the refused message counts.
    """
    level = (Level.ERROR if sources.engaged else
             Level.WARN if not sources.heartbeat_heard and sources.heartbeat_timeout > 0
             else Level.OK)
    values = {EstopKey.ENGAGED: sources.engaged,
              EstopKey.HEARTBEAT_TIMEOUT_S: f"{sources.heartbeat_timeout:g}",
              EstopKey.HEARTBEAT_SOURCE: sources.heartbeat_source or "(any identified)",
              EstopKey.HEARTBEAT_LOST: sources.heartbeat_lost,
              **sources.rows(now)}
    return DiagRecord(level, name, sources.describe(), ESTOP_TOPICS, values_of(values))


__all__ = ["ESTOP_TOPICS", "DiagRecord", "EstopKey", "Level", "estop_record", "values_of"]
