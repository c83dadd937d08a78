"""Host side of the motor bus: one object that owns the bus, the motors' states and the faults.

The `can_driver` node is a thin lifecycle shell around `MotorDriver`; everything that decides
what reaches a motor is here, testable on a python-can `virtual` bus against the emulator.
Rules (each has a test that provokes it):

* only fresh, finite commands for known joints reach a motor; a command older than
  `command_timeout` becomes zero torque (WARN), enabling never feeds the watchdog, a command
  whose stamp is older than `command_timeout` (a replayed bag) is refused and counted, and after
  any gap torque ramps in again from zero;
* a motor silent for `reply_timeout` while enabled, a motor error code (under-voltage
  included), an over-temperature or a bus send error latch a fault with an immediate zero
  torque on every motor (stop category 0: the motors' feedback is not trusted), and exit motor
  mode where the fault says so; an exit lost to a send error is resent on the next cycles;
* an e-stop is a controlled stop (category 1): up to `stop_time` of pure motor-side damping
  (kp = 0, t_ff = 0) that only removes energy, then zero torque and exit motor mode; a
  category-0 fault during it cuts it at once. Every fault stays latched: recovery only through
  `disable()` + `enable()` or `reset()` (a failed reset stays in FAULT);
* torque is ramped in from zero after every enable and derated between the soft and hard
  temperature limits, and to `temperature_lost_derate` (WARN, latched until the next enable)
  once a motor that reported its temperature replies without it; the motor's own
  over-temperature flag is a latched OVER_TEMPERATURE fault; the joint limit is min(device
  torque_limit, patient max_effort), and it bounds the torque a motor-side impedance will
  produce too (predicted from the latest state and the p_des the motor will receive after
  the codec's clamp), and at or beyond a joint's hard range (the patient's, else the frame's;
  measured by the driver itself) torque pushing it further out is cut and counted;
* a V3 motor's reported speed is checked against d(position)/dt whenever the joint moves far
  and fast enough (`exo_ros.canbus.speed_check`): a mismatch (the disputed unit,
  `motors.<joint>.v3_speed_unit`) latches V3_SPEED_UNIT; until a window verified it, the
  e-stop's damping bound and its end at rest take the larger of the reported and the
  position-derived speed;
* foreign or malformed frames are ignored and counted;
* CiA 402 drives (`exo_ros.canbus.cia402`) are configured over SDO at `check_motors`
  (`exo_ros.canbus.cia402_link`), brought to OPERATION ENABLED by `enable` from their
  statusword, one step per round (RPDOs, then SYNC), and taken out of it (shutdown) on every
  fault (after a send error, on the next cycles: a drive keeps its last torque until told);
  a drive's FAULT, a statusword leaving OPERATION ENABLED, an EMCY, a lost or restarted
  heartbeat latch like a motor error. A drive in FAULT is reset (controlword bit 7)
  only by `reset`, never by `enable`.

The driver answers for what it can see. A killed process (SIGKILL) cannot send anything: AK
firmware keeps its last command, so the last torque persists until power is cut. That is why
the hardware e-stop cuts motor power; see the README's safety section.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import errno
import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from exo_ros.canbus.ak_mit import (
    OVER_TEMPERATURE_CODES,
    ZERO_COMMAND,
    PositionUnwrapper,
    float_to_uint,
    motor_fault,
    uint_to_float,
)
from exo_ros.canbus.ak_v3 import OVER_TEMPERATURE_CODES as V3_OVER_TEMPERATURE_CODES
from exo_ros.canbus.ak_v3 import speed_lsb
from exo_ros.canbus.cia402 import Cia402Protocol, State
from exo_ros.canbus.errors import CanbusError, Severity
from exo_ros.canbus.joint_map import (
    JointMotorMap,
    joint_to_motor_command,
    joint_to_motor_damping,
    motor_to_joint_state,
)
from exo_ros.canbus.poll import drain
from exo_ros.canbus.protocol import Feedback, Frame, MotorProtocol, get_protocol, to_message
from exo_ros.canbus.specs import V3_SPEED_UNITS
from exo_ros.canbus.speed_check import SpeedCheckConfig, SpeedUnitCheck
from exo_ros.safety.controlled_stop import (
    MAX_STOP_TIME,
    ControlledStop,
    StopConfig,
    StopPhase,
    bounded_damping,
)

if TYPE_CHECKING:
    import can

#: Bits of an 8-byte standard data frame including typical stuffing (reference: 111..135).
FRAME_BITS = 125

#: E-stop damping per joint, N·m·s/rad at the joint (clipped to what the motor can encode).
DEFAULT_STOP_DAMPING = {"knee": 8.0, "ankle": 1.0}
#: Cycles an exit-motor-mode lost to a send error is resent before the driver gives up.
EXIT_RETRIES = 50
#: Largest torque fraction a motor keeps once it stops reporting its temperature.
TEMPERATURE_LOST_DERATE_MAX = 0.9
#: Shortest torque ramp after an enable or a command gap (s): 0 would step the torque on.
MIN_RAMP_TIME = 0.05


class DriverState(enum.Enum):
    """Where the driver is; the lifecycle node mirrors it."""

    CLOSED = "closed"
    CONNECTED = "connected"  # bus open, motors answered, motor mode off
    ENABLED = "enabled"  # motor mode on, commands flow
    STOPPING = "stopping"  # e-stop: controlled stop (motor-side damping), then FAULT
    FAULT = "fault"  # latched: zero torque until reset or re-enable


class DriverFault(enum.Enum):
    """Latched faults; each names what the operator has to check."""

    REPLY_TIMEOUT = "motor stopped replying"
    MOTOR_ERROR = "motor reported a fatal error"
    OVER_TEMPERATURE = "motor over its hard temperature limit"
    ESTOP = "emergency stop"
    BUS_ERROR = "CAN send failed"
    COMMAND_SOURCE = "commands from more than one source"
    V3_SPEED_UNIT = "V3 reply speed does not match the derivative of its position"
    DRIVE_STATE = "CiA 402 drive in FAULT or out of OPERATION ENABLED"
    DRIVE_EMCY = "CiA 402 drive sent an emergency message (EMCY)"
    DRIVE_LOST = "CiA 402 drive heartbeat lost, or the drive restarted"


class NoReplyError(CanbusError):
    """A motor did not answer at start-up; the message says what to check."""


class ImplausiblePositionError(NoReplyError):
    """A motor answered with a joint position outside the frame's mechanical range."""


@dataclass
class JointCommand:
    """The latest accepted command for one joint (joint units) and when it arrived."""

    effort: float = 0.0
    position: float | None = None
    velocity: float | None = None
    received_at: float = -math.inf


