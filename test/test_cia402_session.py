"""`exo_sim --protocol cia402`: a whole simulated session on CiA 402 drives follows the master.

The shortest session that shows it: can_driver configures the emulated drives over SDO,
enables them from their statusword, and the knee follows the master once engaged, within the
same bound as the AK session's test (test_exo_sim.py), with no fault.
"""

import json
import math

import pytest
from rosproc import needs_netns
from test_exo_sim import exo_sim

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]


def test_a_cia402_session_follows_the_master(tmp_path):
    proc = exo_sim("--protocol", "cia402", "--duration", "6", "--quiet", "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    assert "CiA 402 drives configured: node 1" in out and "node 2" in out, out
    assert "FAULT" not in out, out
    knee = json.loads((tmp_path / "metrics.json").read_text())["joints"]["knee"]
    assert knee["peak_torque"] <= knee["torque_limit"] + 1e-9
    # Ramp-in and the engagement from rest take ~3 s of the 6: following for the rest.
    assert knee["following_samples"] > 0.25 * knee["samples"], knee
    assert knee["following_rms_error"] < math.radians(5.0), knee
