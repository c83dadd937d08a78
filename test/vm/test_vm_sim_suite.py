"""The four-process simulated suite (launch/sim.launch.py's nodes) on vcan0 in the qemu VM.

Runs ``guest_sim_session.py``: sim_plant, can_driver, exo_controller (follow) and master_leg
(knee_sine_20deg_0p5hz) as separate processes on socketcan/vcan0, at rates suited to the
emulated guest (controller and driver 50 Hz, plant 200 Hz); the slave knee must follow the
master's. About 80 s per boot on the 2-core host; measured knee RMS 5–7° after lag
compensation (a lag of at most 0.3 s: the loop delay, not half a period), correlation
0.93–0.97, with gains softened for the guest's ~50 ms loop delay (host sessions: ~2°).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

pytestmark = [
    pytest.mark.vcan, pytest.mark.slow,
]

ROOT = Path(__file__).resolve().parents[2]
GUEST = Path(__file__).with_name("guest_sim_session.py")


def test_slave_knee_follows_master(exo_vm: ModuleType) -> None:
    """All four nodes run; over ~10 s the slave knee follows the master's sine (±20° at
    0.5 Hz): RMS error < 12° and correlation > 0.9 at the best lag of at most 0.3 s (what the
    ~50 ms loop delay and the PD's phase lag explain; guest_sim_session.MAX_LAG_S), and no
    driver fault."""
    res = exo_vm.run_in_vm(f"{sys.executable} {GUEST}", timeout_s=900, cwd=str(ROOT),
                           env=exo_vm.venv_env(ROS_DOMAIN_ID="43"))
    lines = [ln for ln in res.output.splitlines() if ln.startswith("EXO_RESULT ")]
    assert lines, res.output[-6000:]
    result = json.loads(lines[-1].removeprefix("EXO_RESULT "))
    print(json.dumps({k: result["data"].get(k) for k in ("tracking", "slave_span_deg",
                                                         "start_to_control_s")}))
    assert result["failed"] == [], json.dumps(result, indent=1)[:8000]
    assert res.returncode == 0
