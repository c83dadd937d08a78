"""exo_console: the therapist's console, one web page over the running nodes.

    exo_console [--host 127.0.0.1] [--port 8080] [--patients DIR] [--exercises-file FILE]
                [--allow-remote --token TOKEN]

One more node on the graph: it watches /master/joint_states, /slave/joint_states,
/diagnostics and /estop, publishes /estop (true: the page's STOP, one more e-stop source) and
/console/events (every action the page took, with its time and source; recorded in the
session's bag), and calls the controller's and the driver's own parameters and services. The
nodes do not depend on it: closing or killing the console changes nothing they do (a STOP it
pressed stays latched in them, as any press). The words, the validation and the rules of the
actions are in `exo_ros.console` (the session over the graph: `exo_ros.console.graph`); the
session's bag is `exo_ros.nodes.console_recording`'s; `exo_sim --console` runs a simulated
session behind it.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from exo_ros.console.graph import EVENTS_TOPIC, GraphSession, Transition, event_record
from exo_ros.console.live import ConsoleEvent, LiveState
from exo_ros.console.patients import patients_dir
from exo_ros.console.service import ConsoleService
from exo_ros.console.web import WebServer, add_console_arguments, check_bind, make_app
from exo_ros.nodes.console_recording import BagRecording
from exo_ros.nodes.estop_input import diagnostic_status
from exo_ros.nodes.qos import ESTOP_QOS, ESTOP_VOLATILE_QOS, MASTER_QOS, STATE_QOS
from exo_ros.schema import ConfigError

EVENTS_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: The page's view of the joint states: one sample per this period, s.
SAMPLE_PERIOD = 0.04
#: How long a service or parameter call may take before the page is told, s.
CALL_TIMEOUT = 5.0


class ConsoleNode(Node):
    """The console's presence on the graph: what it watches and the two topics it sends."""

    def __init__(self, live: LiveState, **kwargs: Any) -> None:
        super().__init__("exo_console", **kwargs)
        self.live = live
        # The joint states come at the loop's rate (500 Hz); the page needs 20 Hz of them, and
        # in exo_sim --console this process runs the loop too: raw, decoded only when due.
        self._due = {"/master/joint_states": 0.0, "/slave/joint_states": 0.0}
        self.create_subscription(JointState, "/master/joint_states",
                                 self._sampled("/master/joint_states", self._on_master),
                                 MASTER_QOS, raw=True)
        self.create_subscription(JointState, "/slave/joint_states",
                                 self._sampled("/slave/joint_states", self._on_slave),
                                 STATE_QOS, raw=True)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 50)
        self.create_subscription(Bool, "/estop", self._on_estop, ESTOP_VOLATILE_QOS)
        self.estop_pub = self.create_publisher(Bool, "/estop", ESTOP_QOS)
        self.events_pub = self.create_publisher(DiagnosticArray, EVENTS_TOPIC, EVENTS_QOS)

    def _sampled(self, topic: str, handle: Callable[[JointState], None]
                 ) -> Callable[[bytes], None]:
        from rclpy.serialization import deserialize_message

        def on_raw(data: bytes) -> None:
            now = time.monotonic()
            if now >= self._due[topic]:
                self._due[topic] = now + SAMPLE_PERIOD
                handle(deserialize_message(data, JointState))

        return on_raw

    def _on_master(self, msg: JointState) -> None:
        self.live.on_master(msg.name, msg.position)

    def _on_slave(self, msg: JointState) -> None:
        self.live.on_slave(msg.name, msg.position, msg.effort)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, bytes | bytearray) else int(st.level)
            self.live.on_status(st.name, level, st.message,
                                {kv.key: kv.value for kv in st.values})

    def _on_estop(self, msg: Bool) -> None:
        self.live.on_estop(bool(msg.data))

    def press(self, pressed: bool) -> None:
        """/estop true (STOP) or false (releases the anonymous source: this press only)."""
        self.estop_pub.publish(Bool(data=pressed))

    def publish_event(self, event: ConsoleEvent) -> None:
        """One action on /console/events (the session's recorder writes it into the bag)."""
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [diagnostic_status(event_record(event))]
        self.events_pub.publish(array)

    # ----- calls on the other nodes (from the web server's worker threads) -------------------

    def call(self, service: str, srv_type: Any, request: Any = None,
             timeout: float = CALL_TIMEOUT) -> Any:
        """A service call answered within `timeout`; ConfigError with the reason otherwise.
        The console node must be spinning on another thread (it is: `nodes.run.spin_thread`).
        """
        client = self.create_client(srv_type, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise ConfigError(f"{service}: not available (is the node running?)")
            future = client.call_async(request if request is not None else srv_type.Request())
            done = threading.Event()
            future.add_done_callback(lambda _: done.set())
            if not done.wait(timeout):
                raise ConfigError(f"{service}: no answer within {timeout:g} s")
            return future.result()
        finally:
            self.destroy_client(client)

    def set_parameters(self, node: str, **values: Any) -> None:
        """Set parameters on `node`; ConfigError with the node's own reason when refused."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request()
        request.parameters = [Parameter(k, value=v).to_parameter_msg()
                              for k, v in values.items()]
        result = self.call(f"/{node}/set_parameters", SetParameters, request)
        for name, r in zip(values, result.results, strict=True):
            if not r.successful:
                raise ConfigError(f"{node} refused {name} = {values[name]!r}: {r.reason}")

    def get_parameter_value(self, node: str, name: str) -> Any:
        """One parameter of `node` (its plain Python value)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        request = GetParameters.Request(names=[name])
        result = self.call(f"/{node}/get_parameters", GetParameters, request)
        return parameter_value_to_python(result.values[0])

    def change_state(self, node: str, transition: Transition) -> bool:
        """A lifecycle transition of `node` (its ~/change_state); whether it succeeded."""
        from lifecycle_msgs.msg import Transition as TransitionMsg
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request()
        request.transition.id = {"deactivate": TransitionMsg.TRANSITION_DEACTIVATE,
                                 "activate": TransitionMsg.TRANSITION_ACTIVATE}[transition]
        return bool(self.call(f"/{node}/change_state", ChangeState, request).success)

    def trigger(self, service: str) -> str:
        """A std_srvs/Trigger call; its answer's message."""
        from std_srvs.srv import Trigger

        return str(self.call(service, Trigger).message)


class GraphRunner(GraphSession):
    """`GraphSession` (exo_ros.console.graph) over the console node and its bag."""

    def __init__(self, node: ConsoleNode) -> None:
        super().__init__(node, BagRecording(node))


def make_console(args: argparse.Namespace, make_runner: Callable[[ConsoleNode], Any],
                 exercises: Path, torque_limits: dict[str, float] | None,
                 log: Callable[[str], None]) -> tuple[ConsoleNode, Any, ConsoleService,
                                                      WebServer]:
    """The console node, its runner, the service and the web server, serving."""
    warning = check_bind(args.host, args.allow_remote, args.token)
    folder = patients_dir(args.patients)
    live = LiveState()
    node = ConsoleNode(live)
    runner = make_runner(node)
    service = ConsoleService(runner, live, folder, exercises, torque_limits, log=log)
    server = WebServer(make_app(service, args.token, loopback_only=not warning),
                       args.host, args.port)
    if warning:
        log(warning)
    log(f"exo_console: serving {server.url} (patients {folder}); Ctrl-C to close the console "
        "(the nodes carry on)")
    return node, runner, service, server


def main(argv: list[str] | None = None) -> int:
    """`exo_console` / `ros2 run exo_ros exo_console`."""
    import rclpy

    from exo_ros.calibration import load_device_file
    from exo_ros.device import config_path
    from exo_ros.nodes.run import init_rclpy, spin_thread
    from exo_ros.safety.process_exit import announce, exit_line, stop_on_signals

    p = argparse.ArgumentParser(prog="exo_console", description=__doc__.splitlines()[0])
    add_console_arguments(p)
    p.add_argument("--exercises-file", type=Path, help="exercises YAML (default: shipped)")
    p.add_argument("--exoskeleton", type=Path, help="device YAML (default: the shipped one)")
    args, ros = p.parse_known_args(argv)
    log = _printer
    try:
        device = load_device_file(args.exoskeleton or config_path("exoskeleton.yaml"))
        exercises = args.exercises_file or Path(config_path("exercises.yaml"))
        init_rclpy(["exo_console", *ros])
        with stop_on_signals() as stop:
            node, runner, service, server = make_console(
                args, GraphRunner, exercises, device.torque_limits(), log)
            halt = threading.Event()
            thread = spin_thread(node, halt)
            try:
                while not stop.is_set() and thread.is_alive():
                    time.sleep(0.2)
            finally:
                server.close()
                if service.folder is not None:  # a session still recording: close its bag
                    with contextlib.suppress(Exception):
                        runner.stop_recording()
                halt.set()
                thread.join(2.0)
                node.destroy_node()
                rclpy.try_shutdown()
        announce(exit_line("exo_console", stop, "the console closed (the nodes carry on)"))
        return stop.exit_status()
    except ConfigError as exc:
        print(f"exo_console: error: {exc}", file=sys.stderr)  # noqa: T201 - before any log
        return 2


def _printer(line: str) -> None:
    print(line, flush=True)  # noqa: T201 - the console's log is its stdout


if __name__ == "__main__":
    raise SystemExit(main())
