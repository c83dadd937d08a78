"""Bring-up self-test of the motors, before a patient is in the device (`exo_can selftest`).

Each check provokes one classic first-day fault and names the fix: a motor that does not answer
in the configured protocol, a slow reply, a lost zero (a reading outside the frame's range, or a
jump by whole motor revolutions since the last clean shutdown), a temperature offset or an error
byte, a wrong V_MAX (velocity field scaled by the wrong range), a flipped ``direction``, and a
motor that keeps its last command when the host falls silent.

Only the :class:`~exo_ros.canbus.protocol.MotorProtocol` interface is used (enable, command,
disable frames and ``parse_feedback``), so the test speaks whatever protocol the device file
selects; no ROS, python-can only through the bus object handed in. Every motor is left with a
zero command and out of motor mode, whatever happens.

How the host-silence check observes the firmware (MIT motors only speak when spoken to): command
a small torque with kp = kd = 0 until the replies report it, then send nothing for
``host_timeout_s``, then send one zero-torque command (kp = kd = t_ff = 0). Its reply carries
the torque the motor was producing when that frame arrived, before the zero takes effect: about
zero if the firmware zeroed the command during the silence, the held torque if it kept it. The
probe is a zero command, so the motor is left without torque either way.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from exo_ros.canbus.ak_mit import ZERO_COMMAND, MitCommand
from exo_ros.canbus.frame_classifier import error_name
from exo_ros.canbus.homing import check_homing, joint_revolution
from exo_ros.canbus.joint_map import JointMotorMap, joint_to_motor_command, motor_to_joint_state
from exo_ros.canbus.protocol import Feedback, Frame, MotorProtocol, to_message

if TYPE_CHECKING:
    import can

__all__ = [
    "CHECKS",
    "CONFIGURE_CHECKS",
    "MOVE_INSTRUCTIONS",
    "CheckResult",
    "Mover",
    "SelftestOptions",
    "Verdict",
    "format_table",
    "motion_ratio",
    "run_selftest",
]


class Verdict(str, enum.Enum):
    """Outcome of one check; SKIP means not verified (say why in ``measured``)."""

    PASS = "PASS"
    FAIL = "FAIL"
    SKIP = "SKIP"


#: Check names, in the order they run per motor.
CHECKS = ("answers", "reply latency", "position in range", "pose since shutdown", "temperature",
          "error byte", "velocity scaling", "sign", "host-silence timeout")

#: The checks the driver runs at every configure (exo_ros.nodes.can_driver): those that need no
#: operator and command no torque, so they are safe with the patient in the device (the pose
#: since shutdown is the driver's own check, with the same `check_homing`).
CONFIGURE_CHECKS = ("answers", "reply latency", "position in range", "temperature",
                    "error byte")

#: What the operator is asked to do per joint: the anatomical positive direction.
MOVE_INSTRUCTIONS = {
    "knee": "flex (bend) the knee",
    "ankle": "dorsiflex the ankle (toes up)",
}


@dataclasses.dataclass(frozen=True, slots=True)
class CheckResult:
    """One row of the table; ``value`` is the number behind ``measured`` (None if none)."""

    joint: str
    motor_id: int
    check: str
    verdict: Verdict
    measured: str
    action: str = ""
    value: float | None = None

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (the verdict as its string)."""
        out = dataclasses.asdict(self)
        out["verdict"] = self.verdict.value
        return out


