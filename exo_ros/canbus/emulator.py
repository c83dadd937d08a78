"""Motor side of the AK MIT protocol, for the simulated plant and for tests, in either firmware.

It behaves like the firmware as far as the host can tell. Legacy (``spec.firmware == "legacy"``):
silent until ENTER, silent and torque-free after EXIT, silent for ``zero_silence_s`` after
SET_ZERO, replies quantised by the same codec, a position field wrapped at ±P_MAX. V3: no special
frames, an MIT command on ``(8 << 8) | id`` enables and is answered on ``(0x29 << 8) | id``
with the servo-style reply (position wrapped at ±3276.8°, current from the torque), set origin
on ``(5 << 8) | id``; frames in the other profile's framing are ignored, as a real motor does.
Both remove torque on a fatal error. The plant owns the physics: it calls
:meth:`AkMotorEmulator.torque` for the drive torque and :meth:`AkMotorEmulator.set_state` with the
resulting motion. Bus routing is the caller's: feed frames for which :meth:`accepts` is true to
:meth:`AkMotorEmulator.handle` and send its payload on ``reply_arbitration_id``
(``reply_is_extended_id``).
"""

from __future__ import annotations

import math

from exo_ros.canbus import ak_v3
from exo_ros.canbus.ak_mit import (
    V3_REPLY_WRAP,
    ZERO_COMMAND,
    MitCommand,
    MitReply,
    MotorError,
    SpecialFrame,
    decode_command,
    encode_reply,
    error_severity,
    parse_special,
)
from exo_ros.canbus.errors import Severity
from exo_ros.canbus.specs import MotorSpec

__all__ = ["DEFAULT_CONTROL_CYCLE_S", "AkMotorEmulator"]

#: Period of the firmware's control loop that its "CAN Timeout (cycles)" setting counts, s.
#: Firmware-dependent; 40 kHz is the assumption here (check the motor's serial menu).
DEFAULT_CONTROL_CYCLE_S = 1.0 / 40_000


