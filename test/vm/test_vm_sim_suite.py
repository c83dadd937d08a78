"""The four-process simulated suite (launch/sim.launch.py's nodes) on vcan0 in the qemu VM.

Opt-in (``EXO_VM_SIM_SUITE=1``): four rclpy processes plus the probe take ~3 min per boot in
the emulated guest, which would push the VM part of the suite past its ~5 minute budget. On
the shared 2-core dev host it does not pass: the guest's 2 vCPUs are saturated (controller at
~5 Hz of 50, master samples late) and can_driver latches REPLY_TIMEOUT after its own start-up
stall (see test_vm_can_driver.py::test_no_fault_nobody_provoked).
Runs ``guest_sim_session.py``: sim_plant, can_driver, exo_controller (follow) and master_leg
(knee_sine_20deg_0p5hz) on socketcan/vcan0; the slave knee must follow the master's.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

pytestmark = [
    pytest.mark.vcan, pytest.mark.slow,
    pytest.mark.skipif(os.environ.get("EXO_VM_SIM_SUITE") != "1",
                       reason="opt-in: EXO_VM_SIM_SUITE=1 (minutes in the emulated guest)"),
]

ROOT = Path(__file__).resolve().parents[2]
GUEST = Path(__file__).with_name("guest_sim_session.py")


def test_slave_knee_follows_master(exo_vm: ModuleType) -> None:
    """All four nodes run; over ~10 s the slave knee follows the master's sine (±20° at
    0.5 Hz): lag-compensated RMS error < 15°, correlation > 0.8, and no driver fault."""
    res = exo_vm.run_in_vm(f"{sys.executable} {GUEST}", timeout_s=900, cwd=str(ROOT),
                           env=exo_vm.venv_env(ROS_DOMAIN_ID="43"))
    lines = [ln for ln in res.output.splitlines() if ln.startswith("EXO_RESULT ")]
    assert lines, res.output[-6000:]
    result = json.loads(lines[-1].removeprefix("EXO_RESULT "))
    assert result["failed"] == [], json.dumps(result, indent=1)[:8000]
    assert res.returncode == 0
