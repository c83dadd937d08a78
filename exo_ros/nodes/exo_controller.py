"""`exo_controller`: gravity-compensated master–slave control of the slave leg.

Subscribes /master/joint_states (reference) and /slave/joint_states (measured), publishes
/slave/joint_commands (effort, N·m) at `rate_hz` and /diagnostics. The law is
τ = f·Ĝ(q) + Kp(q_m − q) + Kd(q̇_m − q̇) [+ model feedforward] (`exo_ros.control`); every
torque then passes the safety layer (`exo_ros.safety`), which no parameter can switch off.
The patient's model is built once at start-up; changing patient means restarting the node.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from exo_ros.control import ControlGains, Controller, EngageBlend, Mode, holding_feasible
from exo_ros.control.engage import MAX_ENGAGE_TIME
from exo_ros.control.law import MAX_KD, MAX_KP, sampled_damping_warnings
from exo_ros.control.model_check import GravityCheck
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.common import (
    STATE_QOS,
    DeclaredParameters,
    EstopInput,
    ParamSpec,
    declare_device,
    declare_patient,
    frame_ranges,
    heartbeat_param,
    refuse_sim_time,
    run_node,
    steady_timer,
)
from exo_ros.safety import Fault, SafetyConfig, SafetyLayer, SafetyWarning

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
MODES = {"off": Mode.OFF, "gravity": Mode.GRAVITY, "follow": Mode.FOLLOW, "hold": Mode.HOLD}


def controller_params() -> list[ParamSpec]:
    """The controller's parameter table; gains and mode may change at run time."""
    b = SafetyConfig.BOUNDS
    specs = [
        ParamSpec("rate_hz", 500.0, "control rate", (10.0, 2000.0), read_only=True),
        ParamSpec("mode", "follow", "off | gravity (transparent) | follow (master-slave) | "
                  "hold (hold the current pose)", choices=tuple(MODES), dynamic=True),
        ParamSpec("gravity_fraction", 1.0, "fraction of the model's gravity torque applied",
                  (0.0, 1.0), dynamic=True),
        ParamSpec("feedforward", False, "add the model's inertial/Coriolis torque of the "
                  "master motion", dynamic=True),
        ParamSpec("fallback_mode", "hold", "mode when master data goes stale: hold | gravity",
                  choices=("hold", "gravity"), read_only=True),
        ParamSpec("master_timeout", 0.1, "s: master data older than this → fallback mode",
                  b["master_timeout"], read_only=True),
        ParamSpec("state_timeout", 0.05, "s: slave data older than this → zero torque",
                  b["state_timeout"], read_only=True),
        ParamSpec("slew_rate", 100.0, "N·m/s torque slew-rate limit", b["slew_rate"],
                  read_only=True),
        ParamSpec("ramp_time", 1.0, "s ramp-in whenever torque is enabled", b["ramp_time"],
                  read_only=True),
        ParamSpec("engage_time", 2.0, "s over which the reference blends from the slave's pose "
                  "onto the master's when following starts or torque returns (0: step)",
                  (0.0, MAX_ENGAGE_TIME), read_only=True),
        ParamSpec("tracking_time", 0.5, "s the tracking error may exceed its bound before a "
                  "fault", b["tracking_time"], read_only=True),
        ParamSpec("diagnostics_rate_hz", 2.0, "rate of /diagnostics", (0.1, 50.0),
                  read_only=True),
        heartbeat_param(),
    ]
    defaults = ControlGains()
    for i, joint in enumerate(JOINT_NAMES):
        specs += [
            ParamSpec(f"gains.{joint}.kp", defaults.kp[i], f"{joint} stiffness, N·m/rad",
                      (0.0, MAX_KP[i]), dynamic=True),
            ParamSpec(f"gains.{joint}.kd", defaults.kd[i], f"{joint} damping, N·m·s/rad",
                      (0.0, MAX_KD[i]), dynamic=True),
            ParamSpec(f"tracking_bound.{joint}", 0.26, f"{joint} tracking error bound, rad",
                      SafetyConfig.TRACKING_BOUND, read_only=True),
        ]
    return specs


