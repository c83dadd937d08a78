"""Bring-up checks of CiA 402 drives (`exo_can selftest` on a `protocol: cia402` device).

Per drive, no torque: the configuration the driver writes is accepted (mode supported 0x6502,
rated torque 0x6076 as the device file scales it, max torque 0x6072 written back, the PDO
mapping saved), the drive's heartbeat is present, its consumer of the host's heartbeat (0x1016)
is set, its state is not FAULT; with an operator moving the joint, the sign and the velocity
scaling (0x606C against d(0x6064)/dt). The same rows as the AK self-test
(`exo_ros.canbus.selftest.CheckResult`). The drives are left shut down and pre-operational.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

from exo_ros.canbus.cia402 import Cia402Protocol, State
from exo_ros.canbus.cia402_link import DriveConfigError, read_objects
from exo_ros.canbus.driver import DriverConfig, MotorDriver
from exo_ros.canbus.joint_map import JointMotorMap
from exo_ros.canbus.selftest import MOVE_INSTRUCTIONS, CheckResult, Mover, SelftestOptions, Verdict

if TYPE_CHECKING:
    import can

__all__ = ["CIA402_CHECKS", "run_cia402_selftest"]

#: The rows, in order; the configuration's come from what the SDO exchange refused.
CIA402_CHECKS = ("mode supported", "rated torque", "torque limit written back",
                 "PDO mapping accepted", "heartbeat present", "consumer timeout set", "state",
                 "sign and velocity")
#: Which configuration row a DriveConfigError's object belongs to.
_CONFIG_ROWS = (("0x6502", "mode supported"), ("0x6076", "rated torque"),
                ("0x6072", "torque limit written back"), ("PDO mapping", "PDO mapping accepted"))


def _cycle(driver: MotorDriver, seconds: float, period: float = 0.005) -> list[tuple[float, dict]]:
    """Cycle the (not enabled) driver: SYNC, heartbeat, the drives' TPDOs; the readings."""
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        readings = driver.cycle()
        samples.append((time.monotonic(), readings))
        time.sleep(period)
    return samples


def run_cia402_selftest(bus: can.BusABC, motors: Mapping[str, JointMotorMap],
                        protocol: Cia402Protocol, options: SelftestOptions | None = None, *,
                        mover: Mover | None = None, joints: Iterable[str] | None = None
                        ) -> list[CheckResult]:
    """Every check on every drive of ``joints`` (default all); the bus is the caller's."""
    options = options or SelftestOptions()
    wanted = list(motors if joints is None else joints)
    rows: list[CheckResult] = []

    def row(joint: str, check: str, verdict: Verdict, measured: str, action: str = "",
            value: float | None = None) -> None:
        rows.append(CheckResult(joint, motors[joint].can_id, check, verdict, measured, action,
                                value))

    driver = MotorDriver(bus, motors, protocol=protocol,
                         config=DriverConfig(reply_timeout=max(0.02, options.reply_timeout_s)))
    try:
        try:
            driver.check_motors()
        except DriveConfigError as exc:
            text = str(exc)
            for joint in wanted:
                named = f"node {motors[joint].can_id}:" in text
                failed = next((check for key, check in _CONFIG_ROWS if key in text),
                              CIA402_CHECKS[0])
                for check in CIA402_CHECKS:
                    if named and check == failed:
                        row(joint, check, Verdict.FAIL, text, "fix the drive's setting (vendor "
                            "tool) or the device file's value, then rerun")
                    else:
                        row(joint, check, Verdict.SKIP, "not reached: the configuration failed")
            return rows
        info = driver.drive_info
        for joint in wanted:
            node = motors[joint].can_id
            spec = protocol.spec(node)
            row(joint, "mode supported", Verdict.PASS, f"mode {spec.mode} (0x6502)")
            row(joint, "rated torque", Verdict.PASS,
                f"0x6076 = {info[node]['rated_torque_mnm']} mN·m", value=spec.rated_torque_nm)
            row(joint, "torque limit written back", Verdict.PASS,
                f"0x6072 = {info[node]['max_torque_permille']} ‰")
            row(joint, "PDO mapping accepted", Verdict.PASS, "RPDO1 0x6040+0x6071, TPDO1 "
                "0x6041+0x6064, TPDO2 0x606C+0x6077, on SYNC")
        _cycle(driver, 3.0 * protocol.timing.drive_heartbeat_ms / 1000.0)
        lost = {n for n, kind, _ in protocol.drive_faults(driver.clock()) if kind == "lost"}
        expected = (protocol.timing.host_node_id << 16) | protocol.timing.host_timeout_ms
        consumer = read_objects(bus, protocol, [(0x1016, 1)], options.reply_timeout_s)
        for joint in wanted:
            node = motors[joint].can_id
            if node in lost:
                row(joint, "heartbeat present", Verdict.FAIL, "no heartbeat within "
                    f"{protocol.timing.drive_heartbeat_timeout_ms} ms", "0x1017 not accepted?")
            else:
                row(joint, "heartbeat present", Verdict.PASS,
                    f"every {protocol.timing.drive_heartbeat_ms} ms (0x1017)")
            got = consumer.get(node, {}).get((0x1016, 1))
            if got == expected:
                row(joint, "consumer timeout set", Verdict.PASS, f"host node "
                    f"{protocol.timing.host_node_id}, {protocol.timing.host_timeout_ms} ms")
            else:
                row(joint, "consumer timeout set", Verdict.FAIL,
                    f"0x1016:1 reads {got!r}, expected 0x{expected:08X}",
                    "the drive does not watch the host: set 0x1016 with the vendor tool")
            state = protocol.state(node)
            sw = protocol.statusword(node)
            if sw is None or state in (State.FAULT, State.FAULT_REACTION_ACTIVE, State.UNKNOWN):
                row(joint, "state", Verdict.FAIL, f"statusword {sw!r}: {state.value}",
                    "clear the drive's fault (its EMCY / 0x603F names it)")
            else:
                row(joint, "state", Verdict.PASS, f"statusword 0x{sw:04X}: {state.value}")
        for joint in wanted:
            if mover is None:
                row(joint, "sign and velocity", Verdict.SKIP, "no operator (--no-input)")
                continue
            mover(joint, MOVE_INSTRUCTIONS.get(joint, "move the joint"))
            samples = _cycle(driver, options.move_s)
            pos = [(t, r[joint].position, r[joint].velocity) for t, r in samples
                   if r[joint].fresh and math.isfinite(r[joint].position)]
            if len(pos) < 10:
                row(joint, "sign and velocity", Verdict.FAIL, "too few readings", "check SYNC")
                continue
            travel = pos[-1][1] - pos[0][1]
            integral = sum(0.5 * (a[2] + b[2]) * (b[0] - a[0])
                           for a, b in itertools.pairwise(pos))
            ratio = travel / integral if integral else math.inf
            ok_sign = travel > 0.05
            ok_ratio = options.velocity_ratio_min <= ratio <= options.velocity_ratio_max
            verdict = Verdict.PASS if ok_sign and ok_ratio else Verdict.FAIL
            row(joint, "sign and velocity", verdict,
                f"moved {math.degrees(travel):+.1f}°, position/velocity ratio {ratio:.3g}",
                "" if verdict is Verdict.PASS else ("direction is inverted: set motors."
                f"{joint}.direction" if not ok_sign else f"velocity_units_per_rad_s of {joint} "
                "is off by the ratio"), value=ratio)
    finally:
        driver.close()
    return rows
