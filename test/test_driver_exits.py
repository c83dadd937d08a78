"""Every way a motor-driving process ends or is stopped, provoked from outside: can_driver and
exo_slave with sim_plant over udp_multicast (test_suite_can's rig), master_leg with `source:
can` and `exo_can selftest` with emulated motors on the bus.

Each test holds a torque on the simulated leg, then ends the driver one way (a signal, a
refused Ctrl-Z, an exception in a callback, a thread or the safe stop: test/fault_shim), and
checks the plant's motor torque (/sim/joint_states), the plant's motors out of motor mode
(its /diagnostics), the exit status and the one line the process ended with.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time

import pytest
from can_fixtures import EmulatedMotors
from rosproc import ROOT, NodeProcess, fresh_domain, fresh_group, needs_netns, wait_for
from std_msgs.msg import Bool
from test_suite_can import Suite

from exo_ros.calibration import load_device_file
from exo_ros.canbus.ak_mit import SpecialFrame, decode_command, parse_special
from exo_ros.device import config_path
from exo_ros.safety.process_exit import STOP_SIGNALS

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

SHIM = ROOT / "test" / "fault_shim"
STOP_TIME = 1.5  # s, the driver's e-stop controlled stop at most
SUPPORT_TIME = 1.0  # s of gravity support in it: the stop cannot end before
HELD = -5.0  # N·m on the knee while the process is ended


class ExitSuite(Suite):
    """test_suite_can's plant and driver; the driver restarted per test, with a fault."""

    def start_driver(self, name="can_driver", module="exo_ros.nodes.can_driver", fault="",
                     extra=(), env=None):
        since = time.monotonic()
        self.driver = NodeProcess(module, [*self._driver_args, *extra], self.domain,
                                  self._log_dir, name=name, python_path=[str(SHIM)],
                                  env={"EXO_TEST_FAULT": fault, **(env or {})})
        wait_for(lambda: self.slave_since(since), 60,
                 lambda: "/slave/joint_states from the driver\n" + self.driver.log())
        if module.endswith("can_driver"):
            wait_for(lambda: self.commands.get_subscription_count() > 0, 10,
                     "the driver's /slave/joint_commands subscription")

    def plant_motor_modes(self, since):
        """{joint: motor_mode} from the plant's diagnostics that arrived after `since`."""
        modes = {}
        for joint in ("knee", "ankle"):
            st = self.status(f"sim_plant: {joint} motor", since)
            if st is not None:
                modes[joint] = {kv.key: kv.value for kv in st.values}["motor_mode"] == "True"
        return modes

    def hold(self):
        """A knee torque the plant feels, then the driver's exit must remove it (published
        until felt: a driver just started may not have matched the publisher yet, and a
        fixed publishing time would judge the host's DDS discovery, not the driver)."""
        self.command_until_felt(HELD)

    def assert_motors_stopped(self):
        """Zero torque at the plant and both motors out of motor mode, while the test still
        publishes commands (only the driver's own exit path can have stopped them)."""
        self.command(HELD, 0.0, seconds=0.3)
        assert abs(self.sim()["knee"][2]) < 0.05, self.driver.log()
        since = time.monotonic()
        modes = wait_for(lambda: (m := self.plant_motor_modes(since)) and len(m) == 2 and m,
                         5, "the plant's motor diagnostics")
        assert modes == {"knee": False, "ankle": False}, self.driver.log()

    def ended(self, code):
        """The driver's exit status was `code`; its last line."""
        assert self.driver.proc.wait(10) == code, self.driver.log()
        self.driver.stop(ok=(code,))
        return self.driver.log().strip().splitlines()[-1]


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    s = ExitSuite(tmp_path_factory.mktemp("driver_exits"),
                  driver_args=["-p", f"stop_time:={STOP_TIME}",
                               "-p", f"stop_support_time:={SUPPORT_TIME}"],
                  plant_args=["-p", "plant.initial_knee:=0.8"])
    yield s
    s.close()


@pytest.fixture
def fresh(suite):
    """No e-stop, and a running driver (a test that ended it starts another at its end)."""
    suite.estop_pub.publish(Bool(data=False))
    if not suite.driver.running():
        suite.driver.stop(ok=(suite.driver.proc.returncode,))
        suite.start_driver(name=f"can_driver_{time.monotonic_ns()}")
    wait_for(lambda: suite.probe.lifecycle_state("can_driver") == "active", 30,
             lambda: "can_driver active\n" + suite.driver.log())
    return suite


@pytest.mark.parametrize("sig,status", [(signal.SIGHUP, 129), (signal.SIGQUIT, 131)],
                         ids=["SIGHUP", "SIGQUIT"])
