"""`exo_sim`, the README's main job, run as a user runs it (a subprocess in the netns)."""

import json
import signal
import subprocess
import sys
import time

import pytest
from paths import PATIENTS, ROOT
from rosproc import fresh_domain, needs_netns

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]


def exo_sim(*args, **kwargs):
    env = {"ROS_DOMAIN_ID": str(fresh_domain()), "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": str(ROOT)}
    import os

    return subprocess.Popen([sys.executable, "-m", "exo_ros.cli.exo_sim", *args],
                            cwd=ROOT, env={**os.environ, **env}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kwargs)


def test_session_follows_records_and_reports(tmp_path):
    proc = exo_sim("--duration", "8", "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    assert "/8 s] follow" in out  # progress lines while it runs
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
    assert (tmp_path / "bag" / "patient.yaml").is_file()
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    report = (tmp_path / "report.md").read_text()
    assert "knee" in report and list(tmp_path.glob("*.png"))
    counts = metrics["topic_counts"]
    assert counts["/slave/joint_states"] > 1000 and counts["/master/joint_states"] > 1000
    knee = metrics["joints"]["knee"]
    assert knee["peak_torque"] <= knee["torque_limit"] + 1e-9
    assert f"report {tmp_path / 'report.md'}" in out


def test_ctrl_c_still_closes_the_bag_and_writes_the_report(tmp_path):
    proc = exo_sim("--duration", "60", "--out", str(tmp_path))
    time.sleep(12)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    assert "interrupted after" in out
    assert (tmp_path / "report.md").is_file()
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "bag"]) as reader:
        assert reader.message_count > 500


@pytest.mark.parametrize("args,needle", [
    (["--exercise", "no_such_exercise"], "no_such_exercise"),
    (["--duration", "0"], "--duration 0 outside [1, 3600] s"),
    (["--patient", str(PATIENTS / "missing.yaml")], "missing.yaml: cannot read"),
])
def test_bad_input_one_line_exit_2(tmp_path, args, needle):
    proc = exo_sim(*args, "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 2, out
    lines = [line for line in out.strip().splitlines() if line]
    assert len(lines) == 1 and needle in lines[0], out
