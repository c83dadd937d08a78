"""The e-stop reaches can_driver from any publisher, at start-up too, and the clock cannot stop it.

can_driver runs as a process on a python-can udp_multicast bus; the motors are emulated AK
firmware in a thread of the test (`Motors`), which records every frame the driver sends: the
proof that torque is off is the motors' own state (motor mode off, exit frames received), and
the proof that the driver never started is that no enter-motor-mode frame ever reached them.
Runs inside an isolated network namespace (scripts/in-netns.sh).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock
from rosproc import PATIENTS, ROOT, NodeProcess, Probe, fresh_domain, fresh_group, needs_netns
from rosproc import wait_for as _wait_for
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from exo_ros.canbus.ak_mit import SpecialFrame, parse_special
from exo_ros.nodes.estop_input import ESTOP_SOURCES_TOPIC
from exo_ros.nodes.qos import ESTOP_QOS, STATE_QOS

SOURCES = ESTOP_SOURCES_TOPIC

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"


def wait_for(predicate, timeout, what, proc=None):
    return _wait_for(predicate, timeout,
                     lambda: what + ("\n" + proc.log()[-3000:] if proc else ""))


class Motors:
    """The device's two AK motors, emulated on the udp_multicast group; every frame recorded."""

    def __init__(self, group: str) -> None:
        from exo_ros.calibration import load_device_file
        from exo_ros.canbus.bus import open_bus
        from exo_ros.canbus.emulator import AkMotorEmulator
        from exo_ros.device import config_path

        device = load_device_file(config_path("exoskeleton.yaml"))
        self.emus = {m.can_id: AkMotorEmulator(m.can_id, m.spec) for m in device.motors.values()}
        self.bus = open_bus("udp_multicast", group)
        self.frames: list[tuple[float, int, bytes]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import can

        while not self._stop.is_set():
            msg = self.bus.recv(0.01)
            if msg is None or msg.is_extended_id or msg.arbitration_id not in self.emus:
                continue
            now = time.monotonic()
            with self._lock:
                self.frames.append((now, msg.arbitration_id, bytes(msg.data)))
            emu = self.emus[msg.arbitration_id]
            reply = emu.handle(bytes(msg.data), now)
            if reply is not None:
                self.bus.send(can.Message(arbitration_id=emu.reply_arbitration_id, data=reply,
                                          is_extended_id=False))

    def specials(self, kind: SpecialFrame, since: float = -1.0) -> list[int]:
        """Motor ids that received a `kind` special frame after `since`."""
        with self._lock:
            return [i for t, i, data in self.frames if t > since and parse_special(data) is kind]

    def in_motor_mode(self) -> bool:
        return any(emu.motor_mode for emu in self.emus.values())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()


class Rig:
    """A probe, the emulated motors and (once started) can_driver, on one domain and group."""

    def __init__(self, tmp_path) -> None:
        self.tmp_path = tmp_path
        self.domain = fresh_domain()
        self.group = fresh_group()
        self.probe = Probe(self.domain)
        self.probe.subscribe("/diagnostics", DiagnosticArray)
        self.motors = Motors(self.group)
        self.procs: list[NodeProcess] = []
        self.driver: NodeProcess | None = None

    def start(self, *args: str, module: str = "exo_ros.nodes.can_driver",
              name: str = "can_driver") -> NodeProcess:
        proc = NodeProcess(module, [
            "-p", "bus.interface:=udp_multicast", "-p", f"bus.channel:={self.group}",
            "-p", f"patient_file:={PATIENT}", "-p", "rate_hz:=100.0",
            "-p", "reply_timeout:=0.25", "-p", "command_timeout:=0.2",
            "-p", "diagnostics_rate_hz:=10.0", *args], self.domain, self.tmp_path, name=name)
        self.procs.append(proc)
        if name == "can_driver":
            self.driver = proc
        return proc

    def wait_active(self) -> None:
        wait_for(lambda: self.probe.lifecycle_state("can_driver", timeout=30) == "active", 60,
                 "can_driver active", self.driver)
        wait_for(lambda: all(e.motor_mode for e in self.motors.emus.values()), 10,
                 "both motors in motor mode", self.driver)

    def status(self, name: str, since: float) -> DiagnosticStatus | None:
        return self.probe.status(name, since)

    def error_status(self, name: str, since: float) -> DiagnosticStatus | None:
        st = self.status(name, since)
        return st if st is not None and st.level == DiagnosticStatus.ERROR else None

    def command(self, knee: float, seconds: float) -> None:
        pub = self.__dict__.setdefault("_cmd", self.probe.publisher("/slave/joint_commands",
                                                                   JointState))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            pub.publish(JointState(name=["knee", "ankle"], effort=[knee, 0.0]))
            time.sleep(0.01)

    def close(self) -> None:
        for proc in self.procs:
            proc.stop()
        self.motors.close()
        self.probe.close()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def pressed(arr: DiagnosticArray) -> bool:
    """What an /estop/sources message says (one status: ERROR = pressed)."""
    return arr.status[0].level != DiagnosticStatus.OK


def exo_estop(domain: int, *args: str, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH"))
                                          if p))
    return subprocess.Popen([sys.executable, "-m", "exo_ros.cli.exo_estop", *args], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            **kwargs)


