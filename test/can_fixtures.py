"""Emulated AK motors answering on a python-can virtual bus (test_canbus_driver, test_exo_can)."""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping

import can

from exo_ros.canbus.ak_mit import MitCommand, decode_command
from exo_ros.canbus.emulator import AkMotorEmulator
from exo_ros.canbus.specs import MotorSpec


class EmulatedMotors:
    """Emulated motors answering on their own bus end, in a background thread.

    ``specs`` maps CAN id → motor spec. Every frame received is kept in ``received``; a motor
    answers standard-id frames to its id from ``positions[id]`` and ``velocities[id]`` (rad,
    rad/s). ``handled`` counts frames fully processed (reply sent): `wait_handled` lets a test
    with a fake clock step the driver in lock-step with the motors.
    """

    def __init__(self, channel: str, specs: Mapping[int, MotorSpec]) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.emulators = {i: AkMotorEmulator(i, s) for i, s in specs.items()}
        self.positions = dict.fromkeys(self.emulators, 0.0)
        self.velocities = dict.fromkeys(self.emulators, 0.0)
        self.received: list[can.Message] = []
        self.handled = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.001)
            if msg is None:
                continue
            self.received.append(msg)
            emu = self.emulators.get(msg.arbitration_id)
            if emu is not None and not msg.is_extended_id:
                emu.set_state(self.positions[msg.arbitration_id],
                              self.velocities[msg.arbitration_id])
                reply = emu.handle(bytes(msg.data), time.monotonic())
                if reply is not None:
                    self.bus.send(can.Message(arbitration_id=emu.reply_arbitration_id,
                                              data=reply, is_extended_id=False))
            self.handled += 1

    def wait_handled(self, count: int, timeout: float = 5.0) -> None:
        """Wait until ``count`` frames have been processed (their replies are on the bus)."""
        deadline = time.monotonic() + timeout
        while self.handled < count:
            if time.monotonic() > deadline:
                raise TimeoutError(f"emulated motors handled {self.handled} of {count} frames")
            time.sleep(0.0002)

    def commands_to(self, can_id: int, since: int = 0) -> list[MitCommand]:
        """Every MIT command (special frames left out) received for ``can_id`` from index
        ``since`` of `received` on, decoded."""
        spec = self.emulators[can_id].spec
        return [decode_command(bytes(m.data), spec) for m in self.received[since:]
                if m.arbitration_id == can_id and bytes(m.data[:7]) != b"\xff" * 7]

    def frames_to(self, can_id: int) -> list[bytes]:
        """The data of every frame received for ``can_id``."""
        return [bytes(m.data) for m in self.received if m.arbitration_id == can_id]

    def last_command(self, can_id: int) -> MitCommand | None:
        """The latest MIT command (not a special frame) received for ``can_id``, decoded."""
        for msg in reversed(self.received):
            if msg.arbitration_id == can_id and bytes(msg.data[:7]) != b"\xff" * 7:
                return decode_command(bytes(msg.data), self.emulators[can_id].spec)
        return None

    def close(self) -> None:
        """Stop answering and shut the bus end down."""
        self._stop.set()
        self._thread.join(1)
        self.bus.shutdown()


class FakeClock:
    """Monotonic fake time for MotorDriver(clock=...): `advance` moves it; each read adds 1 µs
    so that it strictly increases.
    """

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1e-6
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def knee_ankle_maps(knee_id: int = 1, ankle_id: int = 2) -> dict:
    """The shipped device's two motors (AK70-10 knee with its frame range, AK60-6 ankle)."""
    from exo_ros.canbus.joint_map import JointMotorMap

    return {
        "knee": JointMotorMap.from_model("AK70-10", joint="knee", can_id=knee_id,
                                         torque_limit=25.0, position_range=(-0.17, 2.79)),
        "ankle": JointMotorMap.from_model("AK60-6", joint="ankle", can_id=ankle_id,
                                          direction=-1, torque_limit=15.0),
    }
