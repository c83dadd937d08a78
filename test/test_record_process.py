"""exo_record as a process over real DDS: clean stop, SIGKILL + recover, --duration.

Run inside an isolated network namespace (DDS discovery never leaves the host):

    cd /work/main && scripts/in-netns.sh python -m pytest -q test/test_record_process.py
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosproc import PATIENTS, ROOT, Probe, fresh_domain, needs_netns, wait_for

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

DOMAIN_ID = fresh_domain()
RATE = 200.0
PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"


def _env() -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID), PYTHONUNBUFFERED="1",
               RCUTILS_COLORIZED_OUTPUT="0")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


class Recorder:
    """`python -m exo_ros.cli.exo_record ...` with its output in a log file."""

    def __init__(self, tmp: Path, *args: str) -> None:
        self.log_path = tmp / "exo_record.log"
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", "exo_ros.cli.exo_record", *args],
                                     cwd=ROOT, env=_env(), stdout=self._log,
                                     stderr=subprocess.STDOUT)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, sig: int, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(5)
            self._log.close()


@pytest.fixture
def probe():
    p = Probe(DOMAIN_ID)
    yield p
    p.close()


def _publish(pubs, seconds: float, warm_up: float = 0.0) -> list[float]:
    """JointState on every publisher at RATE Hz, position[0] = index; returns publish times.

    During `warm_up` the index is -1: those messages only let discovery settle on both sides,
    so that the counted ones must all arrive.
    """
    from sensor_msgs.msg import JointState

    times = []
    t0 = time.monotonic()
    k = 0
    while (now := time.monotonic()) - t0 < seconds + warm_up:
        msg = JointState()
        msg.name = ["knee", "ankle"]
        index = len(times) if now - t0 >= warm_up else -1
        msg.position = [float(index), 0.0]
        for pub in pubs:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
            pub.publish(msg)
        if index >= 0:
            times.append(now)
        k += 1
        time.sleep(max(0.0, t0 + k / RATE - time.monotonic()))
    return times


def _wait_matched(pubs, recorder: Recorder) -> None:
    wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs) or
             recorder.proc.poll() is not None, 15.0, "exo_record to subscribe")
    assert recorder.proc.poll() is None, recorder.log()
    time.sleep(0.3)  # the recorder's side of discovery


def _read(bag: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn in reader.connections:
            out.setdefault(conn.topic, [])
        for conn, _, raw in reader.messages():
            out[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    return out


def test_sigint_closes_a_readable_bag_with_the_patient_file(tmp_path, probe):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    from exo_ros.nodes.qos import ESTOP_QOS

    estop = probe.publisher("/estop", Bool, ESTOP_QOS)
    estop.publish(Bool(data=True))  # latched before the recorder exists
    bag = tmp_path / "session"
    rec = Recorder(tmp_path, "--out", str(bag), "--patient", str(PATIENT), "--topics",
                   "/master/joint_states", "/slave/joint_states", "/estop")
    pubs = [probe.publisher("/master/joint_states", JointState),
            probe.publisher("/slave/joint_states", JointState)]
    _wait_matched(pubs, rec)
    sent = len(_publish(pubs, 2.0, warm_up=0.5))
    time.sleep(0.5)
    assert rec.stop(signal.SIGINT) == 0, rec.log()
    assert "exo_record: closed" in rec.log()
    messages = _read(bag)
    for topic in ("/master/joint_states", "/slave/joint_states"):
        got = [int(m.position[0]) for m in messages[topic] if m.position[0] >= 0]
        assert sent - 2 <= len(got) <= sent, (topic, len(got), sent)
        assert got == sorted(got) and got[-1] == sent - 1
    assert [m.data for m in messages["/estop"]] == [True]  # transient-local QoS adapted
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["session_0.mcap"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts == {t: len(m) for t, m in messages.items()}
    assert counts["/master/joint_states"] >= sent + 0.4 * RATE  # the warm-up was recorded
    estop_qos = next(t for t in info["topics_with_message_count"]
                     if t["topic_metadata"]["name"] == "/estop")["topic_metadata"]
    assert estop_qos["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert info["custom_data"]["exo_ros.state"] == "closed"
    assert info["custom_data"]["exo_ros.patient_id"] == "subject2"
    assert (bag / "patient.yaml").read_text() == PATIENT.read_text()


def test_sigkill_then_recover_keeps_all_but_the_last_second(tmp_path, probe):
    from sensor_msgs.msg import JointState

    bag = tmp_path / "killed"
    rec = Recorder(tmp_path, "--out", str(bag), "--topics", "/master/joint_states")
    pub = probe.publisher("/master/joint_states", JointState)
    _wait_matched([pub], rec)
    times = _publish([pub], 2.0, warm_up=0.5)  # killed ~2.5 s after publishing starts
    killed_at = time.monotonic()
    assert rec.stop(signal.SIGKILL) == -signal.SIGKILL
    recover = subprocess.run([sys.executable, "-m", "exo_ros.cli.exo_record", "--recover",
                              str(bag)], cwd=ROOT, env=_env(), capture_output=True, text=True,
                             timeout=30)
    assert recover.returncode == 0, recover.stderr
    assert "messages readable" in recover.stdout
    got = {int(m.position[0]) for m in _read(bag)["/master/joint_states"]}
    got.discard(-1)
    must = {k for k, t in enumerate(times) if t <= killed_at - 1.0}
    assert must and not must - got, f"missing {sorted(must - got)[:10]}"
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["custom_data"]["exo_ros.state"] == "recovered"
    assert info["message_count"] >= len(got)  # + the warm-up messages


def test_duration_stops_by_itself(tmp_path):
    bag = tmp_path / "timed"
    rec = Recorder(tmp_path, "--out", str(bag), "--duration", "1.0")
    t0 = time.monotonic()
    assert rec.proc.wait(20) == 0, rec.log()
    assert time.monotonic() - t0 < 10
    rec.stop(signal.SIGINT)
    assert "duration reached" in rec.log()
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert {t["topic_metadata"]["name"] for t in info["topics_with_message_count"]} == {
        "/master/joint_states", "/slave/joint_states", "/slave/joint_commands",
        "/sim/joint_states", "/slave/patient_effort", "/sim/patient_effort", "/diagnostics",
        "/estop", "/estop/sources"}