# ----- a volatile publisher, the heartbeat deadman ----------------------------------------------


def test_estop_from_a_default_volatile_publisher_stops_the_driver(rig):
    """`ros2 topic pub /estop std_msgs/Bool "data: true"` (volatile, reliable) is obeyed."""
    rig.start()
    rig.wait_active()
    rig.command(-3.0, 0.6)
    pub = rig.probe.publisher("/estop", Bool, STATE_QOS)  # volatile, as ros2 topic pub
    wait_for(lambda: pub.get_subscription_count() > 0, 10,
             "a /estop subscription compatible with a volatile publisher", rig.driver)
    pressed = time.monotonic()
    pub.publish(Bool(data=True))
    wait_for(lambda: not rig.motors.in_motor_mode(), 5, "motors out of motor mode", rig.driver)
    assert sorted(set(rig.motors.specials(SpecialFrame.EXIT_MOTOR_MODE, pressed))) == [1, 2]
    rig.command(-3.0, 0.5)
    assert not rig.motors.in_motor_mode()  # latched: commands do not bring torque back
    st = wait_for(lambda: rig.error_status("can_driver: bus", pressed), 5,
                  "driver diagnostics ERROR")
    assert "ESTOP" in st.message, st


def test_heartbeat_deadman_trips_when_the_heartbeat_stops(rig):
    """With estop.heartbeat_timeout, a heartbeat that stops (exo_estop killed) is a press."""
    heartbeat = exo_estop(rig.domain, "--heartbeat", "--release", stdin=subprocess.PIPE)
    try:
        rig.probe.subscribe(SOURCES, DiagnosticArray, STATE_QOS)
        wait_for(lambda: len(rig.probe.received(SOURCES)) > 5, 60, "the heartbeat")
        assert not any(pressed(m) for m in rig.probe.received(SOURCES))
        rig.start("-p", "estop.heartbeat_timeout:=0.5", "-p", "estop.startup_wait_s:=20.0")
        rig.wait_active()
        rig.command(-3.0, 1.0)
        assert rig.motors.in_motor_mode()  # a live heartbeat: running
        heartbeat.kill()  # no last message: only the deadman can notice
        heartbeat.wait(10)
        lost = time.monotonic()
        wait_for(lambda: not rig.motors.in_motor_mode(), 5, "motors out of motor mode",
                 rig.driver)
        assert sorted(set(rig.motors.specials(SpecialFrame.EXIT_MOTOR_MODE, lost))) == [1, 2]
        st = wait_for(lambda: rig.error_status("can_driver: e-stop", lost), 5,
                      "e-stop diagnostics ERROR")
        assert "heartbeat lost" in st.message, st
        log = rig.driver.log()
        assert log.count("treated as pressed") == 1, log  # logged once
    finally:
        if heartbeat.poll() is None:
            heartbeat.kill()
        heartbeat.wait(10)