def test_hangup_and_quit_stop_the_motors_before_exit(fresh, sig, status):
    """A closed terminal / lost SSH session, Ctrl-\\: the same safe stop as Ctrl-C."""
    s = fresh
    s.hold()
    s.driver.proc.send_signal(sig)
    s.assert_motors_stopped()
    assert s.ended(status) == (f"[INFO] exo_ros can_driver: stopped by {sig.name} "
                               f"({STOP_SIGNALS[sig].why}): safe stop done; exit status "
                               f"{status}")
    s.start_driver(name=f"can_driver_after_{sig.name}")


def test_exo_slave_hangup_exits_motor_mode(suite):
    """exo_slave (controller and driver in one loop) has the same exit path."""
    s = suite
    s.driver.stop()
    s.start_driver(name="exo_slave", module="exo_ros.nodes.exo_slave")
    since = time.monotonic()
    modes = wait_for(lambda: (m := s.plant_motor_modes(since)) and len(m) == 2 and m, 10,
                     "the plant's motor diagnostics")
    assert modes == {"knee": True, "ankle": True}, s.driver.log()
    s.driver.proc.send_signal(signal.SIGHUP)
    s.assert_motors_stopped()
    assert s.ended(129).startswith("[INFO] exo_ros exo_slave: stopped by SIGHUP (")
    s.start_driver(name="can_driver_after_exo_slave")


def test_ctrl_z_is_refused_and_the_watchdogs_keep_running(fresh):
    """SIGTSTP would freeze the driver with the torque on: refused, said once in the log, and
    the driver keeps cycling: commands stop, its command watchdog zeroes the torque."""
    s = fresh
    s.hold()
    for sig in (signal.SIGTSTP, signal.SIGTTOU, signal.SIGTSTP):
        s.driver.proc.send_signal(sig)
    time.sleep(0.3)
    with open(f"/proc/{s.driver.pid}/stat") as stat:
        assert stat.read().split(") ")[1][0] != "T", "the driver was stopped (paused)"
    s.command(HELD, 0.0, seconds=0.5)
    assert s.sim()["knee"][2] == pytest.approx(HELD, abs=0.1)  # still driving
    silent = time.monotonic()
    wait_for(lambda: abs(s.sim()["knee"][2]) < 0.05, 3.0,
             "the command watchdog's zero torque after the commands stopped")
    assert time.monotonic() - silent < 1.5  # command_timeout 0.4 s: not frozen
    log = s.driver.log()
    assert log.count("refused: a process that drives motors cannot be paused") == 1, log
    assert s.driver.running()


def test_an_exception_in_a_callback_stops_the_motors_and_exits_1(suite):
    s = suite
    s.driver.stop()
    s.start_driver(name="can_driver_command_fault", fault="command")
    s.hold()
    s.command(0.0, names=("raise",))
    s.assert_motors_stopped()
    assert s.ended(1) == ("[FATAL] exo_ros can_driver: unhandled exception in a callback: "
                          "RuntimeError: injected: a bug in the command callback; safe stop "
                          "done; exit status 1")
    assert "Traceback" in s.driver.log()
    s.start_driver(name="can_driver_after_command_fault")


def test_an_exception_in_another_thread_stops_the_motors_and_exits_1(suite, tmp_path):
    s = suite
    s.driver.stop()
    trigger = tmp_path / "raise-now"
    s.start_driver(name="can_driver_thread_fault", fault="thread",
                   env={"EXO_TEST_FAULT_TRIGGER": str(trigger)})
    s.hold()
    trigger.touch()
    s.assert_motors_stopped()
    assert s.ended(1) == ("[FATAL] exo_ros can_driver: unhandled exception in thread 'worker': "
                          "RuntimeError: injected: a bug in a worker thread; safe stop done; "
                          "exit status 1")
    s.start_driver(name="can_driver_after_thread_fault")


def test_an_exception_in_the_safe_stop_still_stops_the_motors(suite, tmp_path):
    """The pose recording runs before the motors are stopped: its failure must not keep them
    driving (it had no try/finally)."""
    s = suite
    s.driver.stop()
    device = tmp_path / "exoskeleton.yaml"
    shutil.copy(config_path("exoskeleton.yaml"), device)
    s.start_driver(name="can_driver_pose_fault", fault="pose",
                   extra=["-p", "homing.check:=true", "-p", f"exoskeleton_file:={device}"])
    s.hold()
    s.driver.proc.send_signal(signal.SIGTERM)
    s.assert_motors_stopped()
    assert s.ended(1) == ("[FATAL] exo_ros can_driver: exception in the safe stop: "
                          "RuntimeError: injected: the pose recording raised; exit status 1")
    s.start_driver(name="can_driver_after_pose_fault")


