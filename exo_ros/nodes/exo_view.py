"""The `exo_view` node: the running session, live in Foxglove (foxglove-sdk WebSocket server).

    ros2 run exo_ros exo_view --ros-args -p patient_file:=PATIENT.yaml
    # then Foxglove: Open connection → Foxglove WebSocket → ws://127.0.0.1:8765

Every topic of the session (exo_ros.recording.schemas.SESSION_TOPICS) is one channel carrying
the ROS 2 CDR bytes as DDS delivered them (raw subscriptions: nothing is decoded on the way)
with its ``ros2msg`` schema, so Foxglove's panels decode the standard messages themselves. With
a patient, the leg is there too (exo_ros.view.leg_topics): /robot_description, the master's
translucent ghost /master/robot_description, /tf_static, and /tf from the measured joint angles
at `tf_rate_hz`; the latched ones are sent again when a client subscribes to them.

Nothing is subscribed on the ROS graph until a client subscribes to a channel (and each ROS
subscription is dropped when no client wants its channel any more; /tf needs the two joint
state topics): with no client, exo_view costs the graph nothing but its discovery.

Read-only: the server offers no capability (no client publishing, no parameters, no services),
so a client's advertise or message is refused by the SDK, and this node has no publisher.
Loopback by default; another `host` needs `allow_remote` and says so in one warning line.
The loop does not pay for it: this is a process of its own, at a lower CPU priority (`nice`:
on a busy host the view drops messages, not the loop its cycles), its subscriptions are best
effort (no acknowledgement or resend asked of the publishers), and each client's queue is
bounded (`message_backlog`, the oldest data dropped first).
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

import foxglove
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from exo_ros.nodes.params import DeclaredParameters, ParamSpec
from exo_ros.nodes.patient_device import declare_device, declare_patient
from exo_ros.recording.recorder import LATCHED_TOPICS, message_class
from exo_ros.recording.schemas import SESSION_TOPICS, definition
from exo_ros.schema import ConfigError
from exo_ros.urdf import leg_urdf
from exo_ros.view.address import DEFAULT_HOST, DEFAULT_PORT, check_address
from exo_ros.view.leg_topics import (
    DEFAULT_TF_RATE_HZ,
    LATCHED_LEG_TOPICS,
    LEG_TOPICS,
    TF,
    LegTopics,
)

#: Per-topic subscription depth: a best-effort reader drops rather than queues.
VIEW_DEPTH = 50
#: The latched leg topics go out again at least this often (s) for late-joining panels.
RESEND_PERIOD = 5.0


def view_params() -> list[ParamSpec]:
    """exo_view's parameter table (docs/parameters.md)."""
    return [
        ParamSpec("host", DEFAULT_HOST, "address the WebSocket server listens on; anything "
                  "but loopback needs allow_remote", read_only=True),
        ParamSpec("port", DEFAULT_PORT, "TCP port of the WebSocket server (0: any free port, "
                  "logged)", range=(0, 65535), read_only=True),
        ParamSpec("allow_remote", False, "allow a non-loopback host (one warning line says "
                  "so): the session is then visible beyond this machine", read_only=True),
        ParamSpec("tf_rate_hz", DEFAULT_TF_RATE_HZ, "/tf from the joint states at most this "
                  "often, per leg", range=(1.0, 500.0), read_only=True, unit="Hz"),
        ParamSpec("ghost", True, "also show the master leg's pose as a translucent ghost",
                  read_only=True),
        ParamSpec("message_backlog", 1024, "messages queued per client before the oldest is "
                  "dropped (a slow client never slows the graph)", range=(16, 100000),
                  read_only=True),
        ParamSpec("nice", 10, "CPU niceness added to this process at start: on a busy host "
                  "the control loop's processes come first, the view drops messages",
                  range=(0, 19), read_only=True),
    ]


def channel_table(with_leg: bool) -> dict[str, tuple[str, str]]:
    """Topic → (type, ``ros2msg`` schema text) of every channel the view serves."""
    topics = dict(SESSION_TOPICS)
    if with_leg:
        topics.update(LEG_TOPICS)
    return {topic: (msgtype, definition(msgtype)[0]) for topic, msgtype in topics.items()}


class _Listener:
    """The clients' subscriptions by channel topic, kept by the server's own thread; the
    node's timer reads them (`wanted`) and asks for the latched topics again (`resend`).
    """

    def __init__(self) -> None:
        self.resend = threading.Event()
        self.changed = threading.Event()
        self._lock = threading.Lock()
        self._clients: dict[str, set[int]] = {}

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self._clients.setdefault(str(channel.topic), set()).add(int(client.id))
        self.changed.set()
        if channel.topic in LATCHED_LEG_TOPICS:
            self.resend.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self._clients.get(str(channel.topic), set()).discard(int(client.id))
        self.changed.set()

    def watched(self) -> set[str]:
        """The channel topics at least one client is subscribed to."""
        with self._lock:
            return {topic for topic, clients in self._clients.items() if clients}


def ros_topics_for(watched: set[str], tf_sources: frozenset[str]) -> set[str]:
    """The session topics to subscribe on the graph for the `watched` channels (/tf is made
    from `tf_sources`, the joint states).
    """
    wanted = {t for t in watched if t in SESSION_TOPICS}
    if TF in watched:
        wanted |= tf_sources
    return wanted


