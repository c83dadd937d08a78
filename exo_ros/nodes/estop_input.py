"""The e-stop input of a node: /estop (anonymous Bool) and /estop/sources (identified, stamped),
combined by the core's `EstopSources` (exo_ros.safety.estop: the OR of the sources).

Wire format of /estop/sources (diagnostic_msgs/DiagnosticArray, what `exo_estop` sends): the
header stamp is the send time on the system clock; one DiagnosticStatus per message whose name
is the source id, level ERROR = pressed (any level but OK counts as pressed) and OK = released,
and values `sequence` (an integer that increases with every message of that source) and, on
the operator's release of all, `release_all: true`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from std_msgs.msg import Bool

from exo_ros.diagnostics import DiagRecord, estop_record
from exo_ros.nodes.clock import steady_timer
from exo_ros.nodes.qos import ESTOP_QOS, ESTOP_VOLATILE_QOS
from exo_ros.safety.estop import (
    ANONYMOUS,
    EstopSources,
    Refusal,
    SourceMessage,
    source_messages,
)

#: The anonymous e-stop (std_msgs/Bool) and the identified one (diagnostic_msgs/DiagnosticArray).
ESTOP_TOPIC = "/estop"
ESTOP_SOURCES_TOPIC = "/estop/sources"


def source_message(msg: DiagnosticArray) -> list[SourceMessage]:
    """The identified messages an array carries (one per status; normally one)."""
    return source_messages(msg)


def sources_array(source: str, pressed: bool, sequence: int, stamp_s: float,
                  release_all: bool = False, text: str = "") -> DiagnosticArray:
    """One identified message as sent on /estop/sources (the inverse of `source_message`)."""
    arr = DiagnosticArray()
    arr.header.stamp.sec = int(stamp_s)
    arr.header.stamp.nanosec = int((stamp_s - int(stamp_s)) * 1e9)
    status = DiagnosticStatus(
        level=DiagnosticStatus.ERROR if pressed else DiagnosticStatus.OK, name=source,
        message=text or ("pressed" if pressed else "release all" if release_all
                         else "released"), hardware_id="exo_estop")
    status.values = [KeyValue(key="sequence", value=str(sequence))]
    if release_all:
        status.values.append(KeyValue(key="release_all", value="true"))
    arr.status = [status]
    return arr


class EstopInput:
    """/estop from any publisher and /estop/sources, with the optional heartbeat deadman.

    Each topic has two subscriptions feeding one handler: a volatile one (every reliable
    publisher is compatible with it: `ros2 topic pub /estop std_msgs/Bool "data: true"`) and a
    transient-local one (the latched value of a publisher that was there first). A Bool heard
    twice is harmless (a level of "anonymous"); an identified message heard twice has the same
    sequence number and is ignored. `on_change` runs when `engaged` changes; `on_press` (when
    given) on every press edge of any source, even while already engaged.
    """

    def __init__(self, node: Node, on_change: Callable[[bool], None],
                 heartbeat_timeout: float = 0.0, first_message_grace: float = 5.0,
                 heartbeat_source: str = "") -> None:
        self.node = node
        self.core = EstopSources(heartbeat_timeout=heartbeat_timeout,
                                 heartbeat_source=heartbeat_source,
                                 first_message_grace=first_message_grace,
                                 start=time.monotonic())
        self._on_change = on_change
        self._logged_refusals: set[tuple[str, Refusal]] = set()
        self.subscriptions = [
            node.create_subscription(Bool, ESTOP_TOPIC, self._on_bool, qos)
            for qos in (ESTOP_VOLATILE_QOS, ESTOP_QOS)] + [
            node.create_subscription(DiagnosticArray, ESTOP_SOURCES_TOPIC, self._on_sources, qos)
            for qos in (ESTOP_VOLATILE_QOS, ESTOP_QOS)]
        self._timer = (steady_timer(node, 0.05, self.check_heartbeat)
                       if heartbeat_timeout > 0.0 else None)

    @property
    def heartbeat_timeout(self) -> float:
        """The deadman's timeout, s (0 = off)."""
        return self.core.heartbeat_timeout

    @property
    def engaged(self) -> bool:
        """Any source pressed, or the heartbeat is lost."""
        return self.core.engaged

    @property
    def received(self) -> bool:
        """Any e-stop message since the node started."""
        return self.core.received

    @property
    def state_known(self) -> bool:
        """The e-stop state is known: with the deadman on, the heartbeat was heard (a Bool is
        no heartbeat); without it, any message was.
        """
        if self.core.heartbeat_timeout > 0.0:
            return self.core.heartbeat_heard or self.core.engaged
        return self.core.received or self.core.engaged

    @property
    def press_count(self) -> int:
        """Press edges since the start (every source, and heartbeat losses)."""
        return self.core.press_count

    def take_engaged(self) -> bool:
        """For a control tick: engaged, or pressed since the last call (edge consumed)."""
        return self.core.take_engaged()

    def describe(self) -> str:
        """What the e-stop input says, for logs and diagnostics."""
        return self.core.describe()

    def _changed(self, before_presses: int, changed: bool) -> None:
        if changed or self.core.press_count != before_presses:
            self._on_change(self.core.engaged or self.core.press_count != before_presses)

    def _on_bool(self, msg: Bool) -> None:
        presses = self.core.press_count
        changed = self.core.anonymous(bool(msg.data), time.monotonic())
        self._changed(presses, changed)

    def _on_sources(self, msg: DiagnosticArray) -> None:
        for message in source_message(msg):
            presses = self.core.press_count
            lost = self.core.heartbeat_lost
            verdict = self.core.identified(message, time.monotonic(), time.time())
            if verdict.refusal is not None:
                key = (message.source, verdict.refusal)
                if key not in self._logged_refusals:
                    self._logged_refusals.add(key)
                    age = time.time() - message.stamp
                    self.node.get_logger().warning(
                        f"/estop/sources: {verdict.refusal.value} message from "
                        f"{message.source or '(no name)'} (stamp age {age:.2f} s, sequence "
                        f"{message.sequence}): not a release nor a heartbeat"
                        + (" (its press is obeyed)" if message.pressed else "")
                        + "; logged once per source")
            elif lost and not self.core.heartbeat_lost:
                self.node.get_logger().warning(
                    f"e-stop heartbeat back from {message.source} "
                    f"({'pressed' if message.pressed else 'released'})")
            if message.release_all and verdict.refusal is None:
                self.node.get_logger().warning(
                    f"e-stop: release of all sources by {message.source}")
            self._changed(presses, verdict.changed)

    def check_heartbeat(self) -> None:
        """The deadman: no heartbeat within the timeout is a press (steady timer, 20 Hz)."""
        if self.core.check_heartbeat(time.monotonic()):
            self.node.get_logger().error(f"E-STOP: {self.describe()}: treated as pressed")
            self._on_change(True)

    def status(self, name: str) -> DiagnosticStatus:
        """The e-stop's status (`exo_ros.diagnostics.estop_record`)."""
        return diagnostic_status(estop_record(self.core, name, time.monotonic()))


def diagnostic_status(record: DiagRecord) -> DiagnosticStatus:
    """A typed record as diagnostic_msgs/DiagnosticStatus (the one place records meet ROS)."""
    status = DiagnosticStatus(level=bytes([record.level]), name=record.name,
                              message=record.message, hardware_id=record.hardware_id)
    status.values = [KeyValue(key=k, value=v) for k, v in record.values]
    return status


__all__ = ["ANONYMOUS", "ESTOP_SOURCES_TOPIC", "ESTOP_TOPIC", "EstopInput", "diagnostic_status",
           "source_message", "sources_array"]
