"""`exo_can selftest` in-process against emulated AK motors on a python-can virtual bus.

The operator's hand is a scripted motion: each emulated motor's output position follows a
smooth flex-and-return profile of time, started by the mover callback, and every reply carries
the exact sample time as its timestamp (the virtual bus preserves it), so the derivative the
self-test computes does not depend on this machine's scheduling. The firmware's current loop is
evaluated at every frame, so a reply reports the torque produced until that frame arrived.
"""

from __future__ import annotations

import json
import math
import threading
import time
import uuid

import can
import pytest

from exo_ros.calibration import load_device_file
from exo_ros.canbus.emulator import AkMotorEmulator
from exo_ros.canbus.homing import write_shutdown_pose
from exo_ros.canbus.specs import motor_spec
from exo_ros.cli import exo_can
from exo_ros.device import config_path

DEVICE = load_device_file(config_path("exoskeleton.yaml"))  # knee AK70-10 id 1, ankle AK60-6 id 2
REST = {"knee": 0.3, "ankle": 0.0}  # joint rad, inside the frame's range
AMPLITUDE = {"knee": 0.6, "ankle": 0.4}  # flexion of the scripted operator, joint rad
MOTION_S = 1.0
#: The emulated firmware's CAN timeout: 4000 cycles of 25 µs = 100 ms; the test allows 300 ms.
TIMEOUT_CYCLES = 4000
HOST_TIMEOUT_MS = "300"


