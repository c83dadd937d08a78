"""The `exo_record` node: raw (serialized CDR) subscriptions feeding a `BackgroundWriter`.

Subscribing with ``raw=True`` hands the callback the CDR bytes DDS received, which is exactly
what a rosbag2 bag stores: no deserialization, no re-serialization. The callback only stamps the
message and puts it on the writer's queue; all file I/O happens in the writer thread.

QoS is adapted to the publishers as rosbag2 does: reliable only if every publisher is reliable,
transient-local only if every publisher is (so /estop's latched value is recorded). Topics of
a session are subscribed at start-up (nothing is missed while discovery runs); a subscription
that turns out incompatible with a later publisher is re-created. Each topic is registered in the
bag at its first message, with the offered QoS profiles of the publishers seen then.

Given the patient's leg (`exo_ros.recording.leg_bag.BagLeg`), the bag also carries the leg for
a 3D view: /robot_description, /master/robot_description and /tf_static (transient local) at
the start, and /tf from the joint states as they arrive, written like any message.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass, field
from typing import Any

from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from exo_ros.recording.bag import BackgroundWriter
from exo_ros.recording.leg_bag import BagLeg
from exo_ros.recording.metadata import TopicInfo, qos_dict
from exo_ros.recording.schemas import SESSION_TOPICS, definition

#: Deep enough for 2 s of a 500 Hz topic should the executor stall.
RECORD_DEPTH = 1000
#: Topics whose publishers are transient-local by design (ESTOP_QOS).
LATCHED_TOPICS = ("/estop", "/estop/sources")


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """An rclpy QoS profile in rosbag2's metadata form."""
    def name(policy: Any) -> str:
        return getattr(policy, "name", str(policy)).lower()

    return qos_dict(
        history=name(profile.history), depth=profile.depth,
        reliability=name(profile.reliability), durability=name(profile.durability),
        deadline_ns=profile.deadline.nanoseconds, lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=name(profile.liveliness),
        lease_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def message_class(msgtype: str) -> Any:
    """The Python class of ``pkg/msg/Type``."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


@dataclass
class _Topic:
    name: str
    msgtype: str | None
    subscription: Any = None
    reliability: ReliabilityPolicy = ReliabilityPolicy.RELIABLE
    durability: DurabilityPolicy = DurabilityPolicy.VOLATILE
    registered: bool = False
    received: int = 0
    notes: list[str] = field(default_factory=list)


def adapted_qos(topic: str, publishers: list[Any]) -> tuple[ReliabilityPolicy, DurabilityPolicy]:
    """rosbag2's rule: the strongest policies every publisher offers."""
    if not publishers:
        latched = topic in LATCHED_TOPICS
        return (ReliabilityPolicy.RELIABLE,
                DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
    reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
    latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                  for p in publishers)
    return (ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    """Records `topics` (name → type, None = discover) through `writer`."""

    def __init__(self, topics: dict[str, str | None], writer: BackgroundWriter,
                 duration: float | None = None, leg: BagLeg | None = None,
                 **kwargs: Any) -> None:
        super().__init__("exo_record", **kwargs)
        self.writer = writer
        self.failed = False
        self._leg = leg
        self._topics = {name: _Topic(name, msgtype or SESSION_TOPICS.get(name))
                        for name, msgtype in topics.items() if leg is None
                        or name not in leg.topics}
        if leg is not None:
            leg.start(time.time_ns())
        self._poll_graph()
        self._graph_timer = self.create_timer(0.5, self._poll_graph)
        if duration is not None:
            self._stop_timer = self.create_timer(duration, self._on_duration)
        waiting = [t.name for t in self._topics.values() if t.subscription is None]
        self.get_logger().info(
            f"recording {len(self._topics)} topics into {writer.writer.bag_dir}"
            + (f" (waiting for publishers on {', '.join(waiting)})" if waiting else "")
            + (f" for {duration:g} s" if duration is not None else "; Ctrl-C to stop"))

    # ----- subscriptions --------------------------------------------------------------------

    def _poll_graph(self) -> None:
        if self.writer.error is not None and not self.failed:
            self.failed = True
            self.get_logger().fatal(f"writing the bag failed: {self.writer.error}; stopping")
            self.context.try_shutdown()
            return
        known: dict[str, list[str]] | None = None
        for topic in self._topics.values():
            if topic.msgtype is None:
                if known is None:
                    known = dict(self.get_topic_names_and_types())
                types = known.get(topic.name)
                if not types:
                    continue
                topic.msgtype = types[0]
            publishers = self.get_publishers_info_by_topic(topic.name)
            if topic.subscription is None:
                self._subscribe(topic, *adapted_qos(topic.name, publishers))
                continue
            best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                              for p in publishers)
            volatile = any(p.qos_profile.durability == DurabilityPolicy.VOLATILE
                           for p in publishers)
            if (topic.reliability == ReliabilityPolicy.RELIABLE and best_effort) or (
                    topic.durability == DurabilityPolicy.TRANSIENT_LOCAL and volatile):
                self.get_logger().info(f"{topic.name}: a publisher's QoS is incompatible, "
                                       "re-subscribing with adapted QoS")
                self.destroy_subscription(topic.subscription)
                topic.subscription = None
                self._subscribe(topic, *adapted_qos(topic.name, publishers))

    def _subscribe(self, topic: _Topic, reliability: ReliabilityPolicy,
                   durability: DurabilityPolicy) -> None:
        assert topic.msgtype is not None
        try:
            cls = message_class(topic.msgtype)
        except (ImportError, AttributeError, ValueError):
            if "no class" not in topic.notes:
                topic.notes.append("no class")
                self.get_logger().error(f"{topic.name}: message type {topic.msgtype} is not "
                                        "installed; not recorded")
            return
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
                         reliability=reliability, durability=durability)
        topic.reliability, topic.durability = reliability, durability
        topic.subscription = self.create_subscription(cls, topic.name, self._callback(topic),
                                                      qos, raw=True)

    def _callback(self, topic: _Topic) -> Any:
        write = self.writer.write
        name = topic.name
        now_ns = time.time_ns
        leg = self._leg if self._leg is not None and name in self._leg.sources else None

        def on_message(data: bytes, info: dict[str, Any]) -> None:
            log_ns = info.get("received_timestamp") or now_ns()
            if not topic.registered:
                self._register(topic)
            topic.received += 1
            write(name, log_ns, data, info.get("source_timestamp") or log_ns,
                  info.get("publication_sequence_number") or 0)
            if leg is not None:
                leg.on_message(name, log_ns, data)  # rate-limited: mostly nothing

        return on_message

    def _register(self, topic: _Topic) -> None:
        """Put the topic in the bag, with the publishers' offered QoS (once, first message)."""
        assert topic.msgtype is not None
        try:
            publishers = self.get_publishers_info_by_topic(topic.name)
        except Exception:  # after shutdown the graph is gone; QoS unknown
            publishers = []
        msgdef, type_hash = definition(topic.msgtype)
        if publishers:
            type_hash = str(publishers[0].topic_type_hash) or type_hash
        if not msgdef:
            self.get_logger().warning(f"{topic.name}: no message definition for "
                                      f"{topic.msgtype}; Foxglove will not decode it")
        self.writer.add_topic(TopicInfo(
            name=topic.name, msgtype=topic.msgtype, msgdef=msgdef, type_hash=type_hash,
            qos=[qos_to_dict(p.qos_profile) for p in publishers]))
        topic.registered = True

    # ----- stopping -------------------------------------------------------------------------

    def _on_duration(self) -> None:
        self.get_logger().info("duration reached, stopping")
        self.context.try_shutdown()

    def finish(self) -> dict[str, int]:
        """Stop receiving (before the bag is closed); returns messages received per topic."""
        for topic in self._topics.values():
            if topic.subscription is not None:
                self.destroy_subscription(topic.subscription)
                topic.subscription = None
            if not topic.registered and topic.msgtype is not None and topic.received == 0:
                # Listed in the bag with 0 messages, so a report can tell "silent" from
                # "not recorded".
                self._register(topic)
        received = {t.name: t.received for t in self._topics.values()}
        return {**received, **(self._leg.written if self._leg is not None else {})}
