"""The four-process simulated suite (launch/sim.launch.py's nodes) on vcan0 in the qemu VM.

Runs ``guest_sim_session.py``: sim_plant, can_driver, exo_controller and master_leg as
separate processes on socketcan/vcan0, at rates the emulated guest can hold (controller and
driver 20 Hz, plant 50 Hz, master 10 Hz). The controller runs in GRAVITY mode: the emulated
CPU gives the chain 5–28 Hz of its nominal rates with 100–650 ms stalls, too little for a
closed loop that follows a 0.5 Hz sine (it latched RANGE in every run, before this session's
changes too), so here every hop on real SocketCAN is checked, and following is checked on the
host (test_suite_session.py). The knee motor speaks the legacy MIT framing and the ankle the V3
firmware's (plant and driver alike), so both framings and both kinds of kernel id filter are on
the real bus in one session. About 3 min per boot on the 2-core host.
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


def test_four_nodes_carry_the_leg_on_socketcan(exo_vm: ModuleType) -> None:
    """All four nodes run; over ~10 s in gravity mode the leg rests (span < 10°, no
    controller fault), the foot's weight is commanded (> 0.3 N·m) and the plant's motor
    reports that torque back through can_driver (within 0.5 N·m) — the ankle's in V3
    frames, the knee's in legacy ones —, and no driver fault."""
    res = exo_vm.run_in_vm(f"{sys.executable} {GUEST}", timeout_s=900, cwd=str(ROOT),
                           env=exo_vm.venv_env(ROS_DOMAIN_ID="43"))
    lines = [ln for ln in res.output.splitlines() if ln.startswith("EXO_RESULT ")]
    assert lines, res.output[-6000:]
    result = json.loads(lines[-1].removeprefix("EXO_RESULT "))
    print(json.dumps({k: result["data"].get(k) for k in ("tracking", "slave_span_deg",
                                                         "start_to_control_s")}))
    assert result["failed"] == [], json.dumps(result, indent=1)[:8000]
    assert res.returncode == 0
