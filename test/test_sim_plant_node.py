"""sim_plant as a process: CAN replies over udp_multicast, topics and dynamic faults over DDS.

Run inside an isolated network namespace (multicast and DDS discovery must not leave the box):
``scripts/in-netns.sh python -m pytest -q test/test_sim_plant_node.py``.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from rosproc import PATIENTS, ROOT, Probe, wait_for

pytestmark = [
    pytest.mark.netns,
    pytest.mark.ros,
    pytest.mark.skipif(os.environ.get("EXO_IN_NETNS") != "1",
                       reason="needs an isolated network namespace: scripts/in-netns.sh"),
]

GROUP = "239.74.163.2"
DOMAIN = 40 + os.getpid() % 50
PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"


def start_node(log: Path, *ros_args: str) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), PYTHONUNBUFFERED="1",
               RCUTILS_COLORIZED_OUTPUT="0", OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH"))
                                          if p))
    return subprocess.Popen(
        [sys.executable, "-m", "exo_ros.nodes.sim_plant", "--ros-args", *ros_args],
        stdout=log.open("w"), stderr=subprocess.STDOUT, cwd=ROOT, env=env)


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT) -> int | None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            return None
    return proc.returncode


class HostBus:
    """The test as the CAN host on the node's udp_multicast group."""

    def __init__(self) -> None:
        from exo_ros.calibration import load_device_file
        from exo_ros.canbus.bus import open_bus
        from exo_ros.canbus.protocol import AkMitProtocol

        self.device = load_device_file(ROOT / "config" / "exoskeleton.yaml")
        self.proto = AkMitProtocol({m.can_id: m.spec for m in self.device.motors.values()})
        self.bus = open_bus("udp_multicast", GROUP)

    def enter(self, motor_id: int) -> None:
        from exo_ros.canbus.protocol import to_message

        self.bus.send(to_message(self.proto.enable_frames(motor_id)[0]))

    def replies(self, seconds: float) -> list[Any]:
        """Feedback received within ``seconds`` (udp_multicast echoes our own frames: skipped)."""
        out = []
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=left)
            if msg is None or msg.arbitration_id != self.proto.master_id:
                continue
            fb = self.proto.parse_feedback(msg.arbitration_id, msg.data, msg.is_extended_id)
            if fb is not None:
                out.append(fb)
        return out

    def drain(self) -> None:
        """Drop frames already queued: a late reply to an earlier ENTER is not this one's."""
        while self.bus.recv(timeout=0.0) is not None:
            pass

    def ask(self, motor_id: int, seconds: float = 0.3) -> list[Any]:
        self.drain()
        self.enter(motor_id)
        return [fb for fb in self.replies(seconds) if fb.motor_id == motor_id]

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def host() -> Iterator[HostBus]:
    pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")
    h = HostBus()
    yield h
    h.close()


def test_node_replies_publishes_and_takes_faults_at_run_time(tmp_path, host) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from exo_ros.nodes.qos import STATE_QOS

    proc = start_node(tmp_path / "sim_plant.log", "-p", "bus.interface:=udp_multicast",
                      "-p", f"bus.channel:={GROUP}", "-p", f"patient_file:={PATIENT}",
                      "-p", "fault.ankle.temperature_c:=55.0")
    probe = Probe(DOMAIN, "sim_plant_probe")
    try:
        probe.subscribe("/sim/joint_states", JointState, STATE_QOS)
        probe.subscribe("/diagnostics", DiagnosticArray, 10)

        def knee_reply() -> list[Any]:
            assert proc.poll() is None, (tmp_path / "sim_plant.log").read_text()
            return host.ask(1, 0.2)

        # While the node starts, ENTERs sent by earlier polls may be answered together with
        # this one: the newest reply is the one under test.
        fb = wait_for(knee_reply, 20.0, "a reply from motor 1 after ENTER")[-1]
        # The default pose is the zero-torque rest with the anatomical stops: the relaxed foot
        # on its stop (about −43°, not the paper's free foot at −90°), the knee a little past
        # 90° so that the leg's centre of mass hangs below it.
        from exo_ros.nodes.sim_plant import PASSIVE_RANGE
        from exo_ros.patient import load_patient_file
        from exo_ros.sim.plant import rest_pose

        hanging, rest_ankle = rest_pose(load_patient_file(PATIENT).joint_space_leg(),
                                        PASSIVE_RANGE)
        assert math.radians(90) < hanging < math.radians(100)
        assert PASSIVE_RANGE["ankle"][0] - math.radians(3) < rest_ankle < PASSIVE_RANGE["ankle"][0]
        assert fb.position == pytest.approx(hanging, abs=1e-3) and fb.error_code == 0
        (ankle,) = host.ask(2)
        assert ankle.temperature_c == 55.0
        assert ankle.position == pytest.approx(rest_ankle, abs=1e-3)

        states = wait_for(lambda: probe.received("/sim/joint_states"), 10.0, "/sim/joint_states")
        js = states[-1]
        assert list(js.name) == ["knee", "ankle"]
        assert js.position[0] == pytest.approx(hanging, abs=1e-3)
        assert js.header.stamp.sec > 0

        results = probe.set_parameters("sim_plant", **{"fault.knee.drop_replies": True})
        assert results[0].successful, results[0].reason
        assert host.ask(1) == []  # applied at once: the motor obeys but never answers
        assert len(host.ask(2)) == 1
        refused = probe.set_parameters("sim_plant", **{"fault.knee.error_code": 300})
        assert not refused[0].successful
        fixed = probe.set_parameters("sim_plant", **{"plant.mass_scale": 1.5})
        assert not fixed[0].successful and "read-only" in fixed[0].reason
        probe.set_parameters("sim_plant", **{"fault.knee.drop_replies": False,
                                             "fault.knee.error_code": 5})
        (fb,) = host.ask(1)
        assert fb.error_code == 5

        def diag() -> dict[str, dict[str, str]]:
            for array in reversed(probe.received("/diagnostics")):
                named = {s.name: {kv.key: kv.value for kv in s.values} for s in array.status}
                if "error_code=5" in named.get("sim_plant: knee motor", {}).get(
                        "active_faults", ""):
                    return named
            return {}

        named = wait_for(diag, 5.0, "/diagnostics with the knee fault")
        timing, bus = named["sim_plant: timing"], named["sim_plant: bus"]
        assert float(timing["step_rate_hz"]) > 0 and int(timing["steps"]) > 0
        assert int(bus["tx"]) >= 3 and int(bus["dropped"]) == 1  # the ENTER while dropping
        assert int(bus["host_bound"]) >= 1  # udp_multicast loops our own replies back
        assert "temperature_c=55.0" in named["sim_plant: ankle motor"]["active_faults"]
    finally:
        probe.close()
        code = stop(proc)
    log = (tmp_path / "sim_plant.log").read_text()
    assert code == 0, log
    assert "Traceback" not in log


