"""The master leg read over CAN: its motors in passive MIT mode (kp = kd = t_ff = 0).

The master frame carries the same motors as the slave, back-driven by the healthy leg. Each
cycle sends every motor a zero-gain, zero-torque MIT command (so it outputs no torque and answers
with its state) and decodes the replies through the protocol core: `MotorProtocol.parse_feedback`,
`PositionUnwrapper`, `motor_to_joint_state` (the one place signs and gearing are applied), then a
per-joint offset and the `VelocityEstimator`. A motor that stops answering goes stale within the
estimator's timeout and the reading is then ``valid=False``: its last position is never handed
out as fresh. Silent motors are re-sent *enter motor mode* (the MIT state query) at a low rate, so
a motor that was power-cycled comes back by itself.

Replies to the commands of one cycle are read at the start of the next (`poll` before
`command`), so a reading is at most one cycle plus the bus latency old.

No ROS here; the bus is any python-can `BusABC` (tests use a virtual bus and `AkMotorEmulator`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, NamedTuple

import can

from exo_ros.canbus.ak_mit import ZERO_COMMAND, PositionUnwrapper
from exo_ros.canbus.errors import Severity
from exo_ros.canbus.joint_map import JointMotorMap, motor_to_joint_state
from exo_ros.canbus.poll import drain
from exo_ros.canbus.protocol import MotorProtocol, get_protocol, to_message
from exo_ros.master.velocity import VelocityEstimator, VelocityFilterConfig
from exo_ros.model.joint_space import JOINT_NAMES

if TYPE_CHECKING:
    from exo_ros.device import Device

__all__ = ["MasterReading", "PassiveMasterReader", "master_joint_maps", "master_protocol"]

#: A frame timestamp further than this from the caller's clock is not trusted (clock mismatch).
_MAX_STAMP_SKEW_S = 1.0
#: At most this many frames are read per poll, so a flooded bus cannot stall the loop.
_MAX_FRAMES_PER_POLL = 64


class MasterReading(NamedTuple):
    """Joint positions (rad) and velocities (rad/s), ordered (knee, ankle), and freshness."""

    position: tuple[float, float]
    velocity: tuple[float, float]
    valid: bool
    fresh: tuple[bool, bool]


class _Position(NamedTuple):
    """A feedback with the position replaced by the unwrapped one (a `MotorReading`)."""

    position: float
    velocity: float
    torque: float


def master_joint_maps(device: Device, ids: Mapping[str, int],
                      directions: Mapping[str, int]) -> dict[str, JointMotorMap]:
    """The master frame's joint maps: the device's motor model and gearing, its own id and sign.

    The zero offset is the master's own too, so it is 0 here: the per-joint offset parameter of
    the reader sets where joint zero is (the slave's calibration does not apply to other motors).
    """
    return {joint: dataclasses.replace(device.motors[joint], can_id=int(ids[joint]),
                                       direction=int(directions[joint]), zero_offset=0.0)
            for joint in JOINT_NAMES}


def master_protocol(device: Device, maps: Mapping[str, JointMotorMap]) -> MotorProtocol:
    """The device's protocol, configured for the master frame's motor ids."""
    ids = [m.can_id for m in maps.values()]
    if len(set(ids)) != len(ids):
        raise ValueError(f"master motor ids must be distinct, got {ids}")
    return get_protocol(device.protocol, {m.can_id: m.spec for m in maps.values()})


class _Motor:
    """Per-motor state of the reader."""

    __slots__ = ("can_id", "command", "enter", "estimator", "exit", "faults", "joint",
                 "last_enter", "last_error", "last_reply", "map", "offset", "replies",
                 "unwrapper")

    def __init__(self, joint: str, joint_map: JointMotorMap, protocol: MotorProtocol,
                 offset: float, config: VelocityFilterConfig) -> None:
        self.joint = joint
        self.map = joint_map
        self.can_id = joint_map.can_id
        self.offset = offset
        # Prebuilt messages: the passive command never changes.
        self.command = to_message(protocol.command_frame(self.can_id, ZERO_COMMAND).frame)
        self.enter = [to_message(f) for f in protocol.enable_frames(self.can_id)]
        self.exit = [to_message(f) for f in protocol.disable_frames(self.can_id)]
        self.unwrapper = PositionUnwrapper.from_spec(joint_map.spec)
        self.estimator = VelocityEstimator(config)
        self.last_reply = -math.inf
        self.last_enter = -math.inf
        self.last_error: int | None = None
        self.replies = 0
        self.faults = 0


class PassiveMasterReader:
    """Reads the master leg's joints from motors held in passive MIT mode.

    Call `start` once, then every cycle `poll`, `command`, `read`; `stop` on every exit path
    (idempotent) takes the motors out of motor mode. Times are seconds on the clock of the bus's
    frame timestamps (``time.time()`` for python-can), passed in so tests can drive time.
    """

    def __init__(self, bus: can.BusABC, protocol: MotorProtocol,
                 maps: Mapping[str, JointMotorMap], offsets: Mapping[str, float],
                 config: VelocityFilterConfig, *, reenter_interval_s: float = 0.1) -> None:
        if sorted(maps) != sorted(JOINT_NAMES):
            raise ValueError(f"maps must cover {list(JOINT_NAMES)}, got {sorted(maps)}")
        if not reenter_interval_s > 0:
            raise ValueError(f"reenter_interval_s must be > 0, got {reenter_interval_s}")
        self._bus = bus
        self._protocol = protocol
        self._config = config
        self._reenter = reenter_interval_s
        self._motors = tuple(_Motor(j, maps[j], protocol, float(offsets.get(j, 0.0)), config)
                             for j in JOINT_NAMES)
        self._by_id = {m.can_id: m for m in self._motors}
        self._started = False
        self._stopped = False
        self.send_errors = 0
        self.foreign_frames = 0
        self.last_send_error = ""

    @property
    def motors(self) -> dict[str, JointMotorMap]:
        """Joint → the map used for the master motor."""
        return {m.joint: m.map for m in self._motors}

    def _send(self, msg: can.Message) -> None:
        try:
            self._bus.send(msg)
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            self.last_send_error = str(exc)

    def start(self, now: float) -> None:
        """Enter motor mode on every motor (zero gains follow in `command`, so nothing kicks)."""
        self._started = True
        for m in self._motors:
            for msg in m.enter:
                self._send(msg)
            m.last_enter = now

    def poll(self, now: float) -> int:
        """Read the replies waiting on the bus; returns how many motor replies were decoded."""
        return drain(self._bus, lambda msg: self._on_frame(msg, now),
                     limit=_MAX_FRAMES_PER_POLL, recv_errors=(can.CanError, OSError))

    def _on_frame(self, msg: can.Message, now: float) -> bool:
        """Decode one received frame; True if it was a reply of one of the master's motors."""
        if msg.is_error_frame or msg.is_remote_frame:
            return False
        fb = self._protocol.parse_feedback(msg.arbitration_id, msg.data, msg.is_extended_id)
        m = self._by_id.get(fb.motor_id) if fb is not None else None
        if fb is None or m is None:
            self.foreign_frames += 1
            return False
        stamp = msg.timestamp
        if not stamp or abs(stamp - now) > _MAX_STAMP_SKEW_S:
            stamp = now
        m.replies += 1
        m.last_error = fb.error_code
        if fb.severity is Severity.FATAL:
            # Encoder fault, over-current...: the reported position cannot be trusted.
            m.faults += 1
            m.estimator.update(math.nan, stamp)
            return True
        if stamp - m.last_reply > self._config.timeout_s:
            m.unwrapper.reset()  # a lost motor: forget the turn count with the history
        m.last_reply = max(m.last_reply, stamp)
        q, _, _ = motor_to_joint_state(
            m.map, _Position(m.unwrapper.update(fb.position), fb.velocity, fb.torque))
        m.estimator.update(q + m.offset, stamp)
        return True

    def command(self, now: float) -> None:
        """The passive command to every motor; *enter* again to motors that fell silent."""
        timeout = self._config.timeout_s
        for m in self._motors:
            if now - m.last_reply > timeout and now - m.last_enter >= self._reenter:
                for msg in m.enter:
                    self._send(msg)
                m.last_enter = now
            self._send(m.command)

    def read(self, now: float) -> MasterReading:
        """Newest joint positions and filtered velocities; valid only when both are fresh."""
        k = self._motors[0].estimator.estimate(now)
        a = self._motors[1].estimator.estimate(now)
        return MasterReading((k.position, a.position), (k.velocity, a.velocity),
                             k.valid and a.valid, (k.valid, a.valid))

    def silent(self, now: float) -> list[str]:
        """One line per motor without a fresh reply, naming joint, id and what to check."""
        out = []
        for m in self._motors:
            if now - m.last_reply > self._config.timeout_s:
                since = ("never replied" if m.last_reply == -math.inf
                         else f"silent for {now - m.last_reply:.2f} s")
                out.append(f"{m.joint} (id {m.can_id}) {since} after enter motor mode: check "
                           "power, wiring, MIT mode and firmware")
        return out

    def stats(self) -> dict[str, str]:
        """Counters for diagnostics."""
        out = {"send_errors": str(self.send_errors), "foreign_frames": str(self.foreign_frames)}
        for m in self._motors:
            e = m.estimator
            out[f"{m.joint}.can_id"] = str(m.can_id)
            out[f"{m.joint}.replies"] = str(m.replies)
            out[f"{m.joint}.faults"] = str(m.faults)
            out[f"{m.joint}.error_code"] = "n/a" if m.last_error is None else str(m.last_error)
            out[f"{m.joint}.restarts"] = str(e.restarts)
        if self.last_send_error:
            out["last_send_error"] = self.last_send_error
        return out

    def stop(self) -> None:
        """Exit motor mode on every motor (torque-free and silent); safe to call twice."""
        if self._stopped or not self._started:
            self._stopped = True
            return
        self._stopped = True
        for m in self._motors:
            for msg in m.exit:
                self._send(msg)

    def __enter__(self) -> PassiveMasterReader:
        return self

    def __exit__(self, *exc_info: object) -> None:
        """`stop` on every way out of the block. The bus stays open: it belongs to the caller
        (the master_leg node opens it and may share it).
        """
        self.stop()
