"""master_leg: the master side of the master-slave exoskeleton, publishing /master/joint_states.

Two sources, chosen by ``source``:

* ``trajectory``: a therapy exercise from ``exercises_file`` (passive-motion therapy, simulation).
  The exercise is scaled (``rom_scale``, ``offset.*``) and sampled against the patient's joint
  limits at start-up; a violation stops the node with one line. Deterministic: the sample
  published with stamp ``s`` is ``exercise.sample(s - start - start_delay)`` (``start`` is in the
  diagnostics as ``trajectory_start_ns``), holding the start pose for ``start_delay``.
* ``can``: the master leg's own exoskeleton frame, its motors in passive MIT mode (zero gains,
  zero torque) read over CAN (`exo_ros.master.can_source`). A joint whose motor has not
  answered within ``stale_timeout`` is stale: nothing is published until both are fresh again
  (the count is in the diagnostics). On exit (SIGINT, SIGTERM, SIGHUP, SIGQUIT, an exception)
  the motors leave motor mode; Ctrl-Z is refused. Killed with SIGKILL, they keep their last
  command, which is the zero-gain one: they stay torque-free.

All the computing is in `exo_ros.master` (`exo_ros.master.runtime.MasterRuntime`); this file
only wires parameters, clock and topics.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from sensor_msgs.msg import JointState

from exo_ros.device import Device
from exo_ros.master.runtime import DEFAULT_EXERCISE, SOURCES, MasterConfig, MasterRuntime
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.clock import steady_timer
from exo_ros.nodes.estop_input import diagnostic_status
from exo_ros.nodes.params import DeclaredParameters, ParamSpec
from exo_ros.nodes.patient_device import declare_device, declare_patient, frame_ranges
from exo_ros.nodes.qos import STATE_QOS
from exo_ros.nodes.run import run_node
from exo_ros.schema import ConfigError

__all__ = ["DEFAULT_EXERCISE", "SOURCES", "MasterLegNode", "main", "parameter_specs"]


def _direction_check(name: str) -> Callable[[int], str]:
    return lambda value: "" if value in (1, -1) else f"{name}: must be 1 or -1, got {value}"


def parameter_specs(device: Device) -> list[ParamSpec]:
    """The node's parameter table; CAN defaults come from the device (same bus and ids)."""
    specs = [
        ParamSpec("source", "trajectory", "where master joint states come from: trajectory "
                  "(a therapy exercise) or can (the master frame's passive motors)",
                  choices=SOURCES, read_only=True),
        ParamSpec("rate_hz", 500.0, "publish (and CAN cycle) rate, Hz", (1.0, 2000.0),
                  read_only=True),
        ParamSpec("exercise", DEFAULT_EXERCISE, "exercise name in exercises_file "
                  "(source: trajectory)", read_only=True),
        ParamSpec("exercises_file", "", "exercises YAML; empty: the shipped "
                  "config/exercises.yaml", read_only=True),
        ParamSpec("rom_scale", 1.0, "range-of-motion fraction: scales each joint's excursion "
                  "about its centre (source: trajectory)", (0.0, 1.0), read_only=True),
        ParamSpec("start_delay", 1.0, "hold the exercise's start pose this long before "
                  "moving, s (source: trajectory)", (0.0, 600.0), read_only=True),
        ParamSpec("stale_timeout", 0.05, "a joint sample older than this is stale and not "
                  "published, s (source: can)", (0.001, 1.0), read_only=True),
        ParamSpec("velocity_cutoff_hz", 20.0, "cut-off of the velocity estimator's low-pass "
                  "differentiator, Hz; below rate_hz / 2 (source: can)", (0.1, 1000.0),
                  read_only=True),
        ParamSpec("master_bus.interface", device.bus.interface, "python-can interface of the "
                  "master frame's bus (default: the device's)", read_only=True),
        ParamSpec("master_bus.channel", device.bus.channel, "CAN channel of the master frame "
                  "(default: the device's)", read_only=True),
    ]
    for joint in JOINT_NAMES:
        specs += [
            ParamSpec(f"offset.{joint}", 0.0, f"added to the published {joint} position, rad "
                      "(trajectory: shifts the exercise; can: joint angle at motor zero)",
                      (-math.pi, math.pi), read_only=True),
            ParamSpec(f"direction.{joint}", 1, f"sign of the master {joint} motor, 1 or -1 "
                      "(source: can)", (-1, 1), read_only=True,
                      check=_direction_check(f"direction.{joint}")),
            ParamSpec(f"master_ids.{joint}", device.motors[joint].can_id,
                      f"CAN id of the master frame's {joint} motor (default: the device's)",
                      (1, 127), read_only=True),
        ]
    return specs


class MasterLegNode(Node):
    """Publishes the master leg's knee and ankle at ``rate_hz``, with 1 Hz diagnostics: the
    wiring of a `MasterRuntime`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("master_leg", **kwargs)
        self.device = declare_device(self)
        self.patient = declare_patient(self, self.device.torque_limits(),
                                       frame_ranges(self.device))
        try:
            self.params = DeclaredParameters(self, parameter_specs(self.device))
        except InvalidParameterValueException as exc:  # outside a descriptor range
            raise ConfigError(f"node master_leg: parameter {exc}") from None
        config = MasterConfig.from_values(self.params.values)
        self.runtime = MasterRuntime(config, self.device, self.patient, now=time.monotonic(),
                                     wall=time.time())
        self._msg = JointState()
        self._msg.name = list(JOINT_NAMES)
        self._pub = self.create_publisher(JointState, "/master/joint_states", STATE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        tick = self._tick_trajectory if config.source == "trajectory" else self._tick_can
        self._start_ns = self.get_clock().now().nanoseconds
        self.runtime.start(self._start_ns)
        self._timer = steady_timer(self, 1.0 / config.rate_hz, tick)
        self._diag_timer = steady_timer(self, 1.0, self._publish_diagnostics)
        self.get_logger().info(self.runtime.start_line())

    @property
    def ticks(self) -> int:
        """Ticks run so far."""
        return self.runtime.ticks

    def _publish(self, stamp: Any, position: tuple[float, float],
                 velocity: tuple[float, float]) -> None:
        msg = self._msg
        msg.header.stamp = stamp
        msg.position = position
        msg.velocity = velocity
        self._pub.publish(msg)

    def _tick_trajectory(self) -> None:
        started = time.perf_counter()
        now = self.get_clock().now()
        self._publish(now.to_msg(), *self.runtime.trajectory_sample(now.nanoseconds))
        self.runtime.account(time.perf_counter() - started)

    def _tick_can(self) -> None:
        started = time.perf_counter()
        runtime = self.runtime
        wall = time.time()
        reading = runtime.can_read(wall)
        if reading is not None:
            self._publish(self.get_clock().now().to_msg(), reading.position, reading.velocity)
        runtime.can_command(wall)
        runtime.account(time.perf_counter() - started)

    def _publish_diagnostics(self) -> None:
        record = self.runtime.record(time.monotonic(), time.time())
        array = DiagnosticArray(status=[diagnostic_status(record)])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)

    def close(self) -> None:
        """Take the master motors out of motor mode and close the bus (safe to call twice):
        on every way the node ends (`run_node`: any stop signal, an exception anywhere).
        """
        self.runtime.close()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run exo_ros master_leg``."""
    return run_node(MasterLegNode, args=args, on_exit=lambda node: node.close())


if __name__ == "__main__":
    raise SystemExit(main())