def test_exo_estop_press_publishes_a_press_that_a_probe_receives(tmp_path):
    domain = fresh_domain()
    probe = Probe(domain)
    try:
        probe.subscribe(SOURCES, DiagnosticArray, STATE_QOS)  # a volatile listener hears it too
        tool = exo_estop(domain, "--press", "--wait", "20")
        out = tool.communicate(timeout=60)[0]
        assert tool.returncode == 0, out
        wait_for(lambda: probe.last(SOURCES), 5, "/estop/sources from exo_estop --press")
        assert [(m.status[0].name, pressed(m)) for m in probe.received(SOURCES)] == \
            [("oneshot", True)]
    finally:
        probe.close()
    lonely = exo_estop(fresh_domain(), "--press", "--wait", "0.3")
    out = lonely.communicate(timeout=60)[0]
    assert lonely.returncode == 1 and "nobody listens" in out, out


# ----- start-up and release -----------------------------------------------------------------


def test_latched_estop_before_start_keeps_the_motors_out_of_motor_mode(rig):
    """A latched true published before can_driver starts: no motor ever sees enter-motor-mode,
    releasing does not start it, ~/reset does."""
    latched = rig.probe.publisher("/estop", Bool, ESTOP_QOS)
    latched.publish(Bool(data=True))
    rig.start("-p", "autostart_retry_s:=0.5", "-p", "estop.startup_wait_s:=20.0")
    wait_for(lambda: "autostart refused" in rig.driver.log(), 30, "the refusal", rig.driver)
    assert "e-stop" in rig.driver.log().split("autostart refused")[1].splitlines()[0]
    time.sleep(1.0)
    assert rig.motors.specials(SpecialFrame.ENTER_MOTOR_MODE) == []
    latched.publish(Bool(data=False))
    time.sleep(2.0)  # four retry periods: nothing retries an e-stop refusal
    assert rig.motors.specials(SpecialFrame.ENTER_MOTOR_MODE) == [], rig.driver.log()
    assert rig.probe.lifecycle_state("can_driver") == "unconfigured"
    response = rig.probe.call("/can_driver/reset", Trigger)
    assert response.success, response.message
    rig.wait_active()


def test_estop_during_autostart_retries_stops_the_retries(rig):
    """Motors silent at start (autostart retrying), then the e-stop is pressed and released:
    the driver must not start by itself once they answer."""
    for emu in rig.motors.emus.values():
        emu.drop_replies = True
    latched = rig.probe.publisher("/estop", Bool, ESTOP_QOS)
    latched.publish(Bool(data=False))
    rig.start("-p", "autostart_retry_s:=0.3", "-p", "startup_timeout:=0.1",
              "-p", "estop.startup_wait_s:=20.0")
    wait_for(lambda: "autostart: retrying" in rig.driver.log(), 30, "retrying", rig.driver)
    latched.publish(Bool(data=True))
    wait_for(lambda: "E-STOP" in rig.driver.log(), 10, "the e-stop", rig.driver)
    latched.publish(Bool(data=False))
    for emu in rig.motors.emus.values():
        emu.drop_replies = False
    released = time.monotonic()
    time.sleep(1.5)
    assert rig.motors.specials(SpecialFrame.ENTER_MOTOR_MODE, released + 0.1) == [], \
        rig.driver.log()
    assert rig.probe.lifecycle_state("can_driver") != "active"


def test_deadman_on_and_no_heartbeat_at_start_refuses(rig):
    rig.start("-p", "estop.heartbeat_timeout:=2.0", "-p", "estop.startup_wait_s:=0.5")
    wait_for(lambda: "autostart refused" in rig.driver.log(), 30, "the refusal", rig.driver)
    time.sleep(0.5)
    assert rig.motors.specials(SpecialFrame.ENTER_MOTOR_MODE) == []
    assert "heartbeat" in rig.driver.log().split("autostart refused")[1].splitlines()[0]


# ----- the clock ------------------------------------------------------------------------------


def test_use_sim_time_refused_at_run_time(rig):
    rig.start("-p", "autostart:=false")
    results = rig.probe.set_parameters("can_driver", timeout=30, use_sim_time=True)
    assert len(results) == 1 and not results[0].successful
    assert "use_sim_time" in results[0].reason and "steady clock" in results[0].reason