@dataclass
class MotorStatus:
    """What the driver knows about one motor, for states and diagnostics."""

    joint: str
    can_id: int
    position: float = math.nan  # joint units, unwrapped
    velocity: float = math.nan
    effort: float = math.nan
    #: The latest reported temperature; after a reply without one, the last known value.
    temperature_c: float | None = None
    #: The motor reported its temperature and then replied without it (6-byte replies):
    #: latched until the next enable, torque derated to `temperature_lost_derate` (WARN).
    temperature_lost: bool = False
    temperature_lost_replies: int = 0  # replies without temperature/error byte since enable
    error_code: int | None = None
    severity: Severity = Severity.OK
    last_reply: float = -math.inf
    #: When the oldest command still without a reply was sent (None: all answered). MIT-mode
    #: motors only answer commands, so silence is measured from a command, not from the last
    #: reply: a stall of the host's own loop is then not mistaken for a lost motor.
    unanswered_since: float | None = None
    sent: int = 0
    received: int = 0
    missed: int = 0  # cycles that ended without a reply from this motor
    clamped: int = 0
    #: Commands whose torque pushing the joint further past its hard range was cut, and
    #: whether the latest one was (the joint measured at or beyond it).
    range_cuts: int = 0
    range_cut_active: bool = False
    derate: float = 1.0
    #: Joint torque the last command will produce, predicted from the state it was sent on.
    commanded_torque: float = 0.0
    #: Tries left to resend an exit-motor-mode that a send error lost (0: none owed).
    exit_owed: int = 0
    #: V3 only: windows in which the reported speed matched d(position)/dt since enable, and
    #: what a mismatch measured (latched as V3_SPEED_UNIT); None for legacy motors.
    speed_verified: int | None = None
    speed_mismatch: str = ""
    _replied_this_cycle: bool = False

    def reply_age(self, now: float) -> float:
        """Seconds since the last reply (inf if never)."""
        return now - self.last_reply

    def silent_for(self, now: float) -> float:
        """Seconds a command has been waiting for its reply (0 when every command was answered)."""
        return 0.0 if self.unanswered_since is None else now - self.unanswered_since


@dataclass
class DriverCounters:
    """Bus-level counters."""

    foreign_frames: int = 0
    echoed_frames: int = 0
    rejected_commands: int = 0
    unknown_joints: int = 0
    nonfinite_commands: int = 0
    send_errors: int = 0
    command_timeouts: int = 0
    stale_commands: int = 0  # refused: stamp older than command_timeout, or no stamp
    exit_retries_exhausted: int = 0
    frames_window: list[tuple[float, int]] = field(default_factory=list)


@dataclass(frozen=True)
class DriverConfig:
    """Timing and thermal limits (s, °C); validated so a typo cannot disable a watchdog."""

    reply_timeout: float = 0.02
    command_timeout: float = 0.05
    ramp_time: float = 0.5
    temperature_soft_c: float = 60.0
    temperature_hard_c: float = 80.0
    startup_timeout: float = 0.5
    #: Start-up plausibility window: a motor that has been standing is at room temperature.
    temperature_startup_min_c: float = 5.0
    temperature_startup_max_c: float = 50.0
    #: Longest e-stop controlled stop (s) before zero torque and exit motor mode.
    stop_time: float = 3.0
    #: Damping torque always allowed during a stop (N·m), even for a leg at rest when stopped.
    stop_torque_floor: float = 2.0
    #: Torque fraction left to a motor that stopped reporting its temperature mid-session
    #: (its over-temperature fault and derating would otherwise be blind); 0 = zero torque.
    temperature_lost_derate: float = 0.5
    #: With a gravity model: the stop's gravity support fades from full to zero over this long
    #: (s), then pure damping until rest; 0 = no support (pure damping from the start).
    stop_support_time: float = 2.0

    def __post_init__(self) -> None:
        for name in ("reply_timeout", "command_timeout", "startup_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 2.0):
                raise ValueError(f"{name}={value} must be in (0, 2] s")
        if not (math.isfinite(self.ramp_time) and MIN_RAMP_TIME <= self.ramp_time <= 10.0):
            raise ValueError(f"ramp_time={self.ramp_time} must be in [{MIN_RAMP_TIME:g}, 10] s: "
                             "0 would step the torque on at every enable")
        for name, (lo, hi) in (("temperature_soft_c", (20.0, 120.0)),
                               ("temperature_hard_c", (25.0, 130.0))):
            value = getattr(self, name)
            if not (math.isfinite(value) and lo <= value <= hi):  # inf would disable the fault
                raise ValueError(f"{name}={value} must be in [{lo:g}, {hi:g}] °C")
        if not self.temperature_soft_c < self.temperature_hard_c:
            raise ValueError("temperature_soft_c must be below temperature_hard_c")
        lo, hi = self.temperature_startup_min_c, self.temperature_startup_max_c
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi <= self.temperature_hard_c):
            raise ValueError(f"start-up temperature window {lo}..{hi} °C must be increasing and "
                             "end at or below temperature_hard_c")
        lost = self.temperature_lost_derate
        if not (math.isfinite(lost) and 0.0 <= lost <= TEMPERATURE_LOST_DERATE_MAX):
            raise ValueError(f"temperature_lost_derate={lost} must be in "
                             f"[0, {TEMPERATURE_LOST_DERATE_MAX:g}]: a motor whose temperature "
                             "is no longer read must not keep its full torque")
        if not (math.isfinite(self.stop_time) and 0.0 < self.stop_time <= MAX_STOP_TIME):
            raise ValueError(f"stop_time={self.stop_time} must be in (0, {MAX_STOP_TIME:g}] s")
        if not (math.isfinite(self.stop_torque_floor) and 0.0 <= self.stop_torque_floor <= 5.0):
            raise ValueError(f"stop_torque_floor={self.stop_torque_floor} must be in [0, 5] N·m")
        support = self.stop_support_time
        if not (math.isfinite(support) and 0.0 <= support < self.stop_time):
            raise ValueError(f"stop_support_time={support} must be in [0, stop_time="
                             f"{self.stop_time:g}) s: the support has to fade before the stop "
                             "ends, or the leg is dropped from a held pose")


@dataclass(frozen=True)
class JointReading:
    """One joint's measured state, joint units (rad, rad/s, N·m); NaN before the first reply."""

    position: float
    velocity: float
    effort: float
    fresh: bool  # replied within reply_timeout


class NewReplies:
    """The readings of the joints that replied since the last `take`: an old reading never
    goes out again with a new stamp (after exit motor mode the motors are silent, and so is
    whatever reports them).

    The joints go out together: when only some of them have a new reply (a command written
    between two reads, as can_driver does on arrival: the other reply is still on its way),
    the set is held back once, so that the next read takes them all; still incomplete then
    (a motor that does not answer), it goes out as it is.
    """

    def __init__(self) -> None:
        self._taken: dict[str, int] = {}
        self._held = False

    def take(self, driver: MotorDriver, readings: Mapping[str, JointReading]
             ) -> list[tuple[str, JointReading]]:
        """(joint, reading) of the fresh joints with a reply not taken before, in order."""
        new = [(joint, reading) for joint, reading in readings.items()
               if reading.fresh and driver.status[joint].received > self._taken.get(joint, 0)]
        if new and len(new) < len(readings) and not self._held:
            self._held = True
            return []
        self._held = False
        for joint, _ in new:
            self._taken[joint] = driver.status[joint].received
        return new