def test_a_held_off_loop_is_reported_as_the_longest_gap_between_ticks(tmp_path) -> None:
    """The plant stands in for the motors: a stall of its loop silences them for a driver's
    reply watchdog, so its timing status says how long the loop was held off (a SIGSTOP of
    0.4 s from outside here), window by window."""
    from diagnostic_msgs.msg import DiagnosticArray

    proc = start_node(tmp_path / "sim_plant.log", "-p", "bus.interface:=udp_multicast",
                      "-p", f"bus.channel:={GROUP}", "-p", f"patient_file:={PATIENT}")
    probe = Probe(DOMAIN, "sim_plant_probe")
    held = 0.4
    try:
        probe.subscribe("/diagnostics", DiagnosticArray, 10)

        def gaps(since: float = 0.0) -> list[float]:
            assert proc.poll() is None, (tmp_path / "sim_plant.log").read_text()
            return [float(kv.value) / 1e3 for array in probe.received("/diagnostics", since=since)
                    for st in array.status if st.name == "sim_plant: timing"
                    for kv in st.values if kv.key == "tick_gap_max_ms"]

        wait_for(lambda: len(gaps()) >= 2, 20.0, "two timing windows")
        before = gaps()[1:]  # the first window holds the node's start
        stopped = time.monotonic()
        proc.send_signal(signal.SIGSTOP)
        time.sleep(held)
        proc.send_signal(signal.SIGCONT)
        after = wait_for(lambda: [g for g in gaps(stopped) if g >= held], 5.0,
                         "a window with the hold-off")
        assert after[0] < held + 0.2, after  # the hold-off, not the time since the start
        assert all(0.0 < g < held for g in before), before  # a running loop is not held off
    finally:
        probe.close()
        code = stop(proc)
    assert code == 0, (tmp_path / "sim_plant.log").read_text()


@pytest.mark.parametrize(("case", "expected"), [
    ("mass", "patient.mass_kg"),
    ("type", "rate_hz"),
    ("range", "plant.mass_scale"),
])
def test_bad_configuration_exits_2_with_one_line(tmp_path, case, expected) -> None:
    patient = PATIENT
    extra: list[str] = []
    if case == "mass":
        patient = tmp_path / "bad.yaml"
        patient.write_text(PATIENT.read_text().replace("mass_kg: 65.0", "mass_kg: 5.0"))
    elif case == "type":
        extra = ["-p", "rate_hz:=fast"]
    else:
        extra = ["-p", "plant.mass_scale:=3.0"]
    proc = start_node(tmp_path / "bad.log", "-p", "bus.interface:=virtual",
                      "-p", "bus.channel:=unused", "-p", f"patient_file:={patient}", *extra)
    try:
        code = proc.wait(30)
    finally:
        stop(proc)
    log = (tmp_path / "bad.log").read_text()
    assert code == 2, log
    assert expected in log and "Traceback" not in log
    assert len(log.strip().splitlines()) == 1, log


@pytest.mark.parametrize(("interface", "channel", "simulated"), [
    ("virtual", "any", True), ("udp_multicast", "239.74.163.2", True),
    ("socketcan", "vcan0", True), ("socketcan", "vcan_test", True),
    ("socketcan", "can0", False), ("socketcan", "can1", False), ("pcan", "PCAN_USBBUS1", False),
])
def test_only_simulated_buses_are_accepted_by_default(interface, channel, simulated) -> None:
    from exo_ros.nodes.sim_plant import is_simulated_bus

    assert is_simulated_bus(interface, channel) is simulated


@pytest.mark.parametrize("allow", [False, True])
def test_a_real_bus_is_refused_unless_allowed(tmp_path, allow) -> None:
    """The device file's default bus is socketcan:can0: the plant would answer as the motors."""
    extra = ["-p", "allow_real_bus:=true"] if allow else []
    proc = start_node(tmp_path / "real.log", "-p", f"patient_file:={PATIENT}", *extra)
    try:
        code = proc.wait(30)
    finally:
        stop(proc)
    log = (tmp_path / "real.log").read_text()
    assert code == 2 and "Traceback" not in log, log
    refused = "bus socketcan:can0 may carry real motors" in log
    assert refused is not allow, log  # allowed: it tries to open can0 (not on this host)