@pytest.mark.parametrize("module", ["exo_ros.nodes.can_driver", "exo_ros.nodes.exo_controller"])
def test_use_sim_time_at_start_exits_2_with_one_line(tmp_path, module):
    proc = NodeProcess(module, ["-p", f"patient_file:={PATIENT}", "-p", "bus.interface:=virtual",
                                "-p", "use_sim_time:=true"], fresh_domain(), tmp_path)
    try:
        assert proc.proc.wait(60) == 2, proc.log()
    finally:
        proc.stop(ok=(2,))  # the refusal's exit status is the point of the test
    log = proc.log()
    assert "use_sim_time: true is refused" in log and "Traceback" not in log, log
    assert len([line for line in log.splitlines() if line.strip()]) == 1, log


def test_signal_during_the_estop_wait_is_a_clean_stop(rig):
    rig.start("-p", "estop.startup_wait_s:=5.0")
    wait_for(lambda: "waiting up to" in rig.driver.log(), 30, "the e-stop wait", rig.driver)
    assert rig.driver.stop(signal.SIGINT) == 0, rig.driver.log()
    assert rig.motors.specials(SpecialFrame.ENTER_MOTOR_MODE) == []


def test_exo_estop_heartbeat_follows_stdin_commands_and_presses_on_quit(tmp_path):
    domain = fresh_domain()
    probe = Probe(domain)
    tool = exo_estop(domain, "--heartbeat", "--release", "--rate", "50", stdin=subprocess.PIPE)
    try:
        probe.subscribe(SOURCES, DiagnosticArray, STATE_QOS)
        wait_for(lambda: len(probe.received(SOURCES)) > 10, 60, "the heartbeat")
        assert not any(pressed(m) for m in probe.received(SOURCES))
        assert {m.status[0].name for m in probe.received(SOURCES)} == {"heartbeat"}
        tool.stdin.write("press\n")
        tool.stdin.flush()
        wait_for(lambda: pressed(probe.last(SOURCES)), 5, "pressed")
        tool.stdin.write("release\n")
        tool.stdin.flush()
        wait_for(lambda: not pressed(probe.last(SOURCES)), 5, "released")
        tool.stdin.write("quit\n")
        tool.stdin.flush()
        out = tool.communicate(timeout=30)[0]
        assert tool.returncode == 0, out
        assert pressed(probe.last(SOURCES)), out  # leaving is a press
    finally:
        if tool.poll() is None:
            tool.kill()
            tool.wait(10)
        probe.close()


def test_exo_estop_on_a_terminal_toggles_with_space_and_quits_with_q(tmp_path):
    import pty

    domain = fresh_domain()
    probe = Probe(domain)
    leader, follower = pty.openpty()
    tool = exo_estop(domain, stdin=follower)
    os.close(follower)
    try:
        probe.subscribe(SOURCES, DiagnosticArray, ESTOP_QOS)  # latched: nothing lost
        prompt = tool.stdout.readline()  # printed once the terminal is in cbreak mode
        assert "space/Enter toggles" in prompt and "'console'" in prompt, prompt
        wait_for(lambda: probe.node.count_publishers(SOURCES) > 0, 60, "exo_estop's publisher")
        os.write(leader, b" ")
        wait_for(lambda: probe.last(SOURCES) and pressed(probe.last(SOURCES)), 10, "pressed")
        os.write(leader, b" ")
        wait_for(lambda: not pressed(probe.last(SOURCES)), 10, "released")
        os.write(leader, b"q")
        out = tool.communicate(timeout=30)[0]
        assert tool.returncode == 0, out
        assert "PRESSED" in out and "released" in out, out
    finally:
        os.close(leader)
        if tool.poll() is None:
            tool.kill()
            tool.wait(10)
        probe.close()


# ----- the e-stop is the OR of its sources (issue 17, item 2) -------------------------------


def one_shot(domain: int, *args: str) -> str:
    """Run `exo_estop <args>` to its end; its output (asserting exit status 0)."""
    tool = exo_estop(domain, *args, "--wait", "10")
    out = tool.communicate(timeout=60)[0]
    assert tool.returncode == 0, out
    return out