@dataclasses.dataclass(frozen=True, slots=True)
class SelftestOptions:
    """Thresholds and timing (s, ms, °C, rad, N·m at the joint)."""

    reply_timeout_s: float = 0.1
    latency_samples: int = 10
    max_latency_ms: float = 5.0
    temperature_min_c: float = 5.0
    temperature_max_c: float = 50.0
    #: velocity ratio (derivative of position / reported velocity) accepted
    velocity_ratio_min: float = 0.8
    velocity_ratio_max: float = 1.25
    #: how long the operator's motion is recorded, and how often the motor is polled
    move_s: float = 5.0
    command_period_s: float = 0.01
    #: the operator must move the joint at least this far (rad) and this fast (rad/s)
    min_motion_rad: float = math.radians(10.0)
    min_speed_rad_s: float = 0.2
    #: host-silence check: torque held (joint N·m, kp = kd = 0) and the longest silence allowed
    hold_torque_nm: float = 0.5
    hold_s: float = 0.1
    host_timeout_s: float = 0.1
    #: tolerance of the jump-since-shutdown check (rad at the joint)
    homing_tolerance_rad: float = math.radians(5.0)

    def __post_init__(self) -> None:
        for name in ("reply_timeout_s", "max_latency_ms", "move_s", "command_period_s",
                     "min_motion_rad", "min_speed_rad_s", "hold_torque_nm", "hold_s",
                     "host_timeout_s", "homing_tolerance_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"selftest option {name} must be > 0, got {value}")
        if not self.temperature_min_c < self.temperature_max_c:
            raise ValueError("temperature window must be increasing")
        if not 0 < self.velocity_ratio_min < 1 < self.velocity_ratio_max:
            raise ValueError("velocity ratio window must contain 1")
        if self.latency_samples < 1:
            raise ValueError("latency_samples must be >= 1")


#: ``mover(joint, instruction)`` is called before a joint's motion is recorded: the CLI prompts
#: the operator and waits for Enter; tests start a scripted motion. None skips the motion checks.
Mover = Callable[[str, str], None]


@dataclasses.dataclass(slots=True)
class _Sample:
    received_at: float  # receive timestamp of the reply (kernel/bus time), s
    feedback: Feedback


def motion_ratio(times: Sequence[float], positions: Sequence[float],
                 velocities: Sequence[float]) -> tuple[float, float] | None:
    """Least-squares ratio r of ``d(position)/dt ≈ r · velocity`` and the peak derivative.

    The derivative is the central difference over each sample's neighbours; the reported
    velocity is the regressor (quantised but not differentiated), so timing noise in the
    derivative does not bias r. None when fewer than 3 samples or no velocity at all.

    Example:
        >>> ts = [i * 0.01 for i in range(50)]
        >>> ratio, _ = motion_ratio(ts, [math.sin(t) for t in ts], [0.5 * math.cos(t) for t in ts])
        >>> round(ratio, 3)
        2.0
    """
    num = den = peak = 0.0
    for i in range(1, len(times) - 1):
        dt = times[i + 1] - times[i - 1]
        if dt <= 0:
            continue
        derivative = (positions[i + 1] - positions[i - 1]) / dt
        v = velocities[i]
        num += derivative * v
        den += v * v
        peak = max(peak, abs(derivative))
    if den <= 0.0:
        return None
    return num / den, peak


class _Session:
    """Frames and replies for one motor; every wait is bounded by the options' timeout."""

    def __init__(self, bus: can.BusABC, protocol: MotorProtocol, motor_id: int,
                 options: SelftestOptions, clock: Callable[[], float]) -> None:
        self.bus = bus
        self.protocol = protocol
        self.motor_id = motor_id
        self.options = options
        self.clock = clock
        self.undecoded = 0  # frames that arrived but this protocol does not read as ours

    def send(self, frames: Iterable[Frame]) -> None:
        for frame in frames:
            self.bus.send(to_message(frame))

    def drain(self) -> None:
        while self.bus.recv(timeout=0) is not None:
            pass

    def wait(self, timeout: float | None = None) -> _Sample | None:
        """The next reply of this motor, or None after ``timeout`` (s)."""
        deadline = self.clock() + (self.options.reply_timeout_s if timeout is None else timeout)
        while (remaining := deadline - self.clock()) > 0:
            msg = self.bus.recv(timeout=remaining)
            if msg is None:
                return None
            fb = self.protocol.parse_feedback(msg.arbitration_id, bytes(msg.data),
                                              msg.is_extended_id)
            if fb is not None and fb.motor_id == self.motor_id:
                return _Sample(msg.timestamp, fb)
            if fb is None and not msg.is_error_frame:
                self.undecoded += 1
        return None

    def exchange(self, cmd: MitCommand) -> tuple[_Sample | None, float]:
        """Send one command; its reply and the round trip (s, host clock)."""
        self.drain()
        sent = self.clock()
        self.send((self.protocol.command_frame(self.motor_id, cmd).frame,))
        got = self.wait()
        return got, self.clock() - sent

    def release(self) -> None:
        """Zero command then exit motor mode (the frames the driver's disable sends)."""
        self.send((self.protocol.command_frame(self.motor_id, ZERO_COMMAND).frame,))
        self.send(self.protocol.disable_frames(self.motor_id))


def _deg(rad: float) -> str:
    return f"{math.degrees(rad):+.1f}°"


class _MotorTest:
    """The checks of one joint's motor, in order; appends rows to ``results``."""

    def __init__(self, joint: str, motor: JointMotorMap, session: _Session,
                 options: SelftestOptions, mover: Mover | None, stored_pose: float | None,
                 sleep: Callable[[float], None], checks: frozenset[str] = frozenset(CHECKS)
                 ) -> None:
        self.joint = joint
        self.motor = motor
        self.session = session
        self.options = options
        self.mover = mover
        self.stored_pose = stored_pose
        self.sleep = sleep
        self.checks = checks
        self.results: list[CheckResult] = []

    def add(self, check: str, verdict: Verdict, measured: str, action: str = "",
            value: float | None = None) -> None:
        self.results.append(CheckResult(self.joint, self.motor.can_id, check, verdict, measured,
                                        action, value))

    def skip_rest(self, reason: str) -> None:
        done = {r.check for r in self.results}
        for check in CHECKS:
            if check not in done:
                self.add(check, Verdict.SKIP, reason)

    def joint_position(self, fb: Feedback) -> float:
        return motor_to_joint_state(self.motor, fb)[0]

    def run(self) -> list[CheckResult]:
        try:
            first = self.answers()
            if first is None:
                self.skip_rest("no reply")
                return self.results
            if not self.latency():
                self.skip_rest("no reply to every command")
                return self.results
            self.position(first.feedback)
            self.homing(first.feedback)
            self.temperature_and_error(first.feedback)
            if {"velocity scaling", "sign"} & self.checks:
                self.motion()
            if "host-silence timeout" in self.checks:
                self.host_silence()
        finally:
            self.session.release()
        return [r for r in self.results if r.check in self.checks]

    # ----- checks -----------------------------------------------------------------------------

    def answers(self) -> _Sample | None:
        session = self.session
        session.drain()
        enable = session.protocol.enable_frames(self.motor.can_id)
        session.send(enable)
        got = session.wait() if any(f.expects_reply for f in enable) else None
        answered_enable = got is not None
        reply, _ = session.exchange(ZERO_COMMAND)
        got = reply or got
        if got is None:
            extra = (f"; {session.undecoded} frame(s) arrived that protocol "
                     f"{session.protocol.name!r} does not read as this motor's (another "
                     "firmware profile or CAN id?)"
                     if session.undecoded else "")
            self.add("answers", Verdict.FAIL,
                     f"no reply within {session.options.reply_timeout_s * 1e3:g} ms to enable or a "
                     f"zero-torque command{extra}",
                     f"check power, CAN wiring and 120 Ω termination, the id (exo_can scan), "
                     f"and that the device file's protocol ({session.protocol.name}) matches the "
                     "motor's firmware")
            return None
        how = "enable and zero-torque command" if answered_enable and reply else (
            "zero-torque command" if reply else "enable only")
        self.add("answers", Verdict.PASS if reply else Verdict.FAIL,
                 f"replies in protocol {session.protocol.name} to {how}",
                 "" if reply else "the motor answers enable but not commands: check the "
                 "firmware mode (MIT) and profile")
        return got if reply else None

    def latency(self) -> bool:
        rtts: list[float] = []
        for _ in range(self.options.latency_samples):
            got, rtt = self.session.exchange(ZERO_COMMAND)
            if got is None:
                self.add("reply latency", Verdict.FAIL,
                         f"{len(rtts)} of {self.options.latency_samples} zero-torque commands "
                         "answered",
                         "lost replies: check bus load, termination and error counters "
                         "(ip -s link show)")
                return False
            rtts.append(rtt)
        rtts.sort()
        median_ms = rtts[len(rtts) // 2] * 1e3
        ok = median_ms <= self.options.max_latency_ms
        self.add("reply latency", Verdict.PASS if ok else Verdict.FAIL,
                 f"median {median_ms:.2f} ms, max {rtts[-1] * 1e3:.2f} ms over {len(rtts)}",
                 "" if ok else f"slower than {self.options.max_latency_ms:g} ms: check the "
                 "bitrate, bus load and the host's CAN adapter", median_ms)
        return True

    def position(self, fb: Feedback) -> None:
        lo, hi = self.motor.position_range
        q = self.joint_position(fb)
        if not (math.isfinite(lo) or math.isfinite(hi)):
            self.add("position in range", Verdict.SKIP, f"reads {_deg(q)}; no range configured",
                     f"set motors.{self.joint}.position_min/max (the frame's mechanical range)",
                     q)
            return
        if lo <= q <= hi:
            self.add("position in range", Verdict.PASS,
                     f"{_deg(q)} in {math.degrees(lo):.0f}°..{math.degrees(hi):.0f}°", "", q)
            return
        rev = joint_revolution(self.motor.spec.gear_ratio, self.motor.joint_gear)
        hint = ""
        for k in (1, -1, 2, -2, 3, -3):
            if lo <= q - k * rev <= hi:
                hint = (f" ({k:+d} × {math.degrees(rev):.0f}° from inside the range: "
                        f"{abs(k)} motor revolution(s) through the "
                        f"{self.motor.spec.gear_ratio:g}:1 gear)")
                break
        self.add("position in range", Verdict.FAIL,
                 f"{_deg(q)} outside {math.degrees(lo):.0f}°..{math.degrees(hi):.0f}°{hint}",
                 f"lost zero: check the joint, put it at its reference pose and re-home "
                 f"(exo_can zero --id {self.motor.can_id})", q)

    def homing(self, fb: Feedback) -> None:
        q = self.joint_position(fb)
        if self.stored_pose is None:
            self.add("pose since shutdown", Verdict.SKIP, "no last-clean-shutdown pose on file")
            return
        gear = self.motor.spec.gear_ratio * self.motor.joint_gear
        problem = check_homing(self.stored_pose, q, gear, joint=self.joint,
                               tolerance=self.options.homing_tolerance_rad)
        if problem is None:
            self.add("pose since shutdown", Verdict.PASS,
                     f"{_deg(q)}, {_deg(q - self.stored_pose)} from the shutdown pose", "", q)
        else:
            self.add("pose since shutdown", Verdict.FAIL, problem.message,
                     problem.recovery(self.motor.can_id), problem.jump)

    def temperature_and_error(self, fb: Feedback) -> None:
        t = fb.temperature_c
        if t is None:
            verdict = Verdict.SKIP if not self.motor.temperature_reported else Verdict.FAIL
            self.add("temperature", verdict, "not reported (6-byte replies)",
                     "" if verdict is Verdict.SKIP else "the driver refuses it: use firmware "
                     f"with 8-byte replies or set motors.{self.joint}.temperature: none")
        else:
            lo, hi = self.options.temperature_min_c, self.options.temperature_max_c
            ok = lo <= t <= hi
            self.add("temperature", Verdict.PASS if ok else Verdict.FAIL,
                     f"{t:g} °C (room {lo:g}..{hi:g} °C)",
                     "" if ok else f"a firmware temperature offset (set motors.{self.joint}."
                     "temperature_offset_c to what it adds, e.g. 40), or a hot motor: let it "
                     "cool", t)
        code = fb.error_code
        if code is None:
            self.add("error byte", Verdict.SKIP, "not reported (6-byte replies)")
            return
        name = error_name(code, self.motor.spec.firmware)
        ok = code == 0
        self.add("error byte", Verdict.PASS if ok else Verdict.FAIL, f"{code} ({name})",
                 "" if ok else "clear the cause (supply voltage, wiring, encoder), power-cycle "
                 "the motor and repeat", float(code))

    def motion(self) -> None:
        if self.mover is None:
            for check in ("velocity scaling", "sign"):
                self.add(check, Verdict.SKIP, "needs the operator to move the joint "
                         "(run without --no-input)")
            return
        instruction = MOVE_INSTRUCTIONS.get(self.joint,
                                            f"move the {self.joint} in its positive direction")
        self.mover(self.joint, f"{instruction} by at least "
                   f"{math.degrees(self.options.min_motion_rad):.0f}° and back, within "
                   f"{self.options.move_s:g} s")
        samples: list[_Sample] = []
        deadline = self.session.clock() + self.options.move_s
        while self.session.clock() < deadline:
            got, rtt = self.session.exchange(ZERO_COMMAND)
            if got is not None:
                samples.append(got)
            self.sleep(max(0.0, self.options.command_period_s - rtt))
        times = [x.received_at for x in samples]
        q = [self.joint_position(x.feedback) for x in samples]
        v = [motor_to_joint_state(self.motor, x.feedback)[1] for x in samples]
        excursion = max((qi - q[0] for qi in q), key=abs, default=0.0)
        fit = motion_ratio(times, q, v)
        moved = abs(excursion) >= self.options.min_motion_rad
        fast = fit is not None and fit[1] >= self.options.min_speed_rad_s
        if fit is None or not (moved and fast):  # (fast is False without a fit)
            what = (f"moved {abs(math.degrees(excursion)):.1f}° (peak "
                    f"{0.0 if fit is None else fit[1]:.2f} rad/s) in {len(samples)} replies")
            again = (f"repeat and {instruction} by at least "
                     f"{math.degrees(self.options.min_motion_rad):.0f}° at a steady pace")
            self.add("velocity scaling", Verdict.FAIL, what, again)
            self.add("sign", Verdict.FAIL, what, again)
            return
        ratio = fit[0]
        ok = self.options.velocity_ratio_min <= ratio <= self.options.velocity_ratio_max
        self.add("velocity scaling", Verdict.PASS if ok else Verdict.FAIL,
                 f"d(position)/dt = {ratio:.3f} × reported velocity",
                 "" if ok else "check V_MAX / firmware ranges: the motor scales its velocity "
                 f"field with other limits than the host's {self.motor.spec.model} "
                 f"(±{self.motor.spec.v_max:g} rad/s); every velocity and kd is off by this ratio",
                 ratio)
        if excursion > 0:
            self.add("sign", Verdict.PASS, f"{instruction}: reading rose by {_deg(excursion)}",
                     "", excursion)
        else:
            self.add("sign", Verdict.FAIL,
                     f"{instruction}: reading fell by {_deg(excursion)}",
                     f"set motors.{self.joint}.direction to {-self.motor.direction} in the device "
                     "file (the motor is mounted the other way round)", excursion)

    def host_silence(self) -> None:
        options, motor = self.options, self.motor
        hold = joint_to_motor_command(motor, 0.0, 0.0,
                                      min(options.hold_torque_nm, motor.torque_limit))
        hold = MitCommand(0.0, 0.0, 0.0, 0.0, hold.t_ff)  # kp = kd = 0: a pure small torque
        held_nm = math.nan
        deadline = self.session.clock() + options.hold_s
        while True:
            got, _ = self.session.exchange(hold)
            if got is not None:  # the largest torque reported toward the command
                tau = motor_to_joint_state(motor, got.feedback)[2]
                if not tau * hold.t_ff * motor.direction <= held_nm * hold.t_ff * motor.direction:
                    held_nm = tau
            if self.session.clock() >= deadline:
                break
            self.sleep(options.command_period_s)
        target = min(options.hold_torque_nm, motor.torque_limit)
        if not (abs(held_nm) >= 0.5 * target and held_nm * target > 0):
            self.add("host-silence timeout", Verdict.FAIL,
                     f"commanded {target:g} N·motor, reported {held_nm:+.3f} N·m: not checkable",
                     "the motor does not report the commanded torque: check T_MAX / firmware "
                     "ranges and torque_scale")
            return
        self.session.drain()
        self.sleep(options.host_timeout_s)  # silence: nothing is sent to this motor
        got, _ = self.session.exchange(ZERO_COMMAND)  # the probe; also leaves the motor torque-free
        if got is None:
            self.add("host-silence timeout", Verdict.FAIL, "no reply after the silence",
                     "the motor stopped answering: check power and wiring")
            return
        after = motor_to_joint_state(motor, got.feedback)[2]
        lsb = motor.spec.t_lsb * motor.joint_gear * motor.torque_scale
        silence_ms = options.host_timeout_s * 1e3
        if abs(after) <= max(0.25 * abs(held_nm), 2 * lsb):
            self.add("host-silence timeout", Verdict.PASS,
                     f"{held_nm:+.2f} N·m held, {after:+.3f} N·m after {silence_ms:g} ms of "
                     "host silence", "", after)
        else:
            self.add("host-silence timeout", Verdict.FAIL,
                     f"the motor keeps its last command when the host is silent: {after:+.2f} "
                     f"N·m after {silence_ms:g} ms (commanded {held_nm:+.2f} N·motor)",
                     "set the firmware's CAN timeout in the motor's serial menu ('CAN Timeout "
                     f"(cycles)', 0 = none) to at most {silence_ms:g} ms; until then a crashed "
                     "host leaves its last torque on and only the hardware e-stop removes it",
                     after)


def run_selftest(
    bus: can.BusABC,
    motors: Mapping[str, JointMotorMap],
    protocol: MotorProtocol,
    options: SelftestOptions | None = None,
    *,
    mover: Mover | None = None,
    stored_pose: Mapping[str, float] | None = None,
    joints: Iterable[str] | None = None,
    checks: Iterable[str] | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> list[CheckResult]:
    """Run every check (or only `checks`, names from `CHECKS`) on each joint's motor in turn;
    returns the table's rows.

    ``stored_pose`` is the last clean shutdown's joint pose (rad), see
    :mod:`exo_ros.canbus.homing`. The motors must not be driven by anyone else (the CLI checks
    the bus is quiet first); each is left with a zero command and out of motor mode.
    """
    options = options or SelftestOptions()
    wanted = frozenset(CHECKS if checks is None else checks)
    unknown = sorted(wanted - set(CHECKS))
    if unknown:
        raise ValueError(f"unknown self-test check(s) {unknown}; known: {', '.join(CHECKS)}")
    results: list[CheckResult] = []
    for joint in (motors if joints is None else joints):
        motor = motors[joint]
        session = _Session(bus, protocol, motor.can_id, options, clock)
        stored = None if stored_pose is None else stored_pose.get(joint)
        results.extend(_MotorTest(joint, motor, session, options, mover, stored, sleep,
                                  wanted).run())
    return results


def format_table(results: Sequence[CheckResult]) -> str:
    """The plain-text table: joint, id, check, verdict, measured value, what to do."""
    header = ("joint", "id", "check", "verdict", "measured", "what to do")
    rows = [(r.joint, str(r.motor_id), r.check, r.verdict.value, r.measured, r.action)
            for r in results]
    widths = [max(len(h), *(len(row[i]) for row in rows)) if rows else len(h)
              for i, h in enumerate(header[:4])]
    lines = []
    for row in (header, *rows):
        head = "  ".join(cell.ljust(w) for cell, w in zip(row[:4], widths, strict=False))
        tail = row[4] + (f"  -> {row[5]}" if row[5] else "")
        lines.append(f"{head}  {tail}" if row is not header else f"{head}  measured -> what to do")
    return "\n".join(lines)
