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

All the computing is in `exo_ros.master`; this file only wires parameters, clock and topics.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from sensor_msgs.msg import JointState

from exo_ros.canbus.errors import CanbusError
from exo_ros.device import Device, config_path
from exo_ros.master.trajectory import Exercise, check_limits, load_exercise
from exo_ros.master.velocity import VelocityFilterConfig
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.clock import steady_timer
from exo_ros.nodes.params import DeclaredParameters, ParamSpec
from exo_ros.nodes.patient_device import declare_device, declare_patient, frame_ranges
from exo_ros.nodes.qos import STATE_QOS
from exo_ros.nodes.run import run_node
from exo_ros.schema import ConfigError

SOURCES = ("trajectory", "can")
DEFAULT_EXERCISE = "knee_sine_20deg_0p5hz"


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
    """Publishes the master leg's knee and ankle at ``rate_hz``, with 1 Hz diagnostics."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("master_leg", **kwargs)
        self.device = declare_device(self)
        self.patient = declare_patient(self, self.device.torque_limits(),
                                       frame_ranges(self.device))
        try:
            self.params = DeclaredParameters(self, parameter_specs(self.device))
        except InvalidParameterValueException as exc:  # outside a descriptor range
            raise ConfigError(f"node master_leg: parameter {exc}") from None
        p = self.params
        self.source: str = p["source"]
        self.rate_hz: float = p["rate_hz"]
        self.offsets = (p["offset.knee"], p["offset.ankle"])
        self.exercise: Exercise | None = None
        self.exercises_file = ""
        self._reader = None
        self._bus = None
        if self.source == "trajectory":
            self._setup_trajectory()
        else:
            self._setup_can()
        self._msg = JointState()
        self._msg.name = list(JOINT_NAMES)
        self._pub = self.create_publisher(JointState, "/master/joint_states", STATE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.published = 0
        self.stale_count = 0
        self.ticks = 0
        self._tick_sum = 0.0
        self._tick_max = 0.0
        self._window = (time.monotonic(), 0, 0, 0)  # time, published, stale, ticks
        self.achieved_rate_hz = 0.0
        tick = self._tick_trajectory if self.source == "trajectory" else self._tick_can
        self._start_ns = self.get_clock().now().nanoseconds
        self._timer = steady_timer(self, 1.0 / self.rate_hz, tick)
        self._diag_timer = steady_timer(self, 1.0, self._publish_diagnostics)
        self.get_logger().info(
            f"master_leg: source {self.source} at {self.rate_hz:g} Hz, "
            + (f"exercise {self.exercise.name} (rom_scale {p['rom_scale']:g}, "
               f"start_delay {p['start_delay']:g} s)" if self.exercise is not None else
               f"bus {p['master_bus.interface']}:{p['master_bus.channel']} ids "
               f"{p['master_ids.knee']}/{p['master_ids.ankle']}"))

    # ----- set-up -----------------------------------------------------------------------------

    def _setup_trajectory(self) -> None:
        p = self.params
        path = p["exercises_file"] or str(config_path("exercises.yaml"))
        exercise = load_exercise(path, p["exercise"])
        exercise = exercise.scaled(p["rom_scale"], self.offsets)
        check_limits(exercise, self.patient.limits,
                     f"patient {self.patient.id} ({self.patient.source})")
        self.exercise = exercise
        self.exercises_file = path
        self._delay = p["start_delay"]

    def _setup_can(self) -> None:
        from exo_ros.canbus.bus import open_bus
        from exo_ros.master.can_source import (
            PassiveMasterReader,
            master_joint_maps,
            master_protocol,
        )

        p = self.params
        if p["velocity_cutoff_hz"] >= 0.5 * self.rate_hz:
            raise ConfigError(f"node master_leg: parameter velocity_cutoff_hz: "
                              f"{p['velocity_cutoff_hz']:g} Hz must be below rate_hz / 2 "
                              f"({0.5 * self.rate_hz:g} Hz)")
        ids = {j: p[f"master_ids.{j}"] for j in JOINT_NAMES}
        directions = {j: p[f"direction.{j}"] for j in JOINT_NAMES}
        try:
            maps = master_joint_maps(self.device, ids, directions)
            protocol = master_protocol(self.device, maps)
        except (ValueError, CanbusError) as exc:
            raise ConfigError(f"node master_leg: parameter master_ids: {exc}") from None
        interface, channel = p["master_bus.interface"], p["master_bus.channel"]
        same_bus = (interface, channel) == (self.device.bus.interface, self.device.bus.channel)
        shared = sorted(set(ids.values()) & {m.can_id for m in self.device.motors.values()})
        if same_bus and shared:
            # Its zero-gain frames would interleave with can_driver's commands to the slave.
            raise ConfigError(
                f"node master_leg: parameter master_ids: ids {shared} are the slave leg's "
                f"motors on its bus {interface}:{channel}: the master frame would command the "
                "slave's motors; give it its own bus (master_bus.*) or ids (master_ids.*)")
        try:
            self._bus = open_bus(interface, channel, self.device.bus.bitrate,
                                 protocol.can_filters())
        except CanbusError as exc:
            raise ConfigError(f"node master_leg: {exc}") from None
        config = VelocityFilterConfig(p["velocity_cutoff_hz"], p["stale_timeout"])
        offsets = dict(zip(JOINT_NAMES, self.offsets, strict=True))
        self._reader = PassiveMasterReader(self._bus, protocol, maps, offsets, config)
        self._reader.start(time.time())

    # ----- per tick (scalar work only) -----------------------------------------------------------

    def _publish(self, stamp: Any, position: tuple[float, float],
                 velocity: tuple[float, float]) -> None:
        msg = self._msg
        msg.header.stamp = stamp
        msg.position = position
        msg.velocity = velocity
        self._pub.publish(msg)
        self.published += 1

    def _account(self, started: float) -> None:
        """Tick duration statistics (the loop's CPU budget is 1 / rate_hz)."""
        self.ticks += 1
        took = time.perf_counter() - started
        self._tick_sum += took
        if took > self._tick_max:
            self._tick_max = took

    def _tick_trajectory(self) -> None:
        started = time.perf_counter()
        now = self.get_clock().now()
        t = (now.nanoseconds - self._start_ns) * 1e-9 - self._delay
        s = self.exercise.sample(t)
        self._publish(now.to_msg(), s.position, s.velocity)
        self._account(started)

    def _tick_can(self) -> None:
        started = time.perf_counter()
        reader = self._reader
        wall = time.time()
        reader.poll(wall)
        reading = reader.read(wall)
        if reading.valid:
            self._publish(self.get_clock().now().to_msg(), reading.position, reading.velocity)
        else:
            self.stale_count += 1
        reader.command(wall)
        self._account(started)

    # ----- diagnostics ------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        t0, published0, stale0, ticks0 = self._window
        self._window = (now, self.published, self.stale_count, self.ticks)
        dt = max(now - t0, 1e-9)
        self.achieved_rate_hz = (self.published - published0) / dt
        stale_in_window = self.stale_count - stale0
        ticks = max(self.ticks - ticks0, 1)
        tick_mean_us, tick_max_us = 1e6 * self._tick_sum / ticks, 1e6 * self._tick_max
        self._tick_sum = self._tick_max = 0.0
        values = {
            "source": self.source,
            "rate_hz": f"{self.rate_hz:g}",
            "achieved_rate_hz": f"{self.achieved_rate_hz:.1f}",
            "published": str(self.published),
            "ticks": str(self.ticks),
            "tick_mean_us": f"{tick_mean_us:.0f}",
            "tick_max_us": f"{tick_max_us:.0f}",
            "stale_count": str(self.stale_count),
            "exercise": self.exercise.name if self.exercise is not None else "n/a",
            "patient": self.patient.id,
        }
        level, message = DiagnosticStatus.OK, "publishing"
        if self.exercise is not None:
            values.update({
                "exercises_file": self.exercises_file,
                "trajectory_start_ns": str(self._start_ns),
                "start_delay_s": f"{self._delay:g}",
                "rom_scale": f"{self.params['rom_scale']:g}",
                "offset.knee": f"{self.offsets[0]:g}",
                "offset.ankle": f"{self.offsets[1]:g}",
            })
        if self._reader is not None:
            values.update(self._reader.stats())
            silent = self._reader.silent(time.time())
            if silent:
                message = "stale: " + "; ".join(silent)
                level = DiagnosticStatus.ERROR if self.published == published0 else \
                    DiagnosticStatus.WARN
            elif stale_in_window:
                level, message = DiagnosticStatus.WARN, f"{stale_in_window} stale cycles"
        if level == DiagnosticStatus.OK and self.achieved_rate_hz < 0.9 * self.rate_hz and \
                dt > 0.5 and published0 > 0:
            level, message = DiagnosticStatus.WARN, (
                f"rate {self.achieved_rate_hz:.1f} Hz below {self.rate_hz:g} Hz")
        status = DiagnosticStatus(level=level, name="master_leg", message=message,
                                  hardware_id=f"master_leg/{self.source}",
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)

    def close(self) -> None:
        """Take the master motors out of motor mode and close the bus (safe to call twice):
        on every way the node ends (`run_node`: any stop signal, an exception anywhere).
        """
        try:
            if self._reader is not None:
                self._reader.stop()
        finally:
            if self._bus is not None:
                self._bus.shutdown()
                self._bus = None


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run exo_ros master_leg``."""
    return run_node(MasterLegNode, args=args, on_exit=lambda node: node.close())


if __name__ == "__main__":
    raise SystemExit(main())