def test_a_one_shot_press_beside_a_heartbeat_stays_pressed_until_released_by_name(rig):
    """The issue's scenario: `exo_estop --heartbeat` sends "released" at 20 Hz; a one-shot
    `exo_estop --press` from a second process latches the driver and the e-stop stays engaged:
    deactivate/activate and ~/reset are refused until that press is released by name (or all)."""
    heartbeat = exo_estop(rig.domain, "--heartbeat", "--release", stdin=subprocess.PIPE)
    try:
        rig.start("-p", "estop.heartbeat_timeout:=0.5", "-p", "estop.startup_wait_s:=20.0")
        rig.wait_active()
        pressed_at = time.monotonic()
        out = one_shot(rig.domain, "--press")
        wait_for(lambda: not rig.motors.in_motor_mode(), 5, "motors out of motor mode",
                 rig.driver)
        assert sorted(set(rig.motors.specials(SpecialFrame.EXIT_MOTOR_MODE, pressed_at))) == [1, 2]
        time.sleep(0.5)  # ten heartbeat "released" messages later
        assert rig.probe.lifecycle("can_driver", "deactivate")
        assert not rig.probe.lifecycle("can_driver", "activate"), rig.driver.log()
        assert not rig.probe.call("/can_driver/reset", Trigger).success
        assert rig.motors.specials(SpecialFrame.ENTER_MOTOR_MODE, pressed_at) == []
        since = time.monotonic()
        st = wait_for(lambda: rig.error_status("can_driver: e-stop", since), 5,
                      "e-stop diagnostics ERROR")
        values = {kv.key: kv.value for kv in st.values}
        assert st.message == "pressed by oneshot", st
        assert values["source.oneshot"].startswith("PRESSED"), values
        assert values["source.heartbeat"].startswith("released"), values
        assert "can_driver: e-stop: pressed by oneshot" in out, out  # what the tool sees
        # A second named press; the one-shot release clears its own source only.
        one_shot(rig.domain, "--press", "--source", "bench")
        one_shot(rig.domain, "--release")
        assert not rig.probe.lifecycle("can_driver", "activate"), rig.driver.log()
        assert rig.motors.specials(SpecialFrame.ENTER_MOTOR_MODE, pressed_at) == []
        one_shot(rig.domain, "--release", "--all")
        assert rig.probe.lifecycle("can_driver", "activate"), rig.driver.log()
        rig.wait_active()
    finally:
        heartbeat.kill()
        heartbeat.wait(10)


def test_a_replayed_estop_is_no_heartbeat(rig):
    """Recorded /estop/sources messages and a /estop Bool played back (a bag) after the real
    heartbeat died: old stamps and old sequence numbers, so the deadman trips."""
    heartbeat = exo_estop(rig.domain, "--heartbeat", "--release", stdin=subprocess.PIPE)
    stop = threading.Event()
    replay = None
    try:
        rig.probe.subscribe(SOURCES, DiagnosticArray, STATE_QOS)
        rig.start("-p", "estop.heartbeat_timeout:=0.5", "-p", "estop.startup_wait_s:=20.0")
        rig.wait_active()
        recorded = rig.probe.received(SOURCES)[-20:]
        sources_pub = rig.probe.publisher(SOURCES, DiagnosticArray, ESTOP_QOS)
        bool_pub = rig.probe.publisher("/estop", Bool, STATE_QOS)

        def play() -> None:
            while not stop.is_set():
                for msg in recorded or [None]:
                    if msg is not None:
                        sources_pub.publish(msg)
                    bool_pub.publish(Bool(data=False))
                    time.sleep(0.05)

        replay = threading.Thread(target=play, daemon=True)
        replay.start()
        time.sleep(0.3)  # the replay runs before the real heartbeat goes
        heartbeat.kill()
        heartbeat.wait(10)
        lost = time.monotonic()
        wait_for(lambda: not rig.motors.in_motor_mode(), 5, "motors out of motor mode",
                 rig.driver)
        assert sorted(set(rig.motors.specials(SpecialFrame.EXIT_MOTOR_MODE, lost))) == [1, 2]
        st = wait_for(lambda: rig.error_status("can_driver: e-stop", lost), 5,
                      "e-stop diagnostics ERROR")
        values = {kv.key: kv.value for kv in st.values}
        assert "heartbeat lost" in st.message, st
        assert int(values["refused.stale"]) + int(values["refused.replayed"]) > 0, values
    finally:
        stop.set()
        if replay is not None:
            replay.join(2.0)
        if heartbeat.poll() is None:
            heartbeat.kill()
        heartbeat.wait(10)