class MotorDriver:
    """Owns the bus and the motors: enable/disable, the per-cycle exchange, and the faults."""

    def __init__(
        self,
        bus: can.BusABC,
        motors: Mapping[str, JointMotorMap],
        *,
        protocol: str | MotorProtocol = "ak_mit",
        config: DriverConfig | None = None,
        effort_limits: Mapping[str, float] | None = None,
        gains: Mapping[str, tuple[float, float]] | None = None,
        position_limits: Mapping[str, tuple[float, float]] | None = None,
        stop_damping: Mapping[str, float] | None = None,
        gravity: Callable[[Mapping[str, float]], Mapping[str, float]] | None = None,
        clock: Callable[[], float] = time.monotonic,
        speed_check: SpeedCheckConfig | None = None,
    ) -> None:
        """`effort_limits` and `position_limits` are the patient's (joint units, per joint);
        without them the device's torque_limit and mechanical position range apply.
        `stop_damping` is the e-stop's motor-side damping per joint (N·m·s/rad).
        `gravity` (joint positions → the torques that hold the leg still, N·m; the patient
        model) lets the e-stop support the leg while it fades (`DriverConfig.stop_support_time`):
        the motors' kd field alone cannot damp a falling knee slowly enough.
        """
        self.bus = bus
        self.motors = dict(motors)
        self.joints = tuple(self.motors)
        self.config = config or DriverConfig()
        self.clock = clock
        if isinstance(protocol, str):
            specs = {m.can_id: m.spec for m in self.motors.values()}
            protocol = get_protocol(protocol, specs)
        self.protocol = protocol
        #: A CiA 402 protocol: SDO configuration, statusword power-up, SYNC after each round.
        self._cia402 = protocol if isinstance(protocol, Cia402Protocol) else None
        self._sync_owed = False
        self._rounds = 0  # SYNCs sent (one per round of RPDOs)
        #: What `check_motors` read from each CiA 402 drive (identity, rated torque, ...).
        self.drive_info: dict[int, dict[str, int]] = {}
        self._by_id = {m.can_id: j for j, m in self.motors.items()}
        limits = dict(effort_limits or {})
        self.effort_limit = {j: min(m.torque_limit, limits.get(j, math.inf))
                             for j, m in self.motors.items()}
        self.gains = {j: (gains or {}).get(j, (0.0, 0.0)) for j in self.joints}
        # A commanded position is clipped into the patient's range, else the frame's.
        ranges = dict(position_limits or {})
        self.position_limit = {j: tuple(ranges.get(j, m.position_range))
                               for j, m in self.motors.items()}
        for j, (lo, hi) in self.position_limit.items():
            if not lo < hi:
                raise ValueError(f"position limits of {j} must be increasing, got {(lo, hi)}")
        damping = {**DEFAULT_STOP_DAMPING, **(stop_damping or {})}
        #: E-stop damping per joint, clipped to the largest kd the motor's frame can carry.
        self.stop_damping = {j: min(float(damping.get(j, 1.0)), self._max_kd(m))
                             for j, m in self.motors.items()}
        for j, kd in self.stop_damping.items():
            if not (math.isfinite(kd) and kd >= 0.0):
                raise ValueError(f"stop damping of {j} must be >= 0, got {kd}")
        self.gravity = gravity
        self.status = {j: MotorStatus(j, m.can_id) for j, m in self.motors.items()}
        #: V3 motors: the reply's disputed speed unit checked against d(position)/dt.
        self._speed_checks = {j: SpeedUnitCheck(speed_check) for j, m in self.motors.items()
                              if m.spec.firmware == "v3"}
        for joint in self._speed_checks:
            self.status[joint].speed_verified = 0
        self.commands = {j: JointCommand() for j in self.joints}
        self.counters = DriverCounters()
        self._unwrap = {j: PositionUnwrapper.from_spec(m.spec) for j, m in self.motors.items()}
        self.state = DriverState.CONNECTED
        self._clear_fault()
        self.command_stale = False
        self._enabled_at = -math.inf
        self._exit_on_fault = True
        self._last_sent: dict[int, bytes] = {}
        self._closed = False
        #: The e-stop's controlled stop (category 1): its start, bounds and rest detector;
        #: a new one for every e-stop (re-pressed during a stop, the running one goes on).
        self._stop_config = StopConfig(self.config.stop_time)
        self._controlled = ControlledStop(self._stop_config)
        #: One-line warnings for the node's log (telemetry lost, ...): `take_notices`.
        self._notices: list[str] = []

    @staticmethod
    def _max_kd(m: JointMotorMap) -> float:
        """Largest joint damping (N·m·s/rad) the motor's kd field can express."""
        return m.spec.kd_max * m.joint_gear * m.joint_gear * m.torque_scale

    # ----- frames ---------------------------------------------------------------------------

    def _send(self, frame: Frame) -> bool:
        """Send one frame; a send error (ENOBUFS, interface down) is counted, never raised."""
        try:
            self.bus.send(to_message(frame), timeout=0.002)
        except Exception as exc:
            self.counters.send_errors += 1
            no_buffer = getattr(exc, "errno", None) == errno.ENOBUFS or "105" in str(exc)
            detail = "send buffer full (ENOBUFS)" if no_buffer else f"{exc}"
            self._latch(DriverFault.BUS_ERROR, detail, exit_mode=False, send=False)
            return False
        joint = self._by_id.get(frame.addressee)  # V3 ids are (8 << 8) | motor id
        if self._cia402 is not None and frame.expects_reply:
            self._sync_owed = True  # an RPDO: the drives apply it at the next SYNC
        if joint is not None:
            st = self.status[joint]
            st.sent += 1
            self._last_sent[frame.arbitration_id] = frame.data
            if frame.expects_reply and st.unanswered_since is None:
                st.unanswered_since = self.clock()
        self._count_frame()
        return True

    def _end_round(self, *, always: bool = False) -> None:
        """CiA 402: after a round of RPDOs (or at every `write` with ``always``), the SYNC
        that makes the drives apply them and answer, and the host's heartbeat when it is due.
        """
        if self._cia402 is None or not (self._sync_owed or always):
            return
        self._sync_owed = False
        self._rounds += 1
        for frame in self._cia402.cycle_frames(self.clock()):
            if not self._send(frame):
                return

    def _count_frame(self) -> None:
        now = self.clock()
        window = self.counters.frames_window
        if window and now - window[-1][0] < 0.1:
            window[-1] = (window[-1][0], window[-1][1] + 1)
        else:
            window.append((now, 1))
            while window and now - window[0][0] > 1.0:
                window.pop(0)

    def bus_load(self, bitrate: int) -> float:
        """Fraction of the bus used over the last second (sent + received frames)."""
        now = self.clock()
        frames = sum(n for t, n in self.counters.frames_window if now - t <= 1.0)
        return frames * FRAME_BITS / float(bitrate)

    def poll(self) -> int:
        """Read every pending frame without blocking; returns how many were ours."""
        return drain(self.bus, self._on_frame)

    def _on_frame(self, msg: can.Message) -> bool:
        """Classify one received frame; True if it was a reply of one of our motors."""
        if msg.is_error_frame or msg.is_remote_frame:
            self.counters.foreign_frames += 1
            return False
        data = bytes(msg.data)
        if self._last_sent.get(msg.arbitration_id) == data and not msg.is_extended_id:
            # Our own frame echoed back (udp_multicast, receive_own_messages buses).
            self.counters.echoed_frames += 1
            return False
        if self._cia402 is not None and not msg.is_extended_id and self._cia402.observe(
                msg.arbitration_id, data, self.clock()):
            self._count_frame()  # an EMCY or a heartbeat: `_check_faults` reads them
            return False
        feedback = self.protocol.parse_feedback(msg.arbitration_id, data, msg.is_extended_id)
        if feedback is None or feedback.motor_id not in self._by_id:
            self.counters.foreign_frames += 1
            return False
        self._count_frame()
        self._accept(feedback)
        return True

    def _accept(self, fb: Feedback) -> None:
        joint = self._by_id[fb.motor_id]
        st = self.status[joint]
        m = self.motors[joint]
        if not self._unwrap_ready[joint]:
            self._unwrap[joint].reset()
            self._unwrap_ready[joint] = True
        unwrapped = self._unwrap[joint].update(fb.position)
        reading = Feedback(fb.motor_id, unwrapped, fb.velocity, fb.torque)
        st.position, st.velocity, st.effort = motor_to_joint_state(m, reading)
        check = self._speed_checks.get(joint)
        if check is not None:
            self._check_speed_unit(joint, check)
        if fb.temperature_c is None and m.temperature_reported and self._cia402 is None:
            # A reply without temperature and error byte from a motor that reports them: the
            # last known values stay (visible), and the loss is latched (derated, WARN).
            st.temperature_lost_replies += 1
            if not st.temperature_lost and st.temperature_c is not None:
                st.temperature_lost = True
                self._notices.append(
                    f"{joint} (id {m.can_id}) stopped reporting its temperature and error code "
                    f"(last {st.temperature_c:.0f} °C): torque derated to "
                    f"{self.config.temperature_lost_derate:.0%} until re-activation")
        else:
            st.temperature_c = fb.temperature_c
            st.error_code = fb.error_code
            st.severity = fb.severity
        st.last_reply = self.clock()
        st.unanswered_since = None
        st.received += 1
        st._replied_this_cycle = True

    def _check_speed_unit(self, joint: str, check: SpeedUnitCheck) -> None:
        """Feed the V3 speed check one reply; a mismatch is recorded for `_check_faults`."""
        st, m = self.status[joint], self.motors[joint]
        ratio = check.update(self.clock(), st.position, st.velocity)
        if ratio is None:
            return
        st.speed_verified = check.verified
        if check.matches(ratio) or st.speed_mismatch:
            return
        unit = m.spec.v3_speed_unit
        hint = ""
        for other in V3_SPEED_UNITS:
            if other != unit:
                factor = speed_lsb(m.spec) / speed_lsb(dataclasses.replace(
                    m.spec, v3_speed_unit=other))
                if check.matches(ratio / factor):
                    hint = f"; the motor's looks like '{other}' ({factor:.3g}× apart)"
        st.speed_mismatch = (
            f"{joint} (id {m.can_id}) reports {ratio:.3g}× the speed its position changes at "
            f"(over {check.last_travel:+.2f} rad): motors.{joint}.v3_speed_unit is '{unit}'"
            f"{hint}")

    def _stop_speed(self, joint: str) -> float:
        """|velocity| for the stop's decisions: for a V3 motor whose speed unit no window has
        verified yet, the larger of the reported and the position-derived speed (a unit
        31.5× too small would let the damping brake past its bound and end the stop while
        the leg still moves).
        """
        speed = abs(self.status[joint].velocity)  # NaN stays NaN: never "at rest"
        check = self._speed_checks.get(joint)
        if check is not None and not check.verified and math.isfinite(speed):
            speed = max(speed, check.derived_speed())
        return speed

    def _wait_replies(self, joints: Iterable[str], counted: Mapping[str, int],
                      timeout: float) -> list[str]:
        """Poll until every joint replied again since its reply count was `counted`; returns
        the ones that did not. Counted, not timed: on a driver clock that does not move while
        it waits (a simulated one) an earlier reply would pass for the answer.
        """
        pending = set(joints)
        # A real wait (it sleeps): the deadline is on the wall clock, whatever `clock` is.
        deadline = time.monotonic() + timeout
        while pending:
            self.poll()
            pending = {j for j in pending if self.status[j].received <= counted[j]}
            if not pending or time.monotonic() > deadline:
                break
            time.sleep(0.0005)
        return sorted(pending)

    def _reply_counts(self) -> dict[str, int]:
        """Each motor's replies so far (for `_wait_replies`)."""
        return {j: st.received for j, st in self.status.items()}

    # ----- lifecycle ------------------------------------------------------------------------

    def check_motors(self) -> dict[str, MotorStatus]:
        """Start-up check: every motor answers enter-motor-mode, then is left in rest mode.

        CiA 402 drives are configured first (SDO, `exo_ros.canbus.cia402_link`), then asked
        for their state (no transition). Raises NoReplyError naming the silent motors, or an
        implausible temperature; a drive that refuses its configuration raises its
        DriveConfigError.
        """
        if self._cia402 is not None:
            from exo_ros.canbus.cia402_link import configure_drives

            drive_limits = {m.can_id: self.effort_limit[j] / (m.joint_gear * m.torque_scale)
                            for j, m in self.motors.items()}
            self.drive_info = configure_drives(self.bus, self._cia402, drive_limits, self.clock)
        self.poll()  # drop what is queued: only replies to these frames count
        self._forget_temperatures()
        counted = self._reply_counts()
        for joint in self.joints:
            for frame in self.protocol.state_request_frames(self.motors[joint].can_id):
                self._send(frame)
        self._end_round()
        silent = self._wait_replies(self.joints, counted, self.config.startup_timeout)
        for joint in self.joints:
            self._send(self.protocol.command_frame(self.motors[joint].can_id, ZERO_COMMAND).frame)
            for frame in self.protocol.disable_frames(self.motors[joint].can_id):
                self._send(frame)
        self._end_round()
        if silent:
            hints, silent = self._wrong_profile_hints(silent)
            ids = ", ".join(f"{j} (id {self.motors[j].can_id})" for j in silent)
            raise NoReplyError("; ".join(hints + ([
                f"no reply from {ids} after enter motor mode within "
                f"{self.config.startup_timeout:g} s: check power, wiring, the CAN id, MIT mode "
                "and firmware"] if silent else [])))
        self._check_temperature_reported()
        lo, hi = self.config.temperature_startup_min_c, self.config.temperature_startup_max_c
        for joint in self.joints:
            t = self.status[joint].temperature_c
            if t is not None and not lo <= t <= hi:
                raise NoReplyError(
                    f"{joint} (id {self.motors[joint].can_id}): implausible start-up temperature "
                    f"{t:g} °C, outside the room-temperature window {lo:g}..{hi:g} °C "
                    "(temperature_startup_min_c/max_c): a firmware temperature offset (motors."
                    f"{joint}.temperature_offset_c, e.g. 40), or a motor still hot: let it cool")
        self._check_positions()
        return self.status

    def _forget_temperatures(self) -> None:
        """Before the replies to an enter: only what they report counts (a temperature read in
        an earlier session must not pass for one now).
        """
        for st in self.status.values():
            st.temperature_c = None
            st.temperature_lost = False
            st.temperature_lost_replies = 0

    def take_notices(self) -> list[str]:
        """The one-line warnings since the last call (for the node's log); never silent."""
        notices, self._notices = self._notices, []
        return notices

    def _check_temperature_reported(self) -> None:
        """Refuse motors whose replies carry no temperature (6-byte replies) unless the device
        file says so explicitly: without it nothing protects them from over-temperature.
        """
        for joint in self.joints:
            m = self.motors[joint]
            st = self.status[joint]
            if (st.temperature_c is None or st.temperature_lost_replies) and (
                    m.temperature_reported) and self._cia402 is None:
                raise NoReplyError(
                    f"{joint} (id {m.can_id}) replies without a temperature (6-byte replies): "
                    "no over-temperature protection is possible. Use firmware with 8-byte "
                    f"replies, or accept it explicitly with motors.{joint}.temperature: none "
                    "in the device file")

    def _wrong_profile_hints(self, silent: list[str]) -> tuple[list[str], list[str]]:
        """Probe silent motors in the other firmware profile (no torque either way): a motor
        that answers there is named with the setting to change. Returns (hints, still silent).
        """
        probe = getattr(self.protocol, "probe_frames", None)
        origin_of = getattr(self.protocol, "reply_origin", None)
        if probe is None or origin_of is None:
            return [], silent
        # attr-defined: firmware and release_frames are the mixed-firmware protocol's, which
        # the probe_frames/reply_origin check above has found (MotorProtocol has neither).
        other = {j: "legacy" if self.protocol.firmware(  # type: ignore[attr-defined]
                     self.motors[j].can_id) == "v3" else "v3"
                 for j in silent}
        wanted = {(other[j], self.motors[j].can_id): j for j in silent}
        for (firmware, can_id) in wanted:
            for frame in probe(can_id, firmware):
                self._send(frame)
        found: set[str] = set()
        # A real wait on the bus (not the injectable clock, which a test may hold still).
        deadline = time.monotonic() + min(self.config.startup_timeout, 0.2)
        while len(found) < len(wanted) and time.monotonic() < deadline:
            try:
                msg = self.bus.recv(timeout=0.005)
            except Exception:
                break
            if msg is None or msg.is_error_frame or msg.is_remote_frame:
                continue
            origin = origin_of(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)
            if origin is not None and (origin.firmware, origin.motor_id) in wanted:
                found.add(wanted[(origin.firmware, origin.motor_id)])
        hints = []
        for joint in silent:
            if joint in found:
                can_id = self.motors[joint].can_id
                for frame in self.protocol.release_frames(  # type: ignore[attr-defined]
                        can_id, other[joint]):  # the mixed-firmware protocol's (above)
                    self._send(frame)
                kind = "V3" if other[joint] == "v3" else "legacy"
                hints.append(f"{joint} (id {can_id}) answers with {kind} frames; set "
                             f"motors.{joint}.firmware: {other[joint]}")
        return hints, [j for j in silent if j not in found]

    def _check_positions(self) -> None:
        """Refuse to go on when a reading lies outside the frame's mechanical range: the
        zero is lost or shifted (field lesson: multiples of 40° after a restart), and gravity
        compensation computed from that reading would push the leg the wrong way.
        """
        for joint in self.joints:
            m, st = self.motors[joint], self.status[joint]
            lo, hi = m.position_range
            if not lo <= st.position <= hi:
                raise ImplausiblePositionError(
                    f"{joint} (id {m.can_id}) reads {math.degrees(st.position):.1f}°, outside the "
                    f"frame's mechanical range {math.degrees(lo):.0f}°..{math.degrees(hi):.0f}° "
                    f"(motors.{joint}.position_min/max): lost or shifted zero? Check the leg, "
                    f"then set the zero at a known pose (exo_can zero --id {m.can_id})")

    def _clear_fault(self) -> None:
        """No fault latched, and every position unwrapper to be re-seeded from its motor's next
        reply: the state a new driver starts in and each `enable` starts from.
        """
        self.fault: DriverFault | None = None
        self.fault_detail = ""
        self._unwrap_ready = dict.fromkeys(self.joints, False)

    def enable(self) -> None:
        """Enter motor mode on every motor, read the state first, then ramp torque from zero."""
        # Replies queued since the last disable carry an old pose: read them away first, so
        # that the start-up check and the first command use the motors' answers to these frames.
        self.poll()
        self._clear_fault()
        for st in self.status.values():
            st.unanswered_since = None
        self._forget_temperatures()
        counted = self._reply_counts()
        problem = ""
        if self._cia402 is not None:
            silent, problem = self._power_up()
        else:
            for joint in self.joints:
                for frame in self.protocol.enable_frames(self.motors[joint].can_id):
                    self._send(frame)
            silent = self._wait_replies(self.joints, counted, self.config.startup_timeout)
        if silent or problem or self.fault is not None:
            self._stop_all(exit_mode=True)
            self.state = DriverState.CONNECTED
            hints, silent = self._wrong_profile_hints(silent) if silent else ([], [])
            what = self.fault_detail if self.fault is not None else problem or "; ".join(
                hints + (["no reply from " + ", ".join(silent)] if silent else []))
            raise NoReplyError(f"enable failed: {what}")
        try:
            self._check_temperature_reported()
            self._check_positions()
        except NoReplyError:
            self._stop_all(exit_mode=True)
            self.state = DriverState.CONNECTED
            raise
        # Enabling must not feed the command watchdog (field lesson): old commands stay old.
        self.commands = {j: JointCommand() for j in self.joints}
        for st in self.status.values():
            st.exit_owed = 0  # motor mode is what we want now
            st.commanded_torque = 0.0
            st.range_cuts, st.range_cut_active = 0, False
            st.speed_mismatch = ""
            if st.speed_verified is not None:
                st.speed_verified = 0
        for check in self._speed_checks.values():
            check.reset()
            check.verified = 0
        self.command_stale = False
        self._enabled_at = self.clock()
        self.state = DriverState.ENABLED

    def _power_up(self) -> tuple[list[str], str]:
        """CiA 402: step every drive through its power state machine to OPERATION ENABLED,
        one round (RPDOs, SYNC, the replies) per step, each controlword chosen from the
        statusword the drive last reported. Returns (silent joints, what stopped it) with
        ([], "") when every drive is there. A drive in FAULT stops it unless `reset` asked
        for a fault reset (then it has until `startup_timeout` to leave FAULT).
        """
        proto = self._cia402
        assert proto is not None
        proto.clear_faults()  # an explicit recovery: EMCYs before it are answered
        resetting = {j for j, m in self.motors.items() if proto.reset_pending(m.can_id)}
        deadline = time.monotonic() + self.config.startup_timeout
        try:
            while True:
                states = {j: proto.state(m.can_id) for j, m in self.motors.items()}
                if all(s is State.OPERATION_ENABLED for s in states.values()):
                    return [], ""
                faulted = [j for j, s in states.items() if s is State.FAULT]
                refused = [j for j in faulted if j not in resetting]
                late = time.monotonic() > deadline
                if refused or (faulted and late):
                    return [], "; ".join(
                        f"{j} (node {self.motors[j].can_id}) "
                        + proto.fault_description(self.motors[j].can_id,
                                                  proto.statusword(self.motors[j].can_id))
                        + (": still in FAULT after a fault reset" if j in resetting else
                           ": a drive in FAULT is reset only by ~/reset")
                        for j in faulted)
                if late:
                    return [], ("not in operation enabled within "
                                f"{self.config.startup_timeout:g} s: " + ", ".join(
                                    f"{j} {s.value}" for j, s in states.items()))
                counted = self._reply_counts()
                for m in self.motors.values():
                    for frame in self.protocol.enable_frames(m.can_id):
                        self._send(frame)
                self._end_round()
                silent = self._wait_replies(self.joints, counted, self.config.startup_timeout)
                if silent:
                    return silent, ""
        finally:
            proto.cancel_fault_reset()

    def disable(self) -> None:
        """Zero torque, then exit motor mode on every motor."""
        self._stop_all(exit_mode=True)
        if self.state is not DriverState.CLOSED:
            self.state = DriverState.CONNECTED
        self.fault = None

    def reset(self) -> None:
        """Clear a latched fault without leaving the lifecycle state: re-enables with a ramp.

        A reset that fails leaves the driver in FAULT (motors out of motor mode), with the
        reason added to the fault's detail; the error is raised for the caller to report.
        """
        if self.state not in (DriverState.FAULT, DriverState.ENABLED):
            return
        fault, detail = self.fault, self.fault_detail
        if self._cia402 is not None:
            self._cia402.request_fault_reset()  # the only place a fault reset is asked for
        try:
            self.enable()
        except CanbusError as exc:
            self.fault = fault or DriverFault.REPLY_TIMEOUT
            self.fault_detail = f"{detail}; reset failed: {exc}" if detail else (
                f"reset failed: {exc}")
            self.state = DriverState.FAULT
            self._exit_on_fault = True  # enable's failure path exited motor mode
            raise

    def estop(self) -> None:
        """Latched emergency stop.

        Enabled motors get a controlled stop (category 1, IEC 60204-1): their feedback is
        trusted, so for up to `stop_time` each cycle commands motor-side damping (kp = 0),
        bounded by the torque the joint had when the stop began; with a gravity model, plus a
        gravity support t_ff that fades linearly to zero over `stop_support_time`, so that the
        leg is lowered instead of dropped into the damper. If the host dies mid-stop the motor
        keeps the last frame (a damper and a support no larger than the torque it had) until
        its own CAN timeout. Then zero torque and exit motor mode. Otherwise (already in a
        fault, not enabled) at once: zero torque and exit motor mode.
        """
        if self.state is DriverState.STOPPING:
            return
        if self.state is not DriverState.ENABLED:
            self._latch(DriverFault.ESTOP, "e-stop pressed", exit_mode=True)
            return
        now = self.clock()
        self.fault = DriverFault.ESTOP
        self.fault_detail = "e-stop pressed: controlled stop"
        self.state = DriverState.STOPPING
        floor = self.config.stop_torque_floor
        # The damping may never brake harder than the torque the joint had when the stop
        # began (nor than its limit); a small floor keeps a leg at rest damped if it falls.
        bound = {
            j: min(self.effort_limit[j], max(floor, abs(st.commanded_torque),
                                             abs(st.effort) if math.isfinite(st.effort) else 0.0))
            for j, st in self.status.items()}
        self._controlled = ControlledStop(self._stop_config)
        self._controlled.begin(now, [bound[j] for j in self.joints])
        self._send_stop_damping()
        self._end_round()

    @property
    def stopping(self) -> bool:
        """True during the e-stop's controlled stop."""
        return self.state is DriverState.STOPPING

    def stop_elapsed(self, now: float | None = None) -> float:
        """Seconds since the controlled stop began (0 when not stopping)."""
        if self.state is not DriverState.STOPPING:
            return 0.0
        return (self.clock() if now is None else now) - self._controlled.started

    def finish_stop(self, period: float, sleep: Callable[[float], None] = time.sleep) -> float:
        """Run the e-stop's controlled stop to its end, one cycle per `period` s: a stop asked
        for (Ctrl-C, SIGTERM, ...) while it damps the leg must not cut it to torque off at once.
        Bounded by what is left of `stop_time` (plus a cycle) on the wall clock, so a stop that
        never sees its end (motors silent) still returns. The seconds it cycled (0 when not
        stopping); `close` then exits motor mode.
        """
        if self.state is not DriverState.STOPPING:
            return 0.0
        started = time.monotonic()
        left = max(self.config.stop_time - self.stop_elapsed(), 0.0)
        deadline = started + left + period
        while self.state is DriverState.STOPPING and time.monotonic() < deadline:
            self.cycle()
            sleep(period)
        return time.monotonic() - started

    def refuse_commands(self, fault: DriverFault, detail: str) -> None:
        """Latch a fault from outside the bus (e.g. a second command source): zero torque on
        every motor, motor mode kept so that the motors are still read (category 0).
        """
        self._latch(fault, detail, exit_mode=False)

    def close(self) -> None:
        """Stop the motors if needed and release the bus; safe to call twice."""
        if self._closed:
            return
        if self.state in (DriverState.ENABLED, DriverState.FAULT, DriverState.STOPPING) or any(
                st.exit_owed for st in self.status.values()):
            self._stop_all(exit_mode=True)
        if self._cia402 is not None:
            self._stop_all(exit_mode=True)  # shutdown, applied at its SYNC
            for frame in self._cia402.release_frames():
                self._send(frame)
        self._closed = True
        self.state = DriverState.CLOSED
        with contextlib.suppress(Exception):
            self.bus.shutdown()

    def __enter__(self) -> MotorDriver:
        return self

    def __exit__(self, *exc_info: object) -> None:
        """`close` on every way out of the block: motors stopped, bus released."""
        self.close()

    def zero(self, joint: str | None = None) -> list[str]:
        """Set the encoder zero of one or all motors; refused while enabled."""
        if self.state is DriverState.ENABLED:
            raise CanbusError("refusing to set zero while motors are enabled")
        if self._cia402 is not None:
            raise CanbusError("zero is not supported on CiA 402 drives yet: set motors.<joint>."
                              "zero_offset in the device file, or home the drive with its "
                              "vendor tool")
        joints = [joint] if joint else list(self.joints)
        for j in joints:
            if j not in self.motors:
                raise CanbusError(f"unknown joint {j!r}")
            for frame in self.protocol.zero_frames(self.motors[j].can_id):
                self._send(frame)
        return joints

    def _stop_all(self, exit_mode: bool) -> None:
        for joint in self.joints:
            st = self.status[joint]
            can_id = self.motors[joint].can_id
            self._send(self.protocol.command_frame(can_id, ZERO_COMMAND).frame)
            st.commanded_torque = 0.0
            if exit_mode:
                # An exit lost to a send error is owed: resent on the next cycles.
                sent = all([self._send(frame) for frame in self.protocol.disable_frames(can_id)])
                st.exit_owed = 0 if sent else EXIT_RETRIES
        if exit_mode and self.state is DriverState.FAULT:
            self._exit_on_fault = True  # a send error on the way does not undo the exit
        self._end_round()

    def _resend_owed_exits(self) -> None:
        """Retry exit motor mode where a send error lost it (bounded: EXIT_RETRIES cycles)."""
        for joint in self.joints:
            st = self.status[joint]
            if not st.exit_owed:
                continue
            can_id = self.motors[joint].can_id
            sent = self._send(self.protocol.command_frame(can_id, ZERO_COMMAND).frame) and all(
                [self._send(frame) for frame in self.protocol.disable_frames(can_id)])
            if sent:
                st.exit_owed = 0
            else:
                st.exit_owed -= 1
                if not st.exit_owed:
                    self.counters.exit_retries_exhausted += 1

    def _latch(self, fault: DriverFault, detail: str, *, exit_mode: bool,
               send: bool = True) -> None:
        if self._cia402 is not None:
            exit_mode = True  # CiA 402: every fault takes the power stage off (shutdown)
        if self.state is DriverState.STOPPING and fault is not DriverFault.ESTOP:
            # A category-0 fault during the controlled stop cuts it at once: the e-stop stays
            # the latched fault (recovery only by re-activation), the cause is in the detail.
            self.fault_detail = f"{self.fault_detail}; cut by {fault.name}: {detail}"
            exit_mode = True
        elif self.fault is None or fault is DriverFault.ESTOP:
            self.fault = fault
            self.fault_detail = detail
        if self.state in (DriverState.ENABLED, DriverState.STOPPING) or fault is DriverFault.ESTOP:
            self.state = DriverState.FAULT
        self._exit_on_fault = exit_mode
        if send:
            self._stop_all(exit_mode)
        elif exit_mode:
            # A send error (the controlled stop cut, or any on CiA 402, whose drives keep the
            # last torque in OPERATION ENABLED): zero torque and exit on the next cycles.
            for st in self.status.values():
                st.exit_owed = EXIT_RETRIES

    # ----- commands -------------------------------------------------------------------------

    def set_command(self, joint: str, effort: float, position: float | None = None,
                    velocity: float | None = None, *, age: float | None = None) -> bool:
        """Accept one joint's command if it is for a known joint, entirely finite and fresh.

        `age` is how old the command's stamp is (s, the caller's clock); a command older than
        `command_timeout` (a replayed bag) or without a stamp (age inf) is refused and counted
        in `stale_commands`. None: the caller has no stamp to check (core callers, tests).
        """
        if joint not in self.commands:
            self.counters.unknown_joints += 1
            self.counters.rejected_commands += 1
            return False
        values = [effort] + [v for v in (position, velocity) if v is not None]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            self.counters.nonfinite_commands += 1
            self.counters.rejected_commands += 1
            return False
        if age is not None and not age <= self.config.command_timeout:
            self.counters.stale_commands += 1
            self.counters.rejected_commands += 1
            return False
        self.commands[joint] = JointCommand(float(effort), position, velocity, self.clock())
        return True

    def ramp_factor(self, now: float) -> float:
        """0 → 1 over `ramp_time` after enable and after every command gap (smooth cosine), so
        that neither enabling nor fresh commands after a gap ever step the torque.
        """
        x = (now - self._enabled_at) / self.config.ramp_time
        if x >= 1.0:
            return 1.0
        if x <= 0.0:
            return 0.0
        return 0.5 - 0.5 * math.cos(math.pi * x)

    def _derate(self, st: MotorStatus) -> float:
        """Torque fraction: 1 up to the soft limit, falling to 0 at the hard one, and at most
        `temperature_lost_derate` once the motor stopped reporting its temperature.
        """
        t = st.temperature_c
        soft, hard = self.config.temperature_soft_c, self.config.temperature_hard_c
        thermal = 1.0 if t is None or t <= soft else max(0.0, (hard - t) / (hard - soft))
        if st.temperature_lost:
            return min(thermal, self.config.temperature_lost_derate)
        return thermal

    def cycle(self) -> dict[str, JointReading]:
        """One bus cycle: read replies, check watchdogs and faults, send one command per motor."""
        readings = self.read()
        self.write()
        return readings

    def read(self) -> dict[str, JointReading]:
        """The first half of a cycle: read the replies, check the watchdogs and faults; the
        latest readings. A caller that computes the next command from them (the composed
        `exo_slave` loop) sets it between `read` and `write`, in the same cycle.
        """
        now = self.clock()
        self.poll()
        if self.state in (DriverState.ENABLED, DriverState.STOPPING):
            self._check_faults(now)
        for st in self.status.values():
            # A cycle that wrote nothing since the last one expects no reply (can_driver
            # writes commands as they arrive): only a command still unanswered is missed.
            if self.state is DriverState.ENABLED and not st._replied_this_cycle and (
                    st.unanswered_since is not None):
                st.missed += 1
            st._replied_this_cycle = False
        return self.readings(now)

    def write(self) -> None:
        """The second half of a cycle: one frame per motor from the latest commands (zero
        torque once they are stale), the e-stop's controlled stop, or the zero torque of a
        fault that keeps motor mode; then any exit-motor-mode a send error still owes.
        """
        now = self.clock()
        rounds = self._rounds
        if self.state is DriverState.ENABLED:
            self._send_commands(now)
        elif self.state is DriverState.STOPPING:
            self._stop_cycle(now)
        elif self.state is DriverState.FAULT and not self._exit_on_fault:
            # Motors still in motor mode: keep them at zero torque (and keep reading them).
            self._stop_all(exit_mode=False)
        if self.state is not DriverState.CLOSED:
            self._resend_owed_exits()
            # CiA 402: one SYNC per write (the drives keep answering, their states are read
            # in every lifecycle state) and the host's heartbeat the drives watch (0x1016).
            self._end_round(always=self._rounds == rounds)

    def _check_faults(self, now: float) -> None:
        """Category-0 faults: the motors' own feedback is not trusted, torque off at once."""
        silent = [f"{j} (id {st.can_id}) silent for {st.silent_for(now) * 1e3:.0f} ms"
                  for j, st in self.status.items()
                  if st.silent_for(now) > self.config.reply_timeout]
        if silent:
            self._latch(DriverFault.REPLY_TIMEOUT, ", ".join(silent), exit_mode=False)
            return
        if self._cia402 is not None:
            events = self._cia402.drive_faults(now)
            if events:
                kind = events[0][1]
                self._latch(DriverFault.DRIVE_EMCY if kind == "emcy" else DriverFault.DRIVE_LOST,
                            "; ".join(f"{self._by_id[n]} (node {n}) {what}"
                                      for n, _, what in events), exit_mode=True)
                return
        for joint, st in self.status.items():
            if st.speed_mismatch:
                # The velocity is not what it says: the stop's damping bound cannot be trusted.
                self._latch(DriverFault.V3_SPEED_UNIT, st.speed_mismatch, exit_mode=True)
                return
            if self._cia402 is not None and st.severity >= Severity.NONFATAL:
                self._latch(DriverFault.DRIVE_STATE, f"{joint} (node {st.can_id}) "
                            + self._cia402.fault_description(st.can_id, st.error_code),
                            exit_mode=True)
                return
            firmware = self.motors[joint].spec.firmware
            if st.severity >= Severity.NONFATAL and st.error_code in (
                    V3_OVER_TEMPERATURE_CODES if firmware == "v3" else OVER_TEMPERATURE_CODES):
                # The motor's own over-temperature flag: a latched fault, never a warning.
                self._latch(DriverFault.OVER_TEMPERATURE, f"{joint} (id {st.can_id}) reports "
                            f"over-temperature (error code {st.error_code}) at "
                            + ("?" if st.temperature_c is None else f"{st.temperature_c:.0f}")
                            + " °C", exit_mode=True)
                return
            if st.severity >= Severity.NONFATAL:
                # Fatal codes exit motor mode; a non-fatal one (under-voltage) keeps it, so the
                # motor is still read, but at zero torque until an explicit recovery.
                what = motor_fault(st.can_id, st.error_code or 0).description
                self._latch(DriverFault.MOTOR_ERROR, f"{joint} (id {st.can_id}) error code "
                            f"{st.error_code} ({what})", exit_mode=st.severity is Severity.FATAL)
                return
            if st.temperature_c is not None and st.temperature_c >= self.config.temperature_hard_c:
                self._latch(DriverFault.OVER_TEMPERATURE, f"{joint} at {st.temperature_c:.0f} °C",
                            exit_mode=True)
                return

    def _stop_cycle(self, now: float) -> None:
        """One cycle of the controlled stop: damping, or its end (zero torque, exit)."""
        stop = self._controlled
        # At rest counts only once the support has faded: a supported leg at rest falls when
        # the torque goes off.
        supported = self.gravity is not None and (
            now - stop.started < self.config.stop_support_time)
        # The speeds, not the reported velocities: an unverified V3 unit takes the larger.
        step = stop.step(now, [self._stop_speed(j) for j in self.joints], supported=supported)
        if step.phase is not StopPhase.DAMPING:
            self.fault_detail = (f"e-stop pressed: controlled stop ended after "
                                 f"{step.elapsed:.2f} s" + (" (at rest)" if step.rested else ""))
            self.state = DriverState.FAULT
            self._stop_all(exit_mode=True)  # in FAULT: also sets _exit_on_fault
            return
        self._send_stop_damping()

    def _stop_bounds(self) -> list[tuple[str, float]]:
        """(joint, the stop's torque bound in N·m) per joint: the bounds are in joint order."""
        bounds = self._controlled.bounds
        return [(joint, bounds[i]) for i, joint in enumerate(self.joints)]

    def _stop_support(self) -> dict[str, float]:
        """The stop's gravity support per joint (N·m): the model's holding torque × a factor
        fading from 1 to 0 over `stop_support_time`; zero without a model or a finite pose.
        """
        zero = dict.fromkeys(self.joints, 0.0)
        fade = self.config.stop_support_time
        if self.gravity is None or fade <= 0.0:
            return zero
        factor = 1.0 - (self.clock() - self._controlled.started) / fade
        positions = {j: st.position for j, st in self.status.items()}
        if factor <= 0.0 or not all(math.isfinite(p) for p in positions.values()):
            return zero
        try:
            held = self.gravity(positions)
        except (ValueError, ArithmeticError):
            return zero
        support = {}
        for joint, bound in self._stop_bounds():
            value = factor * float(held.get(joint, 0.0))
            support[joint] = max(-bound, min(bound, value)) if math.isfinite(value) else 0.0
        return support

    def _send_stop_damping(self) -> None:
        """Motor-side damping (kp = 0, p_des = v_des = 0) plus the fading gravity support as
        t_ff; kd·|v| and the support each never exceed the torque the joint had when the stop
        began, and together never the joint's torque limit.
        """
        support = self._stop_support()
        for joint, bound in self._stop_bounds():
            st, m = self.status[joint], self.motors[joint]
            speed = self._stop_speed(joint)
            speed = speed if math.isfinite(speed) else 0.0
            t_ff = support[joint]
            room = min(bound, self.effort_limit[joint] - abs(t_ff))
            kd = bounded_damping(self.stop_damping[joint], speed, room)
            motor_cmd = joint_to_motor_damping(m, t_ff, kd)
            st.commanded_torque = t_ff - kd * (st.velocity if math.isfinite(st.velocity)
                                               else 0.0)
            encoded = self.protocol.command_frame(m.can_id, motor_cmd)
            if encoded.clamped:
                st.clamped += 1
            if not self._send(encoded.frame):
                return

    @staticmethod
    def _received_position(m: JointMotorMap, position: float) -> float:
        """The joint position the motor will actually hold as p_des for a commanded one: the
        motor position after the codec's clamp into the frame's field and its 16-bit rounding,
        mapped back (a zero offset near the field's end moves the target elsewhere).
        """
        spec = m.spec
        motor = m.zero_offset + m.direction * m.joint_gear * position
        sent = uint_to_float(float_to_uint(motor, spec.p_min, spec.p_max, 16), spec.p_min,
                             spec.p_max, 16)
        return m.direction * (sent - m.zero_offset) / m.joint_gear

    def _impedance(self, joint: str, cmd: JointCommand, ramp: float
                   ) -> tuple[float, float, float, float, float, bool]:
        """The joint command (p_des, v_des, t_ff, kp, kd) and whether a limit changed it.

        The limit L = min(device torque_limit, patient max_effort) × ramp × thermal derate
        bounds what the motor will produce, kp·(p_des − p) + kd·(v_des − v) + t_ff, evaluated
        from the latest measured state and with the p_des the motor will receive (after the
        codec's clamp and rounding): p_des is clipped into the joint's range, then kp is
        lowered until the spring alone fits, kd until spring + damper fit, and t_ff last.
        At or beyond the joint's hard range (measured), every term pushing further out is cut.
        """
        st = self.status[joint]
        st.derate = self._derate(st)
        derated = self.effort_limit[joint] * st.derate
        clamped = abs(cmd.effort) > derated
        effort = max(-derated, min(derated, cmd.effort)) * ramp
        limit = derated * ramp
        kp, kd = self.gains[joint]
        kp, kd = kp * ramp * st.derate, kd * ramp * st.derate
        p, v = st.position, st.velocity
        measured = math.isfinite(p) and math.isfinite(v)
        lo, hi = self.position_limit[joint]
        # Without a desired position the impedance holds nothing: gains off.
        if cmd.position is None or not measured:
            kp, position, target = 0.0, 0.0, 0.0
        else:
            position = max(lo, min(hi, cmd.position))
            clamped |= position != cmd.position
            target = self._received_position(self.motors[joint], position)
        velocity = cmd.velocity if cmd.velocity is not None else 0.0
        if (cmd.velocity is None and cmd.position is None) or not measured:
            kd = 0.0
        spring = kp * (target - p) if kp else 0.0
        if abs(spring) > limit:
            kp = limit / abs(target - p)
            spring = math.copysign(limit, spring)
            clamped = True
        error_v = velocity - v if kd else 0.0
        damper = kd * error_v
        if abs(spring + damper) > limit:
            # Largest kd in [0, kd] that keeps spring + damper within ±limit (|spring| ≤ limit).
            room = (limit - spring) if error_v > 0.0 else (limit + spring)
            kd = max(0.0, room / abs(error_v))
            damper = kd * error_v
            clamped = True
        low, high = -limit - (spring + damper), limit - (spring + damper)
        if not low <= effort <= high:
            effort = max(low, min(high, effort))
            clamped = True
        # The hard range, from the driver's own measurement: no command (nor a spoofed state
        # the controller computed it from) pushes the joint further past it.
        # Term by term: each one pushing outward is removed, so that the motor's law stays
        # inward-only near the measured state too, not only in the sum.
        outward = (1.0 if p >= hi else -1.0 if p <= lo else 0.0) if measured else 0.0
        st.range_cut_active = any(outward * term > 0.0 for term in (effort, damper, spring))
        if st.range_cut_active:
            if outward * effort > 0.0:
                effort = 0.0
            if outward * damper > 0.0:
                kd, damper = 0.0, 0.0
            if outward * spring > 0.0:
                kp, spring = 0.0, 0.0
            st.range_cuts += 1
            if st.range_cuts == 1:
                self._notices.append(
                    f"{joint} measured at {math.degrees(p):.1f}°, at or beyond its hard range "
                    f"{math.degrees(lo):.1f}°..{math.degrees(hi):.1f}°: torque pushing it "
                    "further out is cut (counted in range_cuts)")
            clamped = True
        st.commanded_torque = spring + damper + effort
        return position, velocity, effort, kp, kd, clamped

    def _send_commands(self, now: float) -> None:
        stale = any(now - self.commands[j].received_at > self.config.command_timeout
                    for j in self.joints)
        if self.command_stale and not stale:
            self._enabled_at = now  # fresh commands after a gap: ramp in again from zero
        ramp = self.ramp_factor(now)
        for joint in self.joints:
            cmd = self.commands[joint]
            st = self.status[joint]
            m = self.motors[joint]
            if now - cmd.received_at > self.config.command_timeout:
                motor_cmd = ZERO_COMMAND
                st.commanded_torque = 0.0
                st.range_cut_active = False
                limited = False
            else:
                position, velocity, effort, kp, kd, limited = self._impedance(joint, cmd, ramp)
                motor_cmd = joint_to_motor_command(m, position, velocity, effort, kp, kd)
            encoded = self.protocol.command_frame(m.can_id, motor_cmd)
            if encoded.clamped or limited:
                st.clamped += 1
            if not self._send(encoded.frame):
                return
        if stale and not self.command_stale:
            self.counters.command_timeouts += 1
        self.command_stale = stale

    def readings(self, now: float | None = None) -> dict[str, JointReading]:
        """Latest joint states; `fresh` is False for a motor silent longer than reply_timeout."""
        now = self.clock() if now is None else now
        return {
            j: JointReading(st.position, st.velocity, st.effort,
                            st.reply_age(now) <= self.config.reply_timeout)
            for j, st in self.status.items()
        }