def test_ctrl_c_during_the_estop_stop_lets_it_finish(fresh):
    """Category 1: the e-stop's motor-side damping runs to its end (at least the support
    time here), then zero torque and exit motor mode; Ctrl-C does not cut it to torque off."""
    s = fresh
    frames = EmulatedMotors(s.group, {}, interface="udp_multicast")  # a recorder only
    try:
        s.hold()
        s.estop_pub.publish(Bool(data=True))
        wait_for(lambda: (st := s.status("can_driver: bus", time.monotonic() - 0.3))
                 and st.message.startswith("STOPPING"), 3.0, "the controlled stop")
        pressed = time.time()
        s.driver.proc.send_signal(signal.SIGINT)
        assert s.driver.proc.wait(STOP_TIME + 5) == 0, s.driver.log()
    finally:
        frames.close()
    knee = load_device_file(config_path("exoskeleton.yaml")).motors["knee"]
    after = [m for m in frames.received if m.timestamp > pressed and m.arbitration_id == 1]
    exits = [m.timestamp for m in after
             if parse_special(bytes(m.data)) is SpecialFrame.EXIT_MOTOR_MODE]
    damping = [m.timestamp for m in after if parse_special(bytes(m.data)) is None
               and decode_command(bytes(m.data), knee.spec).kd > 0.0]
    assert exits, s.driver.log()
    print(f"exit motor mode {exits[0] - pressed:.2f} s after Ctrl-C, "
          f"{len(damping)} damping frames before it")
    assert damping and max(damping) < exits[0]
    # The e-stop began > 0 s before the signal; its support lasts SUPPORT_TIME: the stop went
    # on well after Ctrl-C, and within the stop's bound.
    assert exits[0] - pressed > 0.5 * SUPPORT_TIME, s.driver.log()
    assert exits[0] - pressed < STOP_TIME + 1.0
    log = s.driver.log()
    assert "stop requested during the e-stop's controlled stop: finishing it" in log, log
    s.driver.stop()
    s.estop_pub.publish(Bool(data=False))
    s.start_driver(name="can_driver_after_estop_signal")


def test_sim_plant_hangup_is_a_clean_stop(suite):
    """The plant too: its emulated motors stop with the process, one line, status 129."""
    s = suite
    s.driver.stop()
    s.plant.proc.send_signal(signal.SIGHUP)
    assert s.plant.proc.wait(10) == 129, s.plant.log()
    s.plant.stop(ok=(129,))
    assert s.plant.log().strip().splitlines()[-1] == (
        "[INFO] exo_ros sim_plant: stopped by SIGHUP (terminal closed or SSH session lost): "
        "safe stop done; exit status 129")


def test_master_leg_can_source_leaves_motor_mode_on_hangup(tmp_path):
    """`source: can`: the master frame's passive motors leave motor mode on SIGHUP."""
    group = fresh_group()
    device = load_device_file(config_path("exoskeleton.yaml"))
    motors = EmulatedMotors(group, {m.can_id: m.spec for m in device.motors.values()},
                            interface="udp_multicast")
    node = NodeProcess("exo_ros.nodes.master_leg", [
        "-p", f"patient_file:={ROOT / 'config/patients/subject2_65kg_170cm.yaml'}",
        "-p", "source:=can", "-p", "master_bus.interface:=udp_multicast",
        "-p", f"master_bus.channel:={group}"], fresh_domain(), tmp_path)
    try:
        wait_for(lambda: all(e.motor_mode for e in motors.emulators.values()), 60,
                 lambda: "the master motors in motor mode\n" + node.log())
        node.proc.send_signal(signal.SIGHUP)
        assert node.proc.wait(10) == 129, node.log()
        time.sleep(0.2)
        assert not any(e.motor_mode for e in motors.emulators.values()), node.log()
    finally:
        node.stop(ok=(129,))
        motors.close()
    assert node.log().strip().splitlines()[-1].startswith(
        "[INFO] exo_ros master_leg: stopped by SIGHUP")


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM], ids=["SIGHUP", "SIGTERM"])
def test_exo_can_selftest_leaves_no_motor_in_motor_mode(tmp_path, sig):
    """A tool that enables motors: a signal mid-test still sends exit motor mode."""
    group = fresh_group()
    device = load_device_file(config_path("exoskeleton.yaml"))
    motors = EmulatedMotors(group, {m.can_id: m.spec for m in device.motors.values()},
                            interface="udp_multicast")
    proc = subprocess.Popen([sys.executable, "-m", "exo_ros.cli.exo_can", "selftest",
                             "--interface", "udp_multicast", "--channel", group, "--no-input"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        wait_for(lambda: any(e.motor_mode for e in motors.emulators.values()), 30,
                 "a motor in motor mode")
        proc.send_signal(sig)
        out = proc.communicate(timeout=20)[0]
        time.sleep(0.2)
        assert not any(e.motor_mode for e in motors.emulators.values()), out
    finally:
        proc.kill()
        proc.wait()
        motors.close()
    assert proc.returncode == 128 + sig, out
    assert out.strip().splitlines()[-1] == (
        f"exo_can: stopped by {sig.name} ({STOP_SIGNALS[sig].why}): no motor left in motor "
        f"mode; exit status {128 + sig}"), out
