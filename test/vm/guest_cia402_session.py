"""Guest session: MotorDriver on two emulated CiA 402 drives over real SocketCAN (vcan0).

Runs inside the qemu guest (``python test/vm/guest_cia402_session.py OUTDIR``). The drives
(`exo_ros.sim.cia402_drive`, canopen's LocalNode) answer on one socketcan socket, the driver
talks on another, and ``candump -L vcan0`` records the wire for the host to decode. One run:
configure over SDO, the power-up to OPERATION ENABLED, a torque that reaches the drive, an EMCY
that latches and takes every drive out with zero torque, a fault reset only on request, and a
clean close. The guest is emulated (Python ~15x slower than the host): the driver cycles at
20 Hz and every CANopen watchdog is at its most generous, so every check is functional.
Prints one ``EXO_RESULT {json}`` line; exit status 1 if a check failed.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import can

from exo_ros.canbus.cia402 import Cia402Protocol, Cia402Timing, cia402_spec
from exo_ros.canbus.driver import DriverConfig, DriverFault, DriverState, MotorDriver
from exo_ros.canbus.joint_map import JointMotorMap
from exo_ros.sim.cia402_drive import (
    SW_OPERATION_ENABLED,
    Cia402DriveEmulator,
    DriveResponder,
)

PERIOD = 0.05  # s: the driver's cycle in the emulated guest
RATED = 10.0  # N·m, each drive's 0x6076
#: The watchdogs at their most generous: the emulated guest stalls for hundreds of ms.
TIMING = Cia402Timing(drive_heartbeat_ms=200, drive_heartbeat_timeout_ms=5000,
                      host_heartbeat_ms=100, host_timeout_ms=5000)


def socketcan() -> can.BusABC:
    return can.Bus(interface="socketcan", channel="vcan0")


def wait(predicate: Any, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return bool(predicate())


def main(out: Path) -> int:
    checks: dict[str, dict[str, Any]] = {}

    def check(name: str, ok: bool, **details: Any) -> None:
        checks[name] = {"ok": bool(ok), **details}

    with (out / "candump.log").open("w") as capture:  # the child keeps its own copy
        dump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=capture,
                                stderr=subprocess.DEVNULL)
    time.sleep(0.5)  # candump's socket bound before the first frame
    drives = {1: Cia402DriveEmulator(1), 2: Cia402DriveEmulator(2)}
    for d in drives.values():
        d.node.sdo[0x6076].raw = 10000  # the drive's own motor data: 10 N·m rated (mN·m)
    responder = DriveResponder(socketcan(), drives.values(), tick=0.01)
    spec = cia402_spec(rated_torque_nm=RATED, peak_torque_nm=30.0)
    motors = {
        "knee": JointMotorMap(joint="knee", can_id=1, spec=spec, torque_limit=20.0,
                              position_range=(-1.0, 2.5)),
        "ankle": JointMotorMap(joint="ankle", can_id=2, spec=spec, torque_limit=10.0,
                               position_range=(-1.5, 1.5)),
    }
    bus = socketcan()
    driver = MotorDriver(bus, motors, protocol=Cia402Protocol({1: spec, 2: spec}, timing=TIMING),
                         config=DriverConfig(reply_timeout=1.0, command_timeout=1.0,
                                             ramp_time=0.2))

    def run(seconds: float, efforts: dict[str, float]) -> None:
        for _ in range(round(seconds / PERIOD)):
            for joint, effort in efforts.items():
                driver.set_command(joint, effort)
            driver.cycle()
            time.sleep(PERIOD)

    try:
        info = driver.check_motors()
        check("configured_over_sdo", set(info) == {"knee", "ankle"}
              and all(d.operational and d.node.sdo[0x6060].raw == 10 for d in drives.values()),
              info=sorted(info))
        driver.enable()
        check("operation_enabled", driver.state is DriverState.ENABLED and all(
            d.statusword == SW_OPERATION_ENABLED for d in drives.values()),
              statuswords=[hex(d.statusword) for d in drives.values()])
        run(1.0, {"knee": 4.0, "ankle": -3.0})
        ok = wait(lambda: abs(drives[1].torque() - 4.0) < 0.02
                  and abs(drives[2].torque() + 3.0) < 0.02, 2.0)
        check("torque_reaches_the_drives", ok and driver.fault is None,
              torques=[drives[1].torque(), drives[2].torque()], fault=str(driver.fault))
        check("replies_read", driver.status["knee"].received > 5,
              received=driver.status["knee"].received)
        responder.inject(lambda: drives[2].send_emcy(0x4310))  # excess temperature
        deadline = time.monotonic() + 5.0
        while driver.fault is None and time.monotonic() < deadline:
            run(PERIOD, {"knee": 4.0, "ankle": -3.0})
        run(0.5, {"knee": 4.0, "ankle": -3.0})  # commands keep coming: latched
        out_of_service = wait(lambda: all(d.torque() == 0.0 and d.statusword !=
                                          SW_OPERATION_ENABLED for d in drives.values()), 3.0)
        check("emcy_latches_every_drive_out", driver.fault is DriverFault.DRIVE_EMCY
              and driver.state is DriverState.FAULT and out_of_service,
              fault=str(driver.fault), detail=driver.fault_detail,
              torques=[d.torque() for d in drives.values()])
        reset_before = sum(cw & 0x80 != 0 for d in drives.values() for cw in d.controlwords)
        check("no_fault_reset_unasked", reset_before == 0, resets=reset_before)
    except Exception:  # a check that could not run is a failed check, with its traceback
        check("session_ran", False, traceback=traceback.format_exc()[-3000:])
    finally:
        driver.close()
        responder.close()
        bus.shutdown()
        time.sleep(0.5)
        dump.terminate()
        dump.wait(10)
    failed = [n for n, c in checks.items() if not c["ok"]]
    print("EXO_RESULT " + json.dumps({"checks": checks, "failed": failed}))
    return 1 if failed else 0


if __name__ == "__main__":
    target = Path(sys.argv[1])
    target.mkdir(parents=True, exist_ok=True)
    assert shutil.which("candump"), "can-utils missing in the guest"
    sys.exit(main(target))