class ExoViewNode(Node):
    """The session's topics (and the leg) to a foxglove-sdk WebSocket server."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("exo_view", **kwargs)
        self.params = DeclaredParameters(self, view_params())
        host, port = str(self.params["host"]), int(self.params["port"])
        warning = check_address(host, allow_remote=bool(self.params["allow_remote"]), port=port)
        self.leg = self._leg()
        self.fg = foxglove.Context()
        self.channels: dict[str, foxglove.Channel] = {}
        for topic, (msgtype, msgdef) in channel_table(self.leg is not None).items():
            schema = foxglove.Schema(name=msgtype, encoding="ros2msg",
                                     data=msgdef.encode("utf-8"))
            self.channels[topic] = foxglove.Channel(topic, schema=schema,
                                                    message_encoding="cdr", context=self.fg)
        self.listener = _Listener()
        self.server: foxglove.WebSocketServer | None = foxglove.start_server(
            name="exo_ros exo_view", host=host, port=port, capabilities=[],
            server_listener=self.listener, context=self.fg,
            message_backlog_size=int(self.params["message_backlog"]))
        self.forwarded: dict[str, int] = {topic: 0 for topic in self.channels}
        self._watched_subscriptions: dict[str, list[Any]] = {}
        self._tf_sources = (frozenset(self.leg.sources) if self.leg is not None
                            else frozenset())
        self._send_latched()
        self._last_resend = time.monotonic()
        self._timer = self.create_timer(0.1, self._on_timer)
        if int(self.params["nice"]) > 0:  # once set up: the start-up is not slowed
            os.nice(int(self.params["nice"]))
        if warning is not None:
            self.get_logger().warning(warning)
        self.get_logger().info(
            f"serving {len(self.channels)} channels on ws://{host}:{self.server.port} "
            f"(read-only{', with the leg' if self.leg is not None else ', no patient: no leg'})")

    def _leg(self) -> LegTopics | None:
        """The patient's leg, or None (and one warning) when no patient is given."""
        device = declare_device(self)
        try:
            patient = declare_patient(self, device.torque_limits())
        except ConfigError as exc:
            if not str(exc).startswith("no patient given"):
                raise
            self.get_logger().warning("no patient given (-p patient_file:=PATIENT.yaml): the "
                                      "topics are served without the leg's 3D model")
            return None
        torques = device.torque_limits()
        urdf = leg_urdf(patient, (torques["knee"], torques["ankle"]))
        return LegTopics(urdf, tf_rate_hz=float(self.params["tf_rate_hz"]),
                         ghost=bool(self.params["ghost"]))

    @staticmethod
    def _qos(topic: str) -> list[QoSProfile]:
        """Best effort for the streams; the latched e-stop topics also transient local."""
        stream = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=VIEW_DEPTH,
                            reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=DurabilityPolicy.VOLATILE)
        if topic not in LATCHED_TOPICS:
            return [stream]
        return [stream, QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                   reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL)]

    def _forward(self, topic: str) -> Any:
        channel = self.channels[topic]
        tf_channel = self.channels.get(TF)
        leg = self.leg if self.leg is not None and topic in self.leg.sources else None
        forwarded = self.forwarded
        now_ns = time.time_ns

        def on_message(data: bytes, info: dict[str, Any] | None = None) -> None:
            log_ns = (info or {}).get("received_timestamp") or now_ns()
            channel.log(bytes(data), log_time=log_ns)
            forwarded[topic] += 1
            if leg is not None and tf_channel is not None:
                tf = leg.on_joint_states(topic, log_ns, bytes(data))
                if tf is not None:
                    tf_channel.log(tf, log_time=log_ns)
                    forwarded[TF] += 1

        return on_message

    def _send_latched(self) -> None:
        if self.leg is None:
            return
        now = time.time_ns()
        for topic, data in self.leg.latched(now):
            self.channels[topic].log(data, log_time=now)
            self.forwarded[topic] += 1

    def _sync_subscriptions(self) -> None:
        """Subscribe what the clients watch, drop what nobody does."""
        self.listener.changed.clear()
        wanted = ros_topics_for(self.listener.watched(), self._tf_sources)
        for topic in sorted(set(self._watched_subscriptions) - wanted):
            for subscription in self._watched_subscriptions.pop(topic):
                self.destroy_subscription(subscription)
        for topic in sorted(wanted - set(self._watched_subscriptions)):
            cls = message_class(SESSION_TOPICS[topic])
            self._watched_subscriptions[topic] = [
                self.create_subscription(cls, topic, self._forward(topic), qos, raw=True)
                for qos in self._qos(topic)]

    def _on_timer(self) -> None:
        """10 Hz: the subscriptions the clients want; the latched topics when due."""
        if self.listener.changed.is_set():
            self._sync_subscriptions()
        now = time.monotonic()
        if self.listener.resend.is_set() or now - self._last_resend >= RESEND_PERIOD:
            self.listener.resend.clear()
            self._last_resend = now
            self._send_latched()

    def close(self) -> None:
        """Stop the server (idempotent): clients see the connection close."""
        server, self.server = self.server, None
        if server is not None:
            server.stop()

    def destroy_node(self) -> None:
        """The server first, then the node."""
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """`exo_view` / `ros2 run exo_ros exo_view`."""
    from exo_ros.nodes.run import run_node

    # Raw (serialized) subscriptions need the single-threaded executor (docs/recording.md).
    return run_node(ExoViewNode, events_executor=False, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