class AkMotorEmulator:
    """One emulated AK driver in MIT mode.

    Fault injection is by plain attributes: ``drop_replies``, ``freeze_encoder``,
    ``temperature_override_c``, ``error_code`` and ``reply_dlc`` (6 or 8). The firmware's
    host-silence timeout is ``timeout_cycles`` (0 = none, the default, as on units found in
    labs); set it with :meth:`set_host_timeout`.

    Example:
        >>> from exo_ros.canbus.ak_mit import special_frame_data
        >>> from exo_ros.canbus.specs import motor_spec
        >>> emu = AkMotorEmulator(1, motor_spec("AK80-9"))
        >>> emu.handle(special_frame_data(SpecialFrame.ENTER_MOTOR_MODE), now=0.0)[0]
        1
    """

    def __init__(
        self,
        motor_id: int,
        spec: MotorSpec,
        *,
        master_id: int = 0,
        zero_silence_s: float = 0.5,
        ambient_c: float = 25.0,
        thermal_time_constant_s: float = 300.0,
        thermal_rise_c_per_nm2: float = 0.1,
        over_temperature_c: float = 80.0,
        reply_dlc: int = 8,
    ) -> None:
        if not 1 <= motor_id <= 0xFF:
            raise ValueError(f"motor_id must be in 1..255, got {motor_id}")
        if reply_dlc not in (6, 8):
            raise ValueError(f"reply_dlc must be 6 or 8, got {reply_dlc}")
        for name, value in (("zero_silence_s", zero_silence_s), ("ambient_c", ambient_c),
                            ("thermal_rise_c_per_nm2", thermal_rise_c_per_nm2),
                            ("over_temperature_c", over_temperature_c)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
        if zero_silence_s < 0 or thermal_rise_c_per_nm2 < 0:
            raise ValueError("zero_silence_s and thermal_rise_c_per_nm2 must be >= 0")
        if not thermal_time_constant_s > 0:
            raise ValueError(f"thermal_time_constant_s must be > 0, got {thermal_time_constant_s}")
        self.motor_id = motor_id
        self.spec = spec
        self.firmware = spec.firmware
        self._v3 = spec.firmware == "v3"
        #: Identifier (and its kind) the motor replies on.
        self.reply_arbitration_id = ak_v3.reply_id(motor_id) if self._v3 else master_id
        self.reply_is_extended_id = self._v3
        #: Identifiers (id, extended) the firmware listens on: the plant routes by these.
        self.command_ids: frozenset[tuple[int, bool]] = (
            frozenset({(ak_v3.command_id(motor_id), True), (ak_v3.set_origin_id(motor_id), True)})
            if self._v3 else frozenset({(motor_id, False)}))
        self.zero_silence_s = zero_silence_s
        self.ambient_c = ambient_c
        self.thermal_time_constant_s = thermal_time_constant_s
        self.thermal_rise_c_per_nm2 = thermal_rise_c_per_nm2
        self.over_temperature_c = over_temperature_c
        # Fault injection.
        self.drop_replies = False
        self.freeze_encoder = False
        self.temperature_override_c: float | None = None
        self.error_code = 0
        self.reply_dlc = reply_dlc
        # Firmware setting "CAN Timeout (cycles)": 0 = none; see set_host_timeout.
        self.timeout_cycles = 0
        self.cycle_s = DEFAULT_CONTROL_CYCLE_S
        self.host_timeouts = 0  # how often the timeout zeroed a command
        self._last_frame_time: float | None = None
        # Firmware state.
        self._motor_mode = False
        self._silent_until = -math.inf
        self._zero = 0.0  # encoder reading taken as zero at the last SET_ZERO
        self._target = ZERO_COMMAND
        # Plant and sensor state (absolute motor output position, rad).
        self._position = 0.0
        self._velocity = 0.0
        self._measured_torque: float | None = None
        self._encoder_position = 0.0
        self._encoder_velocity = 0.0
        self._last_torque = 0.0
        self._temperature_c = ambient_c
        self._last_time: float | None = None

    # ----- what the host can observe --------------------------------------------------------

    @property
    def motor_mode(self) -> bool:
        """True between ENTER and EXIT."""
        return self._motor_mode

    @property
    def target(self) -> MitCommand:
        """Last decoded (quantised) command; zero after EXIT."""
        return self._target

    @property
    def zero_position(self) -> float:
        """Absolute position taken as zero by the last SET_ZERO, rad."""
        return self._zero

    @property
    def temperature_c(self) -> float:
        """Temperature the firmware would report (override or thermal model), °C."""
        if self.temperature_override_c is not None:
            return self.temperature_override_c
        return self._temperature_c

    @property
    def model_temperature_c(self) -> float:
        """Thermal-model temperature, ignoring the override, °C."""
        return self._temperature_c

    @property
    def reported_error(self) -> int:
        """Error byte: the injected code, else over-temperature, else none."""
        if self.error_code:
            return self.error_code
        if self.temperature_c > self.over_temperature_c:
            return int(MotorError.OVER_TEMPERATURE)
        return int(MotorError.NONE)

    def is_silent(self, now: float) -> bool:
        """True while the firmware ignores frames after SET_ZERO."""
        return now < self._silent_until

    def accepts(self, arbitration_id: int, is_extended_id: bool = False) -> bool:
        """Whether a frame with this id is addressed to this driver (in its firmware's framing)."""
        return (arbitration_id, bool(is_extended_id)) in self.command_ids

    # ----- protocol -------------------------------------------------------------------------

    def handle(self, data: bytes | bytearray, now: float,
               arbitration_id: int | None = None) -> bytes | None:
        """Process one frame addressed to this driver at time ``now`` (s); return the reply.

        ``arbitration_id`` tells a V3 motor's command from its set origin (default: command).
        """
        self.advance(now)
        self._last_frame_time = now  # any frame re-arms the host-silence timeout
        if len(data) != 8 or self.is_silent(now):
            return None
        if self._v3:
            return self._handle_v3(data, now, arbitration_id)
        kind = parse_special(data)
        if kind is SpecialFrame.ENTER_MOTOR_MODE:
            self._motor_mode = True
            return self._reply()
        if kind is SpecialFrame.EXIT_MOTOR_MODE:
            self._motor_mode = False
            self._target = ZERO_COMMAND
            return None
        if kind is SpecialFrame.SET_ZERO:
            # The held target is kept, as on firmware: zeroing is the host's job to do at rest.
            self._zero = self._encoder_position
            self._silent_until = now + self.zero_silence_s
            return None
        if not self._motor_mode:
            return None
        self._target = decode_command(data, self.spec)
        return self._reply()

    def _handle_v3(self, data: bytes | bytearray, now: float,
                   arbitration_id: int | None) -> bytes | None:
        if arbitration_id == ak_v3.set_origin_id(self.motor_id):
            # Assumed like legacy (not documented for V3): zero taken, silent for a while.
            self._zero = self._encoder_position
            self._silent_until = now + self.zero_silence_s
            return None
        # Any MIT command enables (there are no enter/exit frames); zero torque is "disabled".
        self._motor_mode = True
        self._target = ak_v3.decode_command(data, self.spec)
        return self._reply()

    def reply_payload(self) -> bytes:
        """The reply the driver would send now (ignores ``drop_replies`` and the mode)."""
        spec = self.spec
        if self._v3:
            lo, hi = -V3_REPLY_WRAP, V3_REPLY_WRAP
        else:
            lo, hi = spec.p_min, spec.p_max
        wrapped = (self._encoder_position - self._zero - lo) % (hi - lo) + lo
        torque = self._measured_torque if self._measured_torque is not None else self._last_torque
        error: MotorError | int = self.reported_error
        reply = MitReply(self.motor_id, wrapped, self._encoder_velocity, torque,
                         self.temperature_c, error)
        if self._v3:
            return ak_v3.encode_reply(reply, spec)
        return encode_reply(reply, spec, self.reply_dlc)

    def _reply(self) -> bytes | None:
        return None if self.drop_replies else self.reply_payload()

    # ----- plant interface ------------------------------------------------------------------

    def torque(self, position: float, velocity: float) -> float:
        """Drive torque for the plant at absolute ``position`` (rad) and ``velocity`` (rad/s).

        ``tau = kp (p_des - p) + kd (v_des - v) + t_ff`` with p relative to the zero, clamped to
        the spec's torque range; zero outside motor mode or on a fatal error. A frozen encoder
        feeds its stale reading (and zero velocity) to the law, as real firmware would.
        """
        tau = 0.0
        code = self.reported_error
        severity = (ak_v3.error_severity if self._v3 else error_severity)(code)
        # The motor over-temperature flag (code 1 in both profiles) is assumed to leave the
        # output on, as before: stopping is the host's latched fault (what the tests prove).
        cuts = severity is Severity.FATAL and code != int(MotorError.OVER_TEMPERATURE)
        if self._motor_mode and not cuts:
            if self.freeze_encoder:
                position, velocity = self._encoder_position, self._encoder_velocity
            t = self._target
            tau = t.kp * (t.p_des - (position - self._zero)) + t.kd * (t.v_des - velocity) + t.t_ff
            tau = min(self.spec.t_max, max(self.spec.t_min, tau))
        self._last_torque = tau
        return tau

    def set_state(self, position: float, velocity: float,
                  measured_torque: float | None = None) -> None:
        """Plant state: absolute position (rad), velocity (rad/s), torque actually produced (N·m).

        ``measured_torque=None`` reports the last torque from :meth:`torque`.
        """
        self._position = position
        self._velocity = velocity
        self._measured_torque = measured_torque
        if self.freeze_encoder:
            self._encoder_velocity = 0.0
        else:
            self._encoder_position = position
            self._encoder_velocity = velocity

    def advance(self, now: float) -> None:
        """Integrate the thermal model up to ``now`` (s); called by :meth:`handle` too.

        First order: ``T' = (ambient + rise * tau**2 - T) / time_constant``, integrated exactly for
        the torque held since the previous call.
        """
        if self.timeout_cycles:
            self._apply_host_timeout(now)
        last = self._last_time
        self._last_time = now if last is None else max(last, now)
        if last is None or now <= last:
            return
        torque = self._measured_torque if self._measured_torque is not None else self._last_torque
        steady = self.ambient_c + self.thermal_rise_c_per_nm2 * torque * torque
        decay = math.exp(-(now - last) / self.thermal_time_constant_s)
        self._temperature_c = steady + (self._temperature_c - steady) * decay

    # ----- firmware host-silence timeout ----------------------------------------------------

    def set_host_timeout(self, cycles: int, cycle_s: float | None = None) -> None:
        """Set the firmware's "CAN Timeout (cycles)": after ``cycles`` control cycles of
        ``cycle_s`` without any frame the command is zeroed (kp = kd = t_ff = 0) and the motor
        stays in motor mode; 0 disables it (the motor then keeps its last command forever).
        """
        if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 0:
            raise ValueError(f"timeout cycles must be an int >= 0, got {cycles!r}")
        if cycle_s is not None:
            if not (math.isfinite(cycle_s) and cycle_s > 0):
                raise ValueError(f"cycle_s must be > 0, got {cycle_s}")
            self.cycle_s = cycle_s
        self.timeout_cycles = cycles

    @property
    def host_timeout_s(self) -> float | None:
        """The host-silence timeout in seconds, None when disabled."""
        return self.timeout_cycles * self.cycle_s if self.timeout_cycles > 0 else None

    def _apply_host_timeout(self, now: float) -> None:
        """Zero the command once the host has been silent longer than the timeout; the current
        loop follows at once, so the torque reported to any later frame is zero.
        """
        timeout = self.host_timeout_s
        last = self._last_frame_time
        if timeout is None or last is None or not self._motor_mode or now - last <= timeout:
            return
        if self._target != ZERO_COMMAND:
            self._target = ZERO_COMMAND
            self._last_torque = 0.0
            self._measured_torque = None
            self.host_timeouts += 1