def press_and_release_until_heard(pub, proc: NodeProcess) -> None:
    """A press and its release back to back (no spin of the listener between them, as a rule),
    repeated every 0.1 s until the node logs the e-stop: the first pairs can go before the
    listener has discovered this volatile publisher (it drops what came before the match)."""
    wait_for(lambda: pub.get_subscription_count() > 0, 10, "a /estop subscription", proc)
    deadline = time.monotonic() + 10.0
    while "E-STOP" not in proc.log():
        assert time.monotonic() < deadline, "the node never logged the e-stop\n" + proc.log()
        pub.publish(Bool(data=True))
        pub.publish(Bool(data=False))
        time.sleep(0.1)


@pytest.mark.parametrize(("module", "name"), [("exo_ros.nodes.can_driver", "can_driver"),
                                          ("exo_ros.nodes.exo_slave", "exo_slave")])
def test_a_press_seen_during_the_startup_wait_refuses_the_autostart_for_good(rig, module, name):
    """A press and its release while the autostart waits for the e-stop state: the press was
    seen, so the node does not start by itself (the issue's log: "E-STOP (pressed) ..." and
    0.18 s later "active"); ~/reset does start it."""
    node = rig.start("-p", "estop.startup_wait_s:=20.0", module=module, name=name)
    wait_for(lambda: "waiting up to" in node.log(), 30, "the e-stop wait", node)
    press_and_release_until_heard(rig.probe.publisher("/estop", Bool, STATE_QOS), node)
    wait_for(lambda: "autostart refused" in node.log(), 10, "the refusal", node)
    time.sleep(1.0)
    assert rig.motors.specials(SpecialFrame.ENTER_MOTOR_MODE) == [], node.log()
    assert rig.probe.lifecycle_state(name) == "unconfigured"
    response = rig.probe.call(f"/{name}/reset", Trigger)
    assert response.success, response.message
    wait_for(lambda: all(e.motor_mode for e in rig.motors.emus.values()), 10,
             "both motors in motor mode", node)
    assert rig.probe.lifecycle_state(name) == "active"


def test_a_press_and_release_within_one_controller_tick_latches_the_controller(tmp_path):
    """exo_controller at 100 Hz, gravity mode on a still leg: a press and its release published
    back to back (both heard between two ticks) latch the e-stop fault: zero torque after."""
    domain = fresh_domain()
    node = NodeProcess("exo_ros.nodes.exo_controller",
                       ["-p", f"patient_file:={PATIENT}", "-p", "mode:=gravity",
                        "-p", "rate_hz:=100.0", "-p", "state_timeout:=0.5",
                        "-p", "diagnostics_rate_hz:=10.0"], domain, tmp_path)
    probe = Probe(domain)
    slave = probe.publisher("/slave/joint_states", JointState)
    stop = threading.Event()

    def stream() -> None:  # a still leg at knee 60°: gravity mode commands its holding torque
        while not stop.is_set():
            msg = JointState(name=["knee", "ankle"], position=[1.047, 0.0],
                             velocity=[0.0, 0.0], effort=[0.0, 0.0])
            msg.header.stamp = Clock().now().to_msg()  # unstamped slave data is refused
            slave.publish(msg)
            time.sleep(0.005)

    thread = threading.Thread(target=stream, daemon=True)
    thread.start()
    try:
        probe.subscribe("/slave/joint_commands", JointState, STATE_QOS)
        probe.subscribe("/diagnostics", DiagnosticArray)
        wait_for(lambda: any(abs(m.effort[0]) > 1.0 for m in probe.received(
            "/slave/joint_commands")), 30, "a gravity torque command", node)
        press_and_release_until_heard(probe.publisher("/estop", Bool, STATE_QOS), node)
        pressed = time.monotonic()
        st = wait_for(lambda: (s := probe.status("exo_controller: control", pressed + 0.3))
                      and s.level == DiagnosticStatus.ERROR and s, 5,
                      "the controller's latched e-stop fault", node)
        assert "ESTOP" in st.message, st
        time.sleep(0.5)
        late = probe.received("/slave/joint_commands", since=pressed + 0.5)
        assert late and all(abs(e) < 0.05 for m in late for e in m.effort), late[-1]
    finally:
        stop.set()
        thread.join(1.0)
        probe.close()
        node.stop()