class JointSample:
    """Latest (position, velocity) of both joints from a JointState, with arrival time."""

    __slots__ = ("effort", "position", "received_at", "velocity")

    def __init__(self) -> None:
        self.position = [math.nan, math.nan]
        self.velocity = [math.nan, math.nan]
        self.effort = [math.nan, math.nan]
        self.received_at = -math.inf

    def update(self, msg: JointState, now: float) -> bool:
        """Take the joints by name; a message missing one of them does not refresh the age."""
        seen = 0
        for i, name in enumerate(msg.name):
            if name not in JOINT_NAMES or i >= len(msg.position):
                continue
            j = JOINT_NAMES.index(name)
            self.position[j] = msg.position[i]
            self.velocity[j] = msg.velocity[i] if i < len(msg.velocity) else 0.0
            self.effort[j] = msg.effort[i] if i < len(msg.effort) else math.nan
            seen |= 1 << j
        if seen == 3:
            self.received_at = now
            return True
        return False

    def age(self, now: float) -> float:
        """Seconds since the last complete sample."""
        return now - self.received_at


class ExoControllerNode(Node):
    """Master–slave controller with gravity compensation and the safety layer."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("exo_controller", **kwargs)
        refuse_sim_time(self)
        device = declare_device(self)
        motor_limits = device.torque_limits()
        self.patient = declare_patient(self, motor_limits, frame_ranges(device))
        self.params = DeclaredParameters(self, controller_params())
        p = self.params
        self.leg = self.patient.joint_space_leg()
        self.controller = Controller(self.leg, self._gains(), self.patient.limits)
        config = SafetyConfig(
            slew_rate=p["slew_rate"], ramp_time=p["ramp_time"],
            tracking_bound=tuple(p[f"tracking_bound.{j}"] for j in JOINT_NAMES),
            tracking_time=p["tracking_time"], master_timeout=p["master_timeout"],
            state_timeout=p["state_timeout"])
        self.period = 1.0 / p["rate_hz"]
        ankle = self.patient.limits["ankle"]
        self.inertia = self.leg.min_effective_inertia((ankle.min_position, ankle.max_position))
        self.safety = SafetyLayer.for_patient(
            self.patient, [motor_limits[j] for j in JOINT_NAMES], config, period=self.period)
        self.engage = EngageBlend(p["engage_time"])
        self._engage_rearm = True  # re-arm the blend next tick (mode change, torque was off)
        self.master = JointSample()
        self.slave = JointSample()
        self.estop = False
        self.requested_mode = MODES[p["mode"]]
        self.mode = Mode.OFF
        self.fallback_active = False
        self.last_output = None
        self._enable_latch = True  # False for one tick after ~/reset, so the layer re-arms
        self._ticks: list[float] = []
        self._saturation_ticks = [0, 0]
        self._feasibility = ""
        self._logged_faults = Fault.NONE
        self.gravity_check = GravityCheck()
        self._soft_ranges = [(j.soft.soft_lower, j.soft.soft_upper) for j in self.safety.joints]
        self._last_tick = math.nan
        self._logged_state_stale = False
        self.params.on_change.append(self._on_params)
        self.cmd_pub = self.create_publisher(JointState, "/slave/joint_commands", STATE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(JointState, "/master/joint_states", self._on_master, STATE_QOS)
        self.create_subscription(JointState, "/slave/joint_states", self._on_slave, STATE_QOS)
        self.estop_input = EstopInput(self, self._on_estop, p["estop.heartbeat_timeout"])
        self.create_service(Trigger, "~/reset", self._on_reset)
        steady_timer(self, self.period, self._tick)
        steady_timer(self, 1.0 / p["diagnostics_rate_hz"], self._publish_diag)
        self.get_logger().info(
            f"patient {self.patient.id} ({self.patient.mass_kg:g} kg, "
            f"{self.patient.height_m:g} m), mode {p['mode']}, {p['rate_hz']:g} Hz, torque "
            f"limits knee {self.safety.torque_limits[0]:g} / ankle "
            f"{self.safety.torque_limits[1]:g} N·m")
        self._warn_about_gains()

    def _gains(self) -> ControlGains:
        p = self.params
        return ControlGains(
            kp=tuple(p[f"gains.{j}.kp"] for j in JOINT_NAMES),
            kd=tuple(p[f"gains.{j}.kd"] for j in JOINT_NAMES),
            feedforward=p["feedforward"], gravity_fraction=p["gravity_fraction"])

    def _warn_about_gains(self) -> None:
        for warning in sampled_damping_warnings(self.controller.gains.kd, self.inertia,
                                                self.period):
            self.get_logger().warning(warning)

    def _on_params(self, changed: dict[str, Any]) -> None:
        self.controller.set_gains(self._gains())
        if any(name.endswith(".kd") for name in changed):
            self._warn_about_gains()
        if "mode" in changed:
            self.requested_mode = MODES[changed["mode"]]
            self.get_logger().info(f"mode → {changed['mode']}")

    def _on_master(self, msg: JointState) -> None:
        self.master.update(msg, time.monotonic())

    def _on_slave(self, msg: JointState) -> None:
        self.slave.update(msg, time.monotonic())

    def _on_estop(self, engaged: bool) -> None:
        if engaged:
            self.get_logger().error(f"E-STOP ({self.estop_input.describe()}): zero torque, "
                                    "latched until ~/reset")
        self.estop = engaged

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        if self.estop:
            response.success, response.message = False, "release /estop first"
            return response
        faults = self.safety.faults
        self.safety.reset()
        self._enable_latch = False
        response.success = True
        response.message = (f"cleared {faults.name}" if faults else "nothing latched") + \
            "; torque ramps in again"
        self.get_logger().warning(response.message)
        return response

    def _effective_mode(self, now: float) -> Mode:
        """The requested mode, or the fallback while master data is stale (FOLLOW only)."""
        stale = self.master.age(now) > self.params["master_timeout"]
        want = self.requested_mode
        if want == Mode.FOLLOW and stale:
            want = Mode.HOLD if self.params["fallback_mode"] == "hold" else Mode.GRAVITY
            if not self.fallback_active:
                self.get_logger().warning(f"master data stale: fallback to {want.name.lower()}")
            self.fallback_active = True
        elif self.fallback_active and not stale:
            self.fallback_active = False
            self.get_logger().info("master data fresh again: following")
        return want

    def _tick(self) -> None:
        now = time.monotonic()
        self._ticks.append(now)
        if len(self._ticks) > 5000:
            del self._ticks[:2500]
        q = (self.slave.position[0], self.slave.position[1])
        qd = (self.slave.velocity[0], self.slave.velocity[1])
        mode = self._effective_mode(now)
        finite_q = all(math.isfinite(v) for v in q)
        if mode != self.mode:
            if mode == Mode.HOLD and not finite_q:
                mode = Mode.OFF  # nothing measured to hold yet
            self.controller.set_mode(mode, q if mode == Mode.HOLD else None)
            self.mode = mode
            self._engage_rearm = True
        q_ref: tuple[float, float] | None = None
        qd_ref = (0.0, 0.0)
        if mode == Mode.FOLLOW:
            q_ref = (self.master.position[0], self.master.position[1])
            qd_ref = (self.master.velocity[0], self.master.velocity[1])
            if self._engage_rearm:
                self.engage.rearm(now, q, q_ref)
            q_ref, qd_ref = self.engage.apply(now, q_ref, qd_ref)
        elif mode == Mode.HOLD:
            q_ref = self.controller.hold_pose
        tau = self.controller.compute(q, qd, q_ref or q, qd_ref) if finite_q else (0.0, 0.0)
        enable = mode != Mode.OFF and self._enable_latch
        self._enable_latch = True
        out = self.safety.step(
            now, tau, q, qd, q_ref, enable=enable, estop=self.estop,
            master_age=self.master.age(now) if mode == Mode.FOLLOW else 0.0,
            state_age=self.slave.age(now))
        self.last_output = out
        self._log_transitions(out, q, q_ref)
        self._check_gravity_model(now, out, q, qd)
        # No torque this tick (fault, e-stop, stale slave data, re-arm): when it returns, the
        # reference starts again from wherever the leg is then, and blends only once the
        # torque has ramped in.
        self._engage_rearm = out.ramp == 0.0
        if 0.0 < out.ramp < 1.0:
            self.engage.postpone(now)
        for j in range(2):
            if out.limited[j] & out.limited[j].SATURATED:
                self._saturation_ticks[j] += 1
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(JOINT_NAMES)
        msg.effort = [out.torque[0], out.torque[1]]
        self.cmd_pub.publish(msg)

    def _check_gravity_model(self, now: float, out: Any, q: tuple[float, float],
                             qd: tuple[float, float]) -> None:
        """Feed the model check while it can hold: full torque on, fresh slave data and both
        joints inside their soft limits (a stop or the soft law would carry part of the leg).
        """
        dt, self._last_tick = now - self._last_tick, now
        fresh = self.slave.age(now) <= self.params["state_timeout"]
        inside = all(lo < v < hi for v, (lo, hi) in zip(q, self._soft_ranges, strict=True))
        if not (out.torque_on and out.ramp >= 1.0 and fresh and inside and dt == dt):
            self.gravity_check.interrupt()
            return
        self.gravity_check.update(dt, qd, self.slave.effort, self.leg.gravity_torque(*q))

    def _log_transitions(self, out: Any, q: tuple[float, float],
                         q_ref: tuple[float, float] | None) -> None:
        """A fault latching and slave data going stale are logged once, with the pose, so the
        session log tells what /diagnostics showed.
        """
        if out.faults != self._logged_faults:
            if out.faults:
                ref = "none" if q_ref is None else _degrees(q_ref)
                self.get_logger().error(
                    f"FAULT {out.faults.name}: zero torque, latched until ~/reset (measured "
                    f"{_degrees(q)}, reference {ref})")
            self._logged_faults = out.faults
        # Stale before the first sample is start-up, not news.
        stale = bool(out.warnings & SafetyWarning.STATE_TIMEOUT) and \
            self.slave.received_at > -math.inf
        if stale != self._logged_state_stale:
            if stale:
                self.get_logger().error(
                    f"slave data stale ({min(self.slave.age(time.monotonic()), 1e9) * 1e3:.0f}"
                    " ms): zero torque until it is fresh")
            else:
                self.get_logger().info("slave data fresh again: torque ramps in")
            self._logged_state_stale = stale

    def _publish_diag(self) -> None:
        now = time.monotonic()
        out = self.last_output
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        ticks = [t for t in self._ticks if now - t <= 1.0]
        periods = [b - a for a, b in itertools.pairwise(ticks)]
        status = DiagnosticStatus(name="exo_controller: control", hardware_id="exo_controller")
        level, message = OK, f"mode {self.mode.name.lower()}"
        if out is not None:
            if out.faults:
                level, message = ERROR, f"FAULT {out.faults.name}: zero torque; ~/reset to clear"
            elif out.warnings & SafetyWarning.STATE_TIMEOUT:
                level, message = ERROR, "slave data stale: zero torque"
            elif out.warnings & SafetyWarning.MASTER_TIMEOUT or self.fallback_active:
                level, message = WARN, f"master data stale: {self.mode.name.lower()}"
            elif self.estop:
                level, message = ERROR, "e-stop"
        status.level, status.message = level, message
        values = {
            "mode": self.mode.name.lower(), "requested_mode": self.requested_mode.name.lower(),
            "faults": out.faults.name if out and out.faults else "none",
            "warnings": out.warnings.name if out and out.warnings else "none",
            "ramp": f"{out.ramp:.2f}" if out else "0",
            "engage": f"{self.engage.progress(now):.2f}" if self.mode == Mode.FOLLOW else "n/a",
            "rate_hz": f"{len(ticks):.0f}",
            "max_period_ms": f"{max(periods) * 1e3:.2f}" if periods else "n/a",
            "master_age_ms": f"{min(self.master.age(now), 1e9) * 1e3:.1f}",
            "slave_age_ms": f"{min(self.slave.age(now), 1e9) * 1e3:.1f}",
            "estop": str(self.estop),
        }
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        arr.status.append(status)
        arr.status.append(self._saturation_status(out))
        arr.status.append(self._model_status())
        arr.status.append(self.estop_input.status("exo_controller: e-stop"))
        self.diag_pub.publish(arr)

    def _saturation_status(self, out: Any) -> DiagnosticStatus:
        """Saturation is reported, not hidden: where the model says a pose cannot be held."""
        status = DiagnosticStatus(name="exo_controller: torque", hardware_id="exo_controller")
        ref = self.master.position if self.mode == Mode.FOLLOW else self.slave.position
        lines = []
        level = OK
        if all(math.isfinite(v) for v in ref):
            checks = holding_feasible(self.leg, ref, self.patient.limits,
                                      self.safety.torque_limits)
            for check in checks:
                if not check.ok:
                    level = WARN
                lines.append(check.message())
        saturated = [JOINT_NAMES[j] for j in range(2)
                     if out is not None and out.limited[j] & out.limited[j].SATURATED]
        if saturated:
            level = WARN
            lines.insert(0, "saturated: " + ", ".join(saturated))
        status.level = level
        status.message = "; ".join(lines) if lines else "no reference"
        status.values = [
            KeyValue(key=f"{j}_torque", value=f"{out.torque[i]:.3f}" if out else "0")
            for i, j in enumerate(JOINT_NAMES)
        ] + [
            KeyValue(key=f"{j}_saturated_ticks", value=str(self._saturation_ticks[i]))
            for i, j in enumerate(JOINT_NAMES)
        ] + [
            KeyValue(key=f"{j}_limit", value=f"{self.safety.torque_limits[i]:.2f}")
            for i, j in enumerate(JOINT_NAMES)
        ]
        return status

    def _model_status(self) -> DiagnosticStatus:
        """The gravity model against the motors' torque at rest (field lesson: a wrong mass or
        a missing exoskeleton part makes gravity compensation drift).
        """
        status = DiagnosticStatus(name="exo_controller: model", hardware_id="exo_controller")
        verdict = self.gravity_check.verdict()
        if verdict is None:
            status.level = OK
            status.message = "no rest long enough yet to compare the gravity model"
            return status
        status.level = OK if verdict.ok else WARN
        status.message = verdict.message()
        status.values = [
            KeyValue(key=f"{j}_{what}", value=f"{values[i]:.3f}")
            for i, j in enumerate(JOINT_NAMES)
            for what, values in (("gravity_model", verdict.model),
                                 ("gravity_measured", verdict.measured),
                                 ("gravity_mismatch", verdict.mismatch))
        ] + [KeyValue(key="still_s", value=f"{verdict.still_s:.1f}")]
        return status

    def fault_names(self) -> str:
        """Latched faults as text (for tests and the session runner)."""
        return self.safety.faults.name if self.safety.faults else "none"


def _degrees(pose: tuple[float, float]) -> str:
    return ", ".join(f"{name} {math.degrees(v):.1f}°" for name, v in zip(JOINT_NAMES, pose,
                                                                          strict=True))


def main(args: list[str] | None = None) -> int:
    """`ros2 run exo_ros exo_controller`."""
    return run_node(ExoControllerNode, args=args)


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["ExoControllerNode", "Fault", "main"]
