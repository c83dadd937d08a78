"""master_leg as a process: trajectory source and CAN source (emulated motors on udp_multicast).

Run inside an isolated network namespace (DDS discovery and multicast never leave the host):

    cd /work/main && scripts/in-netns.sh python -m pytest -q test/test_master_node.py
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from paths import ROOT
from rosproc import fresh_domain

pytestmark = [
    pytest.mark.netns,
    pytest.mark.ros,
    pytest.mark.slow,
    pytest.mark.skipif(os.environ.get("EXO_IN_NETNS") != "1",
                       reason="needs an isolated network namespace: run via scripts/in-netns.sh"),
]

DOMAIN_ID = fresh_domain()
PATIENT = "config/patients/subject2_65kg_170cm.yaml"
GROUP = "239.74.163.3"


def _env() -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID), PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


class NodeProcess:
    """master_leg in a subprocess; stopped with SIGINT (the path that exits motor mode)."""

    def __init__(self, tmp: Path, *params: str) -> None:
        args = [sys.executable, "-m", "exo_ros.nodes.master_leg", "--ros-args",
                "-p", f"patient_file:={PATIENT}"]
        for p in params:
            args += ["-p", p]
        self.out = tmp / "node.out"
        self.err = tmp / "node.err"
        with self.out.open("w") as out, self.err.open("w") as err:
            self.proc = subprocess.Popen(args, cwd=ROOT, env=_env(), stdout=out, stderr=err)

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                pytest.fail(f"master_leg ignored SIGINT: {self.logs()}")
        return self.proc.returncode

    def logs(self) -> str:
        return self.out.read_text() + self.err.read_text()


class Listener:
    """rclpy in the test process, on its own context: /master/joint_states and /diagnostics."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from exo_ros.nodes.qos import STATE_QOS

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=DOMAIN_ID)
        self.node = rclpy.create_node("master_leg_test", context=self.context)
        # (stamp s, receive time s, names, position, velocity, stamp ns)
        self.states: list[tuple[float, float, tuple, tuple, tuple, int]] = []
        self.diagnostics: list[dict[str, str]] = []
        self.node.create_subscription(JointState, "/master/joint_states", self._state, STATE_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._diag, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _state(self, msg) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.states.append((stamp, time.time(), tuple(msg.name), tuple(msg.position),
                            tuple(msg.velocity),
                            msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec))

    def _diag(self, msg) -> None:
        for status in msg.status:
            if status.name == "master_leg":
                values = {kv.key: kv.value for kv in status.values}
                values["_level"] = str(int.from_bytes(status.level, "little")
                                       if isinstance(status.level, bytes) else status.level)
                values["_message"] = status.message
                values["_rx"] = str(time.time())
                self.diagnostics.append(values)

    def spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
            if done():
                return True
        return False

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def listener() -> Iterator[Listener]:
    lis = Listener()
    yield lis
    lis.close()


def _run_to_failure(tmp: Path, *params: str) -> tuple[int, str]:
    node = NodeProcess(tmp, *params)
    try:
        rc = node.proc.wait(30)
    except subprocess.TimeoutExpired:
        node.stop()
        pytest.fail(f"master_leg did not stop on a bad configuration: {node.logs()}")
    return rc, node.err.read_text()


# ----- trajectory source ----------------------------------------------------------------------


def test_trajectory_source_publishes_the_exercise(tmp_path: Path, listener: Listener) -> None:
    from exo_ros.master.trajectory import load_exercise

    node = NodeProcess(tmp_path, "rom_scale:=0.5", "offset.knee:=0.1", "start_delay:=0.5")
    try:
        assert listener.spin_until(lambda: len(listener.states) > 0 and listener.diagnostics,
                                   30.0), node.logs()
        first_rx = listener.states[0][1]
        listener.spin_until(lambda: time.time() > first_rx + 3.5, 10.0)
    finally:
        rc = node.stop()
    assert rc == 0, node.logs()
    diag = listener.diagnostics[-1]
    assert diag["source"] == "trajectory"
    assert diag["exercise"] == "knee_sine_20deg_0p5hz"
    start_ns = int(diag["trajectory_start_ns"])
    delay = float(diag["start_delay_s"])
    exercise = load_exercise(ROOT / "config" / "exercises.yaml", "knee_sine_20deg_0p5hz")
    exercise = exercise.scaled(0.5, (0.1, 0.0))
    states = listener.states
    assert all(s[2] == ("knee", "ankle") for s in states)
    for *_, q, v, stamp_ns in states:
        expected = exercise.sample((stamp_ns - start_ns) * 1e-9 - delay)
        assert q == pytest.approx(expected.position, abs=1e-9)
        assert v == pytest.approx(expected.velocity, abs=1e-9)
    # It holds the start pose during the delay, then moves within the scaled range.
    knee = [s[3][0] for s in states]
    assert max(knee) - min(knee) > 0.05
    assert min(knee) >= math.radians(45 - 10) + 0.1 - 1e-9
    assert max(knee) <= math.radians(45 + 10) + 0.1 + 1e-9
    # Rate, loosely: a steady stream over a 2 s window of stamps.
    t0 = states[0][0] + 0.5
    in_window = [s for s in states if t0 <= s[0] < t0 + 2.0]
    # Publishes continuously; the achieved rate is measured in bench/ (a loaded shared machine
    # gives far less than 500 Hz, so the test only requires a steady stream).
    assert len(in_window) > 0.1 * 500 * 2.0, f"{len(in_window)} messages in 2 s"
    stamps = [s[0] for s in states]
    assert stamps == sorted(stamps)
    achieved = [float(d["achieved_rate_hz"]) for d in listener.diagnostics[1:]]
    print(f"\nachieved rate (node diagnostics): {achieved}; received in 2 s: {len(in_window)}")


@pytest.mark.parametrize(("param", "expected"), [
    ("exercise:=moonwalk", "exercises.yaml: exercise 'moonwalk' not found; the file has:"),
    ("rate_hz:=5000.0", "rate_hz out of range"),
    ("direction.knee:=0", "parameter direction.knee: must be 1 or -1, got 0"),
    ("source:=joystick", "parameter source: 'joystick' is not one of trajectory, can"),
])
def test_bad_configuration_stops_with_one_line(tmp_path: Path, param: str,
                                               expected: str) -> None:
    rc, err = _run_to_failure(tmp_path, param)
    assert rc == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("[FATAL] ") and expected in lines[0]


def test_exercise_outside_the_patients_limits_stops_with_one_line(tmp_path: Path) -> None:
    rc, err = _run_to_failure(tmp_path, "offset.knee:=-0.5")
    assert rc == 2
    assert "exercise knee_sine_20deg_0p5hz: knee reaches" in err
    assert "below min_position 0.0000 rad" in err and "subject2" in err
    assert "Traceback" not in err


# ----- CAN source -----------------------------------------------------------------------------


class Motors:
    """Two emulated AK motors answering on the udp_multicast bus, driven by a thread here."""

    def __init__(self, motion: Callable[[float], dict[int, tuple[float, float]]]) -> None:
        from exo_ros.calibration import load_device_file
        from exo_ros.canbus.bus import open_bus
        from exo_ros.canbus.emulator import AkMotorEmulator
        from exo_ros.device import config_path

        device = load_device_file(config_path("exoskeleton.yaml"))
        self.emus = {m.can_id: AkMotorEmulator(m.can_id, m.spec)
                     for m in device.motors.values()}
        self.motion = motion
        self.bus = open_bus("udp_multicast", GROUP)
        self.exits: list[int] = []
        self.frames = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        import can

        from exo_ros.canbus.ak_mit import SpecialFrame, parse_special

        while not self._stop.is_set():
            msg = self.bus.recv(0.01)
            if msg is None or msg.is_extended_id:
                continue
            emu = self.emus.get(msg.arbitration_id)
            if emu is None:
                continue
            self.frames += 1
            now = time.time()
            p, v = self.motion(now)[emu.motor_id]
            emu.set_state(p, v)
            if parse_special(msg.data) is SpecialFrame.EXIT_MOTOR_MODE:
                self.exits.append(emu.motor_id)
            reply = emu.handle(bytes(msg.data), now)
            if reply is not None:
                self.bus.send(can.Message(arbitration_id=emu.reply_arbitration_id, data=reply,
                                          is_extended_id=False, is_fd=False))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.bus.shutdown()


def _motion(t: float) -> dict[int, tuple[float, float]]:
    w = 2 * math.pi * 0.5
    return {1: (0.8 + 0.2 * math.sin(w * t), 0.2 * w * math.cos(w * t)),
            2: (0.1 + 0.1 * math.sin(w * t + 1.0), 0.1 * w * math.cos(w * t + 1.0))}


def _expected(t: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Joint values for knee direction +1 offset 0.1, ankle direction -1 offset 0."""
    m = _motion(t)
    return (m[1][0] + 0.1, -m[2][0]), (m[1][1], -m[2][1])


def test_can_source_reads_passive_motors_and_never_publishes_stale(tmp_path: Path,
                                                                   listener: Listener) -> None:
    motors = Motors(_motion)
    node = NodeProcess(tmp_path, "source:=can", "master_bus.interface:=udp_multicast",
                       f"master_bus.channel:={GROUP}", "direction.ankle:=-1", "offset.knee:=0.1")
    try:
        assert listener.spin_until(lambda: len(listener.states) > 200, 30.0), node.logs()
        for emu in motors.emus.values():
            assert emu.motor_mode
            assert emu.target.kp == 0.0 and emu.target.kd == 0.0
            assert abs(emu.target.t_ff) <= emu.spec.t_lsb
        listener.spin_for(2.0)
        states = list(listener.states[100:])
        assert all(s[2] == ("knee", "ankle") for s in states)
        q_err, v_err = [], []
        for stamp, _, _, q, v, _ in states:
            q_exp, v_exp = _expected(stamp)
            q_err.append(max(abs(a - b) for a, b in zip(q, q_exp, strict=True)))
            v_err.append(max(abs(a - b) for a, b in zip(v, v_exp, strict=True)))
        q_err.sort()
        v_err.sort()
        assert q_err[int(0.95 * len(q_err))] < 0.02, q_err[-10:]
        assert v_err[int(0.95 * len(v_err))] < 0.1, v_err[-10:]
        assert len(states) > 300

        # The knee motor falls silent: nothing is published once its sample is stale.
        motors.emus[1].drop_replies = True
        silenced = time.time()
        listener.spin_for(1.5)
        late = [s for s in listener.states if s[1] > silenced + 0.3]
        assert not late, f"{len(late)} messages published with a silent knee motor"
        stamps_after = [s[0] for s in listener.states if s[0] > silenced]
        assert not stamps_after or max(stamps_after) < silenced + 0.05 + 0.05
        # WARN while the window still had fresh cycles, then ERROR: nothing for a whole second.
        assert listener.spin_until(lambda: listener.diagnostics[-1]["_level"] == "2", 3.0), \
            listener.diagnostics[-3:]
        diag = listener.diagnostics[-1]
        assert "knee (id 1) silent for" in diag["_message"]
        assert int(diag["stale_count"]) > 100

        # It answers again: publishing resumes with fresh data.
        motors.emus[1].drop_replies = False
        resumed = time.time()
        assert listener.spin_until(
            lambda: sum(s[1] > resumed for s in listener.states) > 100, 5.0), node.logs()
        stamp, _, _, q, _, _ = listener.states[-1]
        assert q == pytest.approx(_expected(stamp)[0], abs=0.03)
        print(f"\nCAN source achieved rate (node diagnostics): "
              f"{[d['achieved_rate_hz'] for d in listener.diagnostics]}")
    finally:
        rc = node.stop()
        time.sleep(0.3)
        motors.close()
    assert rc == 0, node.logs()
    assert sorted(set(motors.exits)) == [1, 2], "exit motor mode not sent on shutdown"
    assert all(not e.motor_mode for e in motors.emus.values())


def test_can_source_on_the_slaves_bus_and_ids_is_an_error(tmp_path: Path) -> None:
    """Its zero-gain frames would interleave with can_driver's commands to the slave."""
    rc, err = _run_to_failure(tmp_path, "source:=can", "bus.interface:=udp_multicast",
                              f"bus.channel:={GROUP}")
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert f"ids [1, 2] are the slave leg's motors on its bus udp_multicast:{GROUP}" in lines[0]