class ScriptedMotors:
    """The device's motors on a virtual bus; positions follow a script (see module docstring).

    ``direction`` is how each motor is really mounted (the device file may say otherwise),
    ``offset`` a motor-side position error (a lost zero), ``specs`` the firmware's ranges.
    """

    def __init__(self, channel: str, specs: dict[str, object] | None = None,
                 reply_delay_s: float = 0.0) -> None:
        self.reply_delay_s = reply_delay_s
        self.bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.maps = dict(DEVICE.motors)
        specs = specs or {}
        self.emulators = {j: AkMotorEmulator(m.can_id, specs.get(j, m.spec))
                          for j, m in self.maps.items()}
        for emu in self.emulators.values():
            emu.set_host_timeout(TIMEOUT_CYCLES)
        self._by_id = {m.can_id: j for j, m in self.maps.items()}
        self.direction = {j: m.direction for j, m in self.maps.items()}
        self.offset = dict.fromkeys(self.maps, 0.0)
        self.motion: dict[str, float] = {}  # joint -> start time of its scripted motion
        self.prompts: list[tuple[str, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def mover(self, joint: str, instruction: str) -> None:
        """The scripted operator: flex ``joint`` and bring it back over MOTION_S."""
        self.prompts.append((joint, instruction))
        self.motion[joint] = time.time()

    def motor_state(self, joint: str, t: float) -> tuple[float, float]:
        """Motor output position and velocity at time ``t`` (s)."""
        q, dq = REST[joint], 0.0
        start = self.motion.get(joint)
        if start is not None and 0.0 <= t - start <= MOTION_S:
            s = (t - start) / MOTION_S
            a = AMPLITUDE[joint]
            q += 0.5 * a * (1.0 - math.cos(2.0 * math.pi * s))
            dq = a * math.pi / MOTION_S * math.sin(2.0 * math.pi * s)
        m = self.maps[joint]
        dg = self.direction[joint] * m.joint_gear
        return m.zero_offset + dg * q + self.offset[joint], dg * dq

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.001)
            if msg is None or msg.is_extended_id:
                continue
            joint = self._by_id.get(msg.arbitration_id)
            if joint is None:
                continue
            emu = self.emulators[joint]
            now = time.time()
            p, v = self.motor_state(joint, now)
            emu.advance(now)  # applies the firmware's host-silence timeout
            emu.torque(p, v)  # the current loop ran until this frame arrived
            emu.set_state(p, v)
            reply = emu.handle(bytes(msg.data), now)
            if reply is not None:
                if self.reply_delay_s:
                    time.sleep(self.reply_delay_s)
                self.bus.send(can.Message(timestamp=now, arbitration_id=emu.reply_arbitration_id,
                                          data=reply, is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1)
        self.bus.shutdown()


@pytest.fixture
def channel():
    return f"selftest-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def make_motors(channel):
    made = []

    def make(**kwargs):
        made.append(ScriptedMotors(channel, **kwargs))
        return made[-1]

    yield make
    for m in made:
        m.close()


@pytest.fixture
def selftest(channel, monkeypatch, capsys, tmp_path):
    """``selftest(motors, *args, operator=True)`` runs `exo_can selftest --json`:
    (exit status, {(joint, check): row}, the whole report). No shutdown pose on file unless a
    test writes one (a pose directory of its own)."""
    monkeypatch.setenv("EXO_ROS_POSE_DIR", str(tmp_path / "poses"))
    def run(motors, *extra, operator=True):
        if operator:
            monkeypatch.setattr(exo_can, "operator_mover", lambda: motors.mover)
        # a generous latency bound: this machine is shared; test_slow_replies_fail_latency
        # checks the bound itself
        args = ["selftest", "--interface", "virtual", "--channel", channel, "--json",
                "--move-s", str(MOTION_S + 0.2), "--host-timeout-ms", HOST_TIMEOUT_MS,
                "--max-latency-ms", "200", *extra]
        if not operator:
            args.append("--no-input")
        capsys.readouterr()
        rc = exo_can.main(args)
        report = json.loads(capsys.readouterr().out)
        rows = {(r["joint"], r["check"]): r for r in report["results"]}
        return rc, rows, report
    return run


def failed(rows):
    return {key for key, r in rows.items() if r["verdict"] == "FAIL"}


def test_healthy_setup_passes_every_check(make_motors, selftest):
    motors = make_motors()
    rc, rows, report = selftest(motors)
    assert failed(rows) == set(), rows
    assert rc == 0 and report["passed"]
    for joint in ("knee", "ankle"):
        for check in ("answers", "reply latency", "position in range", "temperature",
                      "error byte", "velocity scaling", "sign", "host-silence timeout"):
            assert rows[(joint, check)]["verdict"] == "PASS", rows[(joint, check)]
        assert rows[(joint, "velocity scaling")]["value"] == pytest.approx(1.0, abs=0.1)
        assert rows[(joint, "sign")]["value"] == pytest.approx(AMPLITUDE[joint], abs=0.1)
        assert abs(rows[(joint, "host-silence timeout")]["value"]) < 0.1
        assert rows[(joint, "pose since shutdown")]["verdict"] == "SKIP"  # no pose file
    assert [j for j, _ in motors.prompts] == ["knee", "ankle"]
    assert "flex (bend) the knee" in motors.prompts[0][1]
    time.sleep(0.05)
    for emu in motors.emulators.values():  # left without torque, out of motor mode
        assert not emu.motor_mode
        assert emu.target.t_ff == 0.0 and emu.target.kp == 0.0 and emu.target.kd == 0.0


def test_text_table_and_exit_status(make_motors, channel, monkeypatch, capsys):
    motors = make_motors()
    motors.emulators["ankle"].temperature_override_c = 65.0
    rc = exo_can.main(["selftest", "--interface", "virtual", "--channel", channel,
                       "--no-input", "--joint", "ankle", "--host-timeout-ms", HOST_TIMEOUT_MS,
                       "--max-latency-ms", "200"])
    out = capsys.readouterr().out
    assert rc == 1
    (row,) = [ln for ln in out.splitlines() if "temperature " in ln and ln.startswith("ankle")]
    assert "FAIL" in row and "65 °C" in row and "temperature_offset_c" in row
    assert "self-test FAILED" in out and "SKIP (not verified)" in out
    assert "patient OUT" in out
    assert not any(ln.startswith("knee") for ln in out.splitlines())


def test_no_input_skips_the_motion_checks_only(make_motors, selftest):
    motors = make_motors()
    rc, rows, _ = selftest(motors, operator=False)
    assert rc == 0
    for joint in ("knee", "ankle"):
        assert rows[(joint, "velocity scaling")]["verdict"] == "SKIP"
        assert rows[(joint, "sign")]["verdict"] == "SKIP"
        assert rows[(joint, "host-silence timeout")]["verdict"] == "PASS"
    assert motors.prompts == []


def test_no_tty_without_no_input_refuses(make_motors, channel, capsys):
    make_motors()
    rc = exo_can.main(["selftest", "--interface", "virtual", "--channel", channel])
    assert rc == 2
    assert "--no-input" in capsys.readouterr().err


def test_wrong_v_max_fails_velocity_scaling(make_motors, selftest):
    # The ankle's firmware scales velocity with ±22.5 rad/s; the host decodes with AK60-6 ±45.
    motors = make_motors(specs={"ankle": motor_spec("AK60-6", v_min=-22.5, v_max=22.5)})
    rc, rows, _ = selftest(motors, "--joint", "ankle")
    assert rc == 1
    assert failed(rows) == {("ankle", "velocity scaling")}
    row = rows[("ankle", "velocity scaling")]
    assert row["value"] == pytest.approx(0.5, abs=0.05)
    assert "check V_MAX / firmware ranges" in row["action"]


def test_flipped_direction_fails_the_sign_check(make_motors, selftest):
    motors = make_motors()
    motors.direction["ankle"] = -1  # mounted the other way round; the device file says 1
    rc, rows, _ = selftest(motors, "--joint", "ankle")
    assert rc == 1
    assert failed(rows) == {("ankle", "sign")}
    row = rows[("ankle", "sign")]
    assert row["value"] == pytest.approx(-AMPLITUDE["ankle"], abs=0.05)
    assert "set motors.ankle.direction to -1" in row["action"]
    assert rows[("ankle", "velocity scaling")]["verdict"] == "PASS"  # consistent, just flipped


@pytest.mark.parametrize("revolutions", [1, -1])
def test_lost_zero_outside_the_range_fails_the_position_check(
        make_motors, selftest, revolutions):
    motors = make_motors()
    gear = DEVICE.motors["ankle"].spec.gear_ratio  # AK60-6: 6:1, one revolution = 60° at the joint
    motors.offset["ankle"] = revolutions * 2 * math.pi / gear
    rc, rows, _ = selftest(motors, "--joint", "ankle", operator=False)
    assert rc == 1
    assert failed(rows) == {("ankle", "position in range")}
    row = rows[("ankle", "position in range")]
    assert row["value"] == pytest.approx(revolutions * math.pi / 3, abs=0.01)
    assert f"{revolutions:+d} × 60°" in row["measured"] and "6:1" in row["measured"]
    assert "lost zero" in row["action"] and "exo_can zero --id 2" in row["action"]


def test_lost_zero_inside_the_range_fails_against_the_shutdown_pose(
        make_motors, selftest, tmp_path):
    motors = make_motors()
    gear = DEVICE.motors["knee"].spec.gear_ratio  # AK70-10: 36° at the joint, stays in range
    motors.offset["knee"] = 2 * math.pi / gear
    pose = tmp_path / "pose.yaml"
    write_shutdown_pose(pose, REST)
    rc, rows, _ = selftest(motors, "--joint", "knee", "--pose-file",
                           str(pose), operator=False)
    assert rc == 1
    assert rows[("knee", "position in range")]["verdict"] == "PASS"
    assert failed(rows) == {("knee", "pose since shutdown")}
    row = rows[("knee", "pose since shutdown")]
    assert "+1 × 36°" in row["measured"] and "lost zero" in row["measured"]
    assert "exo_can zero --id 1" in row["action"]
    motors.offset["knee"] = 0.0
    rc, rows, _ = selftest(motors, "--joint", "knee", "--pose-file",
                           str(pose), operator=False)
    assert rc == 0 and rows[("knee", "pose since shutdown")]["verdict"] == "PASS"


def test_implausible_temperature_and_error_byte_fail(make_motors, selftest):
    motors = make_motors()
    motors.emulators["knee"].temperature_override_c = 65.0  # a firmware that adds 40 °C
    motors.emulators["ankle"].error_code = 4  # under-voltage
    rc, rows, _ = selftest(motors, "--temperature-max", "45",
                           operator=False)
    assert rc == 1
    assert failed(rows) == {("knee", "temperature"), ("ankle", "error byte")}
    assert "5..45 °C" in rows[("knee", "temperature")]["measured"]
    assert "temperature_offset_c" in rows[("knee", "temperature")]["action"]
    assert "UNDER_VOLTAGE" in rows[("ankle", "error byte")]["measured"]


def test_no_host_silence_timeout_fails(make_motors, selftest):
    motors = make_motors()
    motors.emulators["knee"].set_host_timeout(0)  # as units are found in labs
    rc, rows, _ = selftest(motors, operator=False)
    assert rc == 1
    assert failed(rows) == {("knee", "host-silence timeout")}
    row = rows[("knee", "host-silence timeout")]
    assert "keeps its last command when the host is silent" in row["measured"]
    assert row["value"] == pytest.approx(0.5, abs=0.05)
    assert "CAN Timeout (cycles)" in row["action"] and "serial menu" in row["action"]
    assert rows[("ankle", "host-silence timeout")]["verdict"] == "PASS"
    time.sleep(0.05)
    assert motors.emulators["knee"].target.t_ff == 0.0  # the probe left it torque-free


def test_timeout_longer_than_allowed_fails(make_motors, selftest):
    motors = make_motors()
    motors.emulators["ankle"].set_host_timeout(40_000)  # 1 s, the test allows 300 ms
    rc, rows, _ = selftest(motors, "--joint", "ankle", operator=False)
    assert rc == 1 and failed(rows) == {("ankle", "host-silence timeout")}


def test_silent_motor_fails_answers_and_skips_the_rest(selftest):
    rc, rows, _ = selftest(None, "--joint", "ankle", "--timeout", "0.02",
                           operator=False)
    assert rc == 1
    row = rows[("ankle", "answers")]
    assert row["verdict"] == "FAIL" and "ak_mit" in row["action"]
    assert {r["verdict"] for k, r in rows.items() if k != ("ankle", "answers")} == {"SKIP"}


def test_motion_too_small_fails_instead_of_passing(make_motors, selftest, monkeypatch):
    motors = make_motors()
    monkeypatch.setitem(AMPLITUDE, "ankle", 0.05)  # under 10°
    rc, rows, _ = selftest(motors, "--joint", "ankle")
    assert rc == 1
    assert failed(rows) == {("ankle", "velocity scaling"), ("ankle", "sign")}
    assert "repeat" in rows[("ankle", "sign")]["action"]


def test_slow_replies_fail_latency(make_motors, selftest):
    motors = make_motors(reply_delay_s=0.03)  # every reply at least 30 ms late
    rc, rows, _ = selftest(motors, "--joint", "ankle",
                           "--max-latency-ms", "10", operator=False)
    assert rc == 1
    assert failed(rows) == {("ankle", "reply latency")}
    assert rows[("ankle", "reply latency")]["value"] >= 30.0
