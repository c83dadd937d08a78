"""Host CPU per bus cycle at 500 Hz: CiA 402 drives (CANopen PDOs) against AK motors (MIT).

    python bench/bench_cia402.py            # Markdown table
    python bench/bench_cia402.py --json     # machine-readable
    python bench/bench_cia402.py --quick    # smoke run

One `MotorDriver.cycle()` (read the replies, the watchdogs and fault checks, one command per
joint) for the shipped knee and ankle, with the same commands, on a replay bus: every command
is answered at once with the frames the motor would send (AK: one MIT reply; CiA 402: TPDO1 +
TPDO2 after the SYNC, and the drives' heartbeats every 50 ms of the cycle clock), pre-built, so
only the host's side is measured (driver, protocol, joint map, python-can messages). The clock
advances 2 ms per cycle (500 Hz) without sleeping. Both protocols run round-robin in the same
run; the number to read is the ratio, the µs are for information (a shared machine is noisy).
"""

from __future__ import annotations

import argparse
import collections
import json
import platform
import struct
import sys
import time
from typing import Any

import _common  # noqa: F401 - sys.path: exo_ros of this checkout
import can

from exo_ros.canbus.ak_mit import MitReply, encode_reply
from exo_ros.canbus.cia402 import Cia402Protocol
from exo_ros.canbus.driver import DriverConfig, DriverState, MotorDriver
from exo_ros.device import config_path, read_device_file

PERIOD = 0.002  # 500 Hz
SW_OPERATION_ENABLED = 0x0237


class Clock:
    """The cycle clock: exactly 2 ms per cycle."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class ReplayBus(can.BusABC):
    """Answers each command frame with pre-built replies (no emulator on the measured path)."""

    def __init__(self, answers: dict[int, list[can.Message]], clock: Clock,
                 periodic: list[can.Message] | None = None) -> None:
        super().__init__(channel="replay")
        self.answers = answers
        self.clock = clock
        self.periodic = periodic or []
        self._next_periodic = 0.0
        self._out: collections.deque[can.Message] = collections.deque()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        replies = self.answers.get(msg.arbitration_id)
        if replies:
            self._out.extend(replies)
        if self.periodic and self.clock.t >= self._next_periodic:
            self._next_periodic = self.clock.t + 0.05
            self._out.extend(self.periodic)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self._out.popleft() if self._out else None), False


def ak_rig(clock: Clock) -> MotorDriver:
    device = read_device_file(config_path("exoskeleton.yaml"))
    answers = {}
    for m in device.motors.values():
        data = encode_reply(MitReply(m.can_id, 0.2, 0.0, 0.0, 25.0, 0), m.spec)
        answers[m.can_id] = [can.Message(arbitration_id=0, data=data, is_extended_id=False)]
    return MotorDriver(ReplayBus(answers, clock), device.motors, clock=clock,
                       config=DriverConfig(ramp_time=0.05))


def cia402_rig(clock: Clock) -> MotorDriver:
    device = read_device_file(config_path("exoskeleton_cia402.yaml"))
    sync = []
    heartbeats = []
    for m in device.motors.values():
        counts = round(0.2 * m.spec.counts_per_rad)
        sync += [can.Message(arbitration_id=0x180 + m.can_id,
                             data=struct.pack("<Hi", SW_OPERATION_ENABLED, counts),
                             is_extended_id=False),
                 can.Message(arbitration_id=0x280 + m.can_id, data=struct.pack("<ih", 0, 0),
                             is_extended_id=False)]
        heartbeats.append(can.Message(arbitration_id=0x700 + m.can_id, data=b"\x05",
                                      is_extended_id=False))
    protocol = Cia402Protocol({m.can_id: m.spec for m in device.motors.values()})
    for m in device.motors.values():
        protocol.set_max_torque(m.can_id, m.torque_limit)
        protocol.mark_configured(m.can_id, clock())
    return MotorDriver(ReplayBus({0x080: sync}, clock, heartbeats), device.motors,
                       protocol=protocol, clock=clock, config=DriverConfig(ramp_time=0.05))


def enable(driver: MotorDriver, clock: Clock) -> None:
    driver.poll()
    if isinstance(driver.protocol, Cia402Protocol):
        driver.write()  # a first SYNC: the drives' statuswords (OPERATION ENABLED)
        driver.poll()
    driver.enable()
    assert driver.state is DriverState.ENABLED, driver.fault_detail


def run(driver: MotorDriver, clock: Clock, cycles: int) -> float:
    """CPU seconds for `cycles` cycles (commands set at the cycle clock, as can_driver does)."""
    start = time.process_time()
    for i in range(cycles):
        effort = 2.0 if i & 64 else -2.0
        driver.set_command("knee", effort, velocity=0.0)
        driver.set_command("ankle", -effort, velocity=0.0)
        driver.cycle()
        clock.t += PERIOD
    cpu = time.process_time() - start
    assert driver.state is DriverState.ENABLED and driver.fault is None, driver.fault_detail
    return cpu


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--quick", action="store_true", help="smoke run (fewer cycles)")
    args = parser.parse_args(argv)
    cycles, repeats = (500, 2) if args.quick else (5000, 7)
    rigs: dict[str, tuple[MotorDriver, Clock]] = {}
    for name, build in (("ak_mit", ak_rig), ("cia402", cia402_rig)):
        clock = Clock()
        driver = build(clock)
        enable(driver, clock)
        run(driver, clock, 100)  # warm-up: past the ramp
        rigs[name] = (driver, clock)
    best = dict.fromkeys(rigs, float("inf"))
    frames: dict[str, float] = {}
    for _ in range(repeats):  # round-robin: both see the same machine
        for name, (driver, clock) in rigs.items():
            sent = sum(st.sent for st in driver.status.values())
            best[name] = min(best[name], run(driver, clock, cycles) / cycles)
            frames[name] = (sum(st.sent for st in driver.status.values()) - sent) / cycles
    result: dict[str, Any] = {
        "rate_hz": 1.0 / PERIOD, "cycles": cycles, "repeats": repeats,
        "us_per_cycle": {k: v * 1e6 for k, v in best.items()},
        "ratio_cia402_to_ak": best["cia402"] / best["ak_mit"],
        "budget_at_500hz": {k: v / PERIOD for k, v in best.items()},
        "motor_frames_per_cycle": frames,
        "python": platform.python_version(), "machine": platform.machine()}
    for driver, _ in rigs.values():
        driver.close()
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print("| protocol | CPU per cycle (µs) | share of a 2 ms cycle | ratio to AK |")
    print("| --- | ---: | ---: | ---: |")
    for name in rigs:
        us = result["us_per_cycle"][name]
        print(f"| {name} | {us:.1f} | {result['budget_at_500hz'][name]:.1%} | "
              f"{best[name] / best['ak_mit']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
