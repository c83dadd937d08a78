"""can_driver + sim_plant as two processes over python-can udp_multicast, watched over DDS.

Every fail-safe of the driver is provoked through the plant's fault injection (run-time
parameters) or the driver's inputs, and observed on /slave/joint_states, /sim/joint_states (the
plant's true torque) and /diagnostics. Runs inside an isolated network namespace.
"""

import math
import os
import shutil
import signal
import subprocess
import sys
import time

import can
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.duration import Duration
from rosproc import (
    PATIENTS,
    ROOT,
    NodeProcess,
    Probe,
    fresh_domain,
    fresh_group,
    needs_netns,
    wait_for,
)
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from exo_ros.canbus.bus import open_bus
from exo_ros.device import config_path
from exo_ros.model.dynamics import LegDynamics
from exo_ros.nodes.qos import ESTOP_QOS
from exo_ros.patient import load_patient_file

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"
KNEE, ANKLE = 0, 1


class Suite:
    """The two processes plus the probe, and helpers to read what they publish."""

    def __init__(self, tmp_path, driver_args=(), plant_args=()):
        self.plant = self.driver = self.probe = None
        try:
            self._start(tmp_path, driver_args, plant_args)
        except BaseException:
            self.close()  # a half-started suite must not leave its processes running
            raise

    def _start(self, tmp_path, driver_args, plant_args):
        self.domain = fresh_domain()
        self.group = fresh_group()
        bus = ["-p", "bus.interface:=udp_multicast", "-p", f"bus.channel:={self.group}",
               "-p", f"patient_file:={PATIENT}"]
        self.probe = Probe(self.domain)
        for topic in ("/slave/joint_states", "/sim/joint_states"):
            self.probe.subscribe(topic, JointState)
        self.probe.subscribe("/diagnostics", DiagnosticArray)
        self.commands = self.probe.publisher("/slave/joint_commands", JointState)
        # The lab's e-stop, released and latched (transient local): every driver this rig
        # starts knows the e-stop state once it discovers the probe, instead of waiting its
        # whole estop.startup_wait_s (2 s) for a publisher that never comes (test_estop
        # tests that wait and its refusals).
        self.estop_pub = self.probe.publisher("/estop", Bool, ESTOP_QOS)
        self.estop_pub.publish(Bool(data=False))
        self.plant = NodeProcess("exo_ros.nodes.sim_plant", [*bus, "-p", "publish_rate_hz:=200.0",
                                                             *plant_args], self.domain, tmp_path)
        wait_for(lambda: self.probe.last("/sim/joint_states"), 60,
                 lambda: "/sim/joint_states from the plant\n" + self.plant.log())
        self._driver_args = [
            # Generous timeouts: the test process publishes from Python and the plant answers
            # from Python on a shared 2-core machine, where a 250 ms freeze of one process
            # happens (a CI run latched REPLY_TIMEOUT at 252 ms); the watchdogs' exact timing
            # is unit-tested in test_canbus_driver.py, here only that each one trips.
            *bus, "-p", "homing.check:=false",  # the plant starts where each test puts it
            "-p", "rate_hz:=250.0", "-p", "reply_timeout:=0.5",
            "-p", "command_timeout:=0.4",
            "-p", "diagnostics_rate_hz:=10.0", *driver_args]
        self._log_dir = tmp_path
        self.start_driver()

    def start_driver(self, name="can_driver"):
        since = time.monotonic()
        self.driver = NodeProcess("exo_ros.nodes.can_driver", self._driver_args, self.domain,
                                  self._log_dir, name=name)
        wait_for(lambda: self.slave_since(since), 60,
                 lambda: "/slave/joint_states from the driver\n" + self.driver.log())
        wait_for(lambda: self.commands.get_subscription_count() > 0, 10,
                 "the driver's /slave/joint_commands subscription")

    def close(self):
        codes = tuple(proc.stop() if proc is not None else None
                      for proc in (self.driver, self.plant))
        if self.probe is not None:
            self.probe.close()
        return codes

    def command(self, knee=0.0, ankle=0.0, seconds=0.0, velocity=None, names=("knee", "ankle"),
                stamp_age=0.0, publisher=None):
        """Publish effort commands at ~200 Hz for `seconds` (once if 0), stamped `stamp_age`
        seconds in the past (the driver refuses stamps older than its command_timeout)."""
        end = time.monotonic() + seconds
        clock = self.probe.node.get_clock()
        while True:
            msg = JointState()
            msg.header.stamp = (clock.now() - Duration(seconds=stamp_age)).to_msg()
            msg.name = list(names)
            msg.effort = [float(knee), float(ankle)][: len(names)]
            if velocity is not None:
                msg.velocity = [float(v) for v in velocity][: len(names)]
            (publisher or self.commands).publish(msg)
            if time.monotonic() >= end:
                return
            time.sleep(0.005)

    def command_until_felt(self, knee, timeout=5.0):
        """Publish (`knee`, 0) commands until the plant's knee motor gives `knee` N·m (fails
        after `timeout` s with the bus status and the driver's log): for a recovery, where a
        freeze of the test process beyond command_timeout restarts the driver's ramp-in and a
        fixed publishing time would judge the host, not the driver."""
        def felt():
            self.command(knee, 0.0, seconds=0.05)
            state = self.sim()
            return state is not None and abs(state["knee"][2] - knee) <= 0.1
        wait_for(felt, timeout, lambda: f"{knee} N·m at the plant's knee (last {self.sim()}, "
                 f"bus {self.bus_value('fault')!r})\n" + self.driver.log()[-2000:], poll=0.0)

    def sim(self):
        msg = self.probe.last("/sim/joint_states")
        return None if msg is None else dict(zip(msg.name, zip(msg.position, msg.velocity,
                                                                msg.effort, strict=True),
                                                 strict=True))

    def slave_since(self, t):
        return self.probe.received("/slave/joint_states", since=t)

    def status(self, name, since=-1.0):
        return self.probe.status(name, since)

    def bus_value(self, key, since=-1.0):
        st = self.status("can_driver: bus", since)
        return None if st is None else {kv.key: kv.value for kv in st.values}.get(key)

    def wait_bus(self, predicate, timeout, what):
        def check():
            st = self.status("can_driver: bus", time.monotonic() - 0.5)
            return st if st is not None and predicate(st) else None
        return wait_for(check, timeout, lambda: what + "\n" + self.driver.log()[-2000:])

    def set_fault(self, **values):
        results = self.probe.set_parameters("sim_plant", **values)
        assert all(r.successful for r in results), [r.reason for r in results]

    def reactivate(self):
        assert self.probe.lifecycle("can_driver", "deactivate"), self.driver.log()[-2000:]
        assert self.probe.lifecycle("can_driver", "activate"), self.driver.log()[-2000:]


def make_suite(tmp_path, device_file=None) -> Suite:
    """`device_file`: the device file the driver is given (default: the shipped one)."""
    device_file = device_file or config_path("exoskeleton.yaml")
    return Suite(tmp_path,
                 # The model's free foot (no anatomical stops): equilibria as the model
                 # predicts. It hangs at -90°, past the real frame's ankle range, and the zero
                 # test zeroes wherever the knee is: the driver gets a frame without mechanical
                 # range checks (test_canbus_driver.py tests them).
                 driver_args=["-p", "gains.knee.kd:=1.5", "-p", "gains.ankle.kd:=0.2",
                              # 0.3 of 15 N·m: below the -6 N·m of the telemetry test, which
                              # this stop-less leg holds without turning over the top
                              "-p", "temperature_lost_derate:=0.3",
                              "-p", f"exoskeleton_file:={device_file}",
                              "-p", "motors.knee.position_min:=-6.0",
                              "-p", "motors.knee.position_max:=6.0",
                              "-p", "motors.ankle.position_min:=-6.0",
                              "-p", "motors.ankle.position_max:=6.0"],
                 plant_args=["-p", "plant.initial_knee:=0.0", "-p", "plant.initial_ankle:=0.0",
                             "-p", "plant.passive_limits:=false"])


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    s = make_suite(tmp_path_factory.mktemp("suite_can"))
    yield s
    s.close()


@pytest.fixture
def own_suite(tmp_path):
    """A plant and driver of the test's own, for a test that changes what the motors keep
    across tests (their zero): the module's plant would hand the new zero to every test after
    it, whose readings would then be offset from the plant's truth."""
    s = make_suite(tmp_path)
    yield s
    s.close()


@pytest.fixture
def healthy(suite):
    """Each test starts from an active driver, no plant fault, no e-stop."""
    suite.estop_pub.publish(Bool(data=False))
    suite.set_fault(fault__knee__drop_replies=False, fault__ankle__drop_replies=False,
                    fault__knee__error_code=0, fault__knee__temperature_c=-1.0,
                    fault__knee__reply_dlc=8)
    if suite.probe.lifecycle_state("can_driver") != "active" or suite.bus_value(
            "fault", time.monotonic() - 0.3) not in (None, "none"):
        suite.reactivate()
    suite.command(0.0, 0.0, seconds=0.2, velocity=(0.0, 0.0))
    return suite


def test_leg_falls_and_swings_to_hanging(healthy):
    """Released with zero torque from a raised pose, the leg falls and swings about 90°.

    Whatever ran before (the module's tests share one plant, in any order), an extension
    torque first raises the shank well above hanging; then, with zero torque and no motor-side
    damping, the lightly damped shank swings through hanging to about as far beyond.
    """
    suite = healthy
    # Raise the shank: −8 N·m holds it near 53° (test_constant_torque_...); more would turn
    # this stop-less leg over the top.
    suite.command(-8.0, 0.0, seconds=3.0, velocity=(0.0, 0.0))
    raised = suite.sim()["knee"][0]
    assert math.radians(30) < raised < math.radians(70), math.degrees(raised)
    start = time.monotonic()
    suite.command(0.0, 0.0, seconds=2.0)
    sim = [m.position[m.name.index("knee")]
           for m in suite.probe.received("/sim/joint_states", since=start)]
    assert min(sim) < math.radians(70) and max(sim) > math.radians(110)  # swings about 90°
    # A message carries only the joints with a fresh reply (one may hold the ankle alone).
    states = [m for m in suite.slave_since(start) if "knee" in m.name]
    assert set(states[0].name) <= {"knee", "ankle"} and states[0].header.stamp.sec > 0
    knees = [m.position[m.name.index("knee")] for m in states]
    assert math.radians(20) < min(knees) and max(knees) < math.radians(170)  # swinging
    # What the driver reports is the plant's state (through the 16-bit protocol).
    latest_slave = knees[-1]
    assert latest_slave == pytest.approx(suite.sim()["knee"][0], abs=math.radians(5))


def test_constant_torque_gives_the_model_equilibrium(healthy):
    """A constant knee torque holds the leg where the model says gravity balances it.

    The leg comes to rest there (motor-side damping; ~6 s on a quiet host). A host freeze
    longer than the command timeout drops the torque for a moment and the leg settles again,
    so the check waits for rest (knee within 0.2° over 1 s, up to 25 s), then compares: where
    it rests, not when, is the point.
    """
    s = healthy
    tau_knee = -8.0  # extension torque, N·m
    s.command(tau_knee, 0.0, seconds=6.0, velocity=(0.0, 0.0))
    deadline = time.monotonic() + 19.0
    while True:
        s.command(tau_knee, 0.0, seconds=0.5, velocity=(0.0, 0.0))
        last = [m.position[m.name.index("knee")] for m in s.probe.received(
            "/sim/joint_states", since=time.monotonic() - 1.0)]
        if len(last) > 20 and max(last) - min(last) < math.radians(0.2):
            break
        span = math.degrees(max(last) - min(last)) if last else math.nan
        assert time.monotonic() < deadline, (
            f"the knee never came to rest: its last 1 s spans {span:.2f}°\n"
            + s.driver.log()[-2000:])
    leg = load_patient_file(PATIENT).joint_space_leg()
    q1, q2 = LegDynamics(leg.model).equilibrium(-tau_knee, 0.0)
    knee_eq, ankle_eq = leg.frame.from_model(q1, q2)
    measured = s.sim()
    assert measured["knee"][0] == pytest.approx(knee_eq, abs=math.radians(2.0))
    assert measured["ankle"][0] == pytest.approx(ankle_eq, abs=math.radians(3.0))
    assert measured["knee"][2] == pytest.approx(tau_knee, abs=0.3)  # the motor's real torque


def test_command_timeout_zero_torque_and_warn(healthy):
    s = healthy
    s.command(-5.0, 0.0, seconds=1.0, velocity=(0.0, 0.0))
    assert abs(s.sim()["knee"][2]) > 3.0
    st = s.wait_bus(lambda st: st.level == DiagnosticStatus.WARN, 3.0, "command-timeout WARN")
    assert "no fresh command" in st.message
    wait_for(lambda: abs(s.sim()["knee"][2]) < 0.05, 2.0, "zero torque after the timeout")


def test_nonfinite_and_unknown_commands_rejected(healthy):
    s = healthy
    before = int(s.bus_value("nonfinite_commands") or 0)
    unknown = int(s.bus_value("unknown_joints") or 0)
    s.command(math.nan, 0.0, seconds=0.3)
    s.command(3.0, 0.0, seconds=0.3, names=("hip", "ankle"))
    s.wait_bus(lambda st: int({kv.key: kv.value for kv in st.values}["nonfinite_commands"])
               > before, 3.0, "nonfinite command counter")
    s.wait_bus(lambda st: int({kv.key: kv.value for kv in st.values}["unknown_joints"])
               > unknown, 3.0, "unknown joint counter")
    assert abs(s.sim()["knee"][2]) < 0.05  # nothing reached the knee motor


def test_lost_motor_faults_and_recovers_only_through_lifecycle(healthy):
    s = healthy
    s.command(-5.0, 0.0, seconds=0.5, velocity=(0.0, 0.0))
    s.set_fault(fault__ankle__drop_replies=True)
    st = s.wait_bus(lambda st: st.level == DiagnosticStatus.ERROR, 3.0, "reply-timeout ERROR")
    assert "REPLY_TIMEOUT" in st.message and "ankle" in st.message
    s.command(-5.0, 0.0, seconds=0.5, velocity=(0.0, 0.0))
    assert abs(s.sim()["knee"][2]) < 0.05  # the healthy knee motor is stopped too
    failed = s.probe.call("/can_driver/reset", Trigger)  # the ankle is still silent
    assert not failed.success and "ankle" in failed.message
    s.wait_bus(lambda st: st.level == DiagnosticStatus.ERROR and "reset failed" in st.message,
               3.0, "a failed reset reported as ERROR")
    s.set_fault(fault__ankle__drop_replies=False)
    s.command(-5.0, 0.0, seconds=0.5, velocity=(0.0, 0.0))
    assert abs(s.sim()["knee"][2]) < 0.05  # no silent recovery
    response = s.probe.call("/can_driver/reset", Trigger)
    assert response.success, response.message
    s.command_until_felt(-5.0)


def test_fatal_error_code_stops_and_exits_motor_mode(healthy):
    s = healthy
    s.command(-4.0, 0.0, seconds=0.5)
    s.set_fault(fault__knee__error_code=2)
    st = s.wait_bus(lambda st: "MOTOR_ERROR" in st.message, 3.0, "MOTOR_ERROR")
    assert st.level == DiagnosticStatus.ERROR
    t = time.monotonic()
    s.command(-4.0, 0.0, seconds=0.5)
    assert abs(s.sim()["knee"][2]) < 0.05
    assert not s.slave_since(t + 0.2)  # motor mode off: the motors are silent


def test_over_temperature_derates_then_faults(healthy):
    s = healthy
    s.set_fault(fault__knee__temperature_c=70.0)
    s.command(-10.0, 0.0, seconds=1.0)  # no velocity: pure torque, no motor-side damping
    knee = wait_for(lambda: s.status("can_driver: knee motor", time.monotonic() - 0.5), 5.0,
                    "knee motor diagnostics")
    assert knee.level == DiagnosticStatus.WARN and "derated" in knee.message
    # Patient limit 15 N·m derated to half at 70 °C (soft 60, hard 80): −7.5 N·m delivered.
    assert s.sim()["knee"][2] == pytest.approx(-7.5, abs=0.4)
    s.set_fault(fault__knee__temperature_c=85.0)
    s.wait_bus(lambda st: "OVER_TEMPERATURE" in st.message, 3.0, "OVER_TEMPERATURE fault")


def test_a_motor_that_stops_reporting_its_temperature_is_derated_and_warned(healthy):
    """The knee's replies turn 6-byte mid-session (no temperature, no error byte; set on
    sim_plant): WARN with the last known temperature, a log line, and the torque derated to
    temperature_lost_derate (0.3 of the patient's 15 N·m here), latched until re-activation."""
    s = healthy
    s.command(-6.0, 0.0, seconds=1.2)
    assert s.sim()["knee"][2] == pytest.approx(-6.0, abs=0.2)
    try:
        s.set_fault(fault__knee__reply_dlc=6)
        s.command(-6.0, 0.0, seconds=1.0)
        knee = s.status("can_driver: knee motor", time.monotonic() - 0.5)
        assert knee.level == DiagnosticStatus.WARN, knee.message
        assert knee.message.startswith("temperature no longer reported (last ")
        assert knee.message.endswith(" °C): torque derated to 30%")
        values = {kv.key: kv.value for kv in knee.values}
        assert values["temperature_c"].endswith(" (last known)")
        assert s.sim()["knee"][2] == pytest.approx(-4.5, abs=0.2)
        assert "knee (id 1) stopped reporting its temperature and error code" in s.driver.log()
    finally:
        s.set_fault(fault__knee__reply_dlc=8)
    s.command(-6.0, 0.0, seconds=0.5)
    assert s.sim()["knee"][2] == pytest.approx(-4.5, abs=0.2)  # latched until re-activation
    s.reactivate()
    s.command(-6.0, 0.0, seconds=1.2)
    assert s.sim()["knee"][2] == pytest.approx(-6.0, abs=0.2)


def test_the_motors_own_over_temperature_flag_is_a_latched_fault(healthy):
    """Error code 1 in the knee's replies (set on sim_plant) at 25 °C: a latched
    OVER_TEMPERATURE fault with zero torque (it was a warning with full torque)."""
    s = healthy
    s.command(-6.0, 0.0, seconds=1.2)
    assert s.sim()["knee"][2] == pytest.approx(-6.0, abs=0.2)
    s.set_fault(fault__knee__error_code=1)
    st = s.wait_bus(lambda st: "OVER_TEMPERATURE" in st.message, 3.0, "OVER_TEMPERATURE")
    assert st.level == DiagnosticStatus.ERROR
    assert "knee (id 1) reports over-temperature (error code 1)" in st.message
    s.command(-6.0, 0.0, seconds=0.5)
    assert abs(s.sim()["knee"][2]) < 0.05  # the emulated motor keeps its output: the driver
    s.set_fault(fault__knee__error_code=0)
    s.command(-6.0, 0.0, seconds=0.5)
    assert abs(s.sim()["knee"][2]) < 0.05  # latched


def test_torque_pushing_the_knee_past_its_hard_range_is_cut_from_the_drivers_reading(healthy):
    """A controller misled into pushing the knee past the patient's 120° (a spoofed
    /slave/joint_states, say): +9 N·m of flexion would hold this leg near 133°. The driver
    cuts the outward torque from its own reading at the limit, so the plant's knee stays at
    120° (within the cycle's overshoot), and the cuts are counted in the diagnostics."""
    s = healthy
    limit = load_patient_file(PATIENT).limits["knee"].max_position
    start = time.monotonic()
    s.command(9.0, 0.0, seconds=4.0, velocity=(0.0, 0.0))
    knees = [m.position[m.name.index("knee")] for m in s.probe.received(
        "/sim/joint_states", since=start + 3.0)]
    assert knees and max(knees) < limit + math.radians(3.0), math.degrees(max(knees))
    assert max(knees) > limit - math.radians(5.0)  # it does push up to the limit
    knee = s.status("can_driver: knee motor", start)
    assert int({kv.key: kv.value for kv in knee.values}["range_cuts"]) > 0
    assert "knee measured at " in s.driver.log() and "further out is cut" in s.driver.log()
    s.command(0.0, 0.0, seconds=0.5, velocity=(0.0, 0.0))


def test_foreign_frames_ignored_and_counted(healthy):
    s = healthy
    before = int(s.bus_value("foreign_frames") or 0)
    with open_bus("udp_multicast", s.group) as bus:
        for i in range(50):
            # Foreign ids: dropped by the bus filter before Python (not counted); frames on our
            # reply id with a wrong DLC reach the parser and are counted.
            bus.send(can.Message(arbitration_id=0x123, data=bytes([i % 256, 1, 2])))
            bus.send(can.Message(arbitration_id=0, data=b"\x01\x02\x03"))
            time.sleep(0.002)
    s.command(-3.0, 0.0, seconds=1.0)
    counted = int(s.bus_value("foreign_frames")) - before
    # udp_multicast may drop a datagram on a loaded host (44 of 50 arrived once): counted is
    # what matters, not that none was lost on the way.
    assert counted >= 40
    assert s.bus_value("fault") == "none"
    assert s.sim()["knee"][2] == pytest.approx(-3.0, abs=0.1)


def test_estop_latched_until_reactivation(healthy):
    s = healthy
    s.command(-4.0, 0.0, seconds=0.6, velocity=(0.0, 0.0))
    s.estop_pub.publish(Bool(data=True))
    # Category 1: a controlled stop (motor-side damping) first, then zero torque and exit.
    s.wait_bus(lambda st: "STOPPING ESTOP" in st.message, 3.0, "the e-stop's controlled stop")
    s.wait_bus(lambda st: st.message.startswith("FAULT ESTOP"), 8.0, "the end of the stop")
    s.command(-4.0, 0.0, seconds=0.4)
    assert abs(s.sim()["knee"][2]) < 0.05
    s.estop_pub.publish(Bool(data=False))
    s.command(-4.0, 0.0, seconds=0.4)
    assert abs(s.sim()["knee"][2]) < 0.05  # released, still latched
    assert not s.probe.call("/can_driver/reset", Trigger).success  # only re-activation
    s.reactivate()
    s.command(-4.0, 0.0, seconds=1.2)
    assert s.sim()["knee"][2] == pytest.approx(-4.0, abs=0.1)


def test_second_command_publisher_is_a_fault_naming_it(healthy):
    """A second node on /slave/joint_commands (another controller, `ros2 bag play`): fault,
    zero torque, and the diagnostics name the publishers."""
    import rclpy

    s = healthy
    s.command(-5.0, 0.0, seconds=1.0)
    assert s.sim()["knee"][2] == pytest.approx(-5.0, abs=0.1)
    rogue = rclpy.create_node("rogue_commander", context=s.probe.context)
    try:
        pub = rogue.create_publisher(JointState, "/slave/joint_commands", 10)
        st = s.wait_bus(lambda st: "COMMAND_SOURCE" in st.message, 5.0, "COMMAND_SOURCE fault")
        assert "rogue_commander" in st.message and st.level == DiagnosticStatus.ERROR
        s.command(-5.0, 0.0, seconds=0.3, publisher=pub)
        s.command(-5.0, 0.0, seconds=0.3)
        assert abs(s.sim()["knee"][2]) < 0.05
    finally:
        rogue.destroy_node()
    # The next test needs the driver to see one publisher again before it re-activates.
    s.wait_bus(lambda st: {kv.key: kv.value for kv in st.values}["command_publishers"] == "1",
               10.0, "the second publisher gone from the graph")


def test_commands_with_old_stamps_are_not_executed(healthy):
    """A replayed bag: stamps older than command_timeout are refused and counted."""
    s = healthy
    before = int(s.bus_value("stale_commands") or 0)
    s.command(-5.0, 0.0, seconds=1.0, stamp_age=5.0)
    assert abs(s.sim()["knee"][2]) < 0.05
    s.wait_bus(lambda st: int({kv.key: kv.value for kv in st.values}["stale_commands"])
               > before + 50, 3.0, "stale command counter")
    s.command(-5.0, 0.0, seconds=1.2)  # fresh stamps: executed (ramped in)
    assert s.sim()["knee"][2] == pytest.approx(-5.0, abs=0.1), s.bus_value("fault")


def test_zero_only_when_inactive_and_lifecycle_cycle(own_suite):
    """With the shipped device file (a template) ~/zero is refused: nothing could record it,
    so the next start-up would run on another zero than the motors'; the lifecycle cycles."""
    s = own_suite
    wait_for(lambda: s.probe.lifecycle_state("can_driver") == "active", 30,
             lambda: "can_driver active\n" + s.driver.log())
    refused = s.probe.call("/can_driver/zero", Trigger)
    assert not refused.success and "inactive" in refused.message
    s.command(-4.0, 0.0, seconds=0.6, velocity=(0.0, 0.0))
    assert s.probe.lifecycle("can_driver", "deactivate")
    s.command(-4.0, 0.0, seconds=0.3)
    assert abs(s.sim()["knee"][2]) < 0.05  # deactivate: zero torque, motor mode off
    assert s.probe.lifecycle_state("can_driver") == "inactive"
    refused = s.probe.call("/can_driver/zero", Trigger)
    assert not refused.success and "exo_can zero --exoskeleton" in refused.message
    assert not config_path("exoskeleton.yaml").with_name("exoskeleton.calibration.yaml").exists()
    assert s.probe.lifecycle("can_driver", "activate")
    assert s.probe.lifecycle_state("can_driver") == "active"


def test_zero_is_recorded_beside_the_lab_device_file_and_needs_a_restart(tmp_path):
    """~/zero on a running can_driver with a lab device file: the zero is set (the plant's
    knee then reads 0 at its pose) and recorded in <device>.calibration.yaml as `exo_can
    zero --pose 0` records it; this process still has the old offsets, so activate is refused
    until a restart, which applies the record."""
    from exo_ros.calibration import calibration_path_for, read_calibration

    device_file = tmp_path / "lab_exoskeleton.yaml"
    shutil.copy(config_path("exoskeleton.yaml"), device_file)
    s = make_suite(tmp_path, device_file)
    try:
        wait_for(lambda: s.probe.lifecycle_state("can_driver") == "active", 30,
                 lambda: "can_driver active\n" + s.driver.log())
        assert s.probe.lifecycle("can_driver", "deactivate")
        response = s.probe.call("/can_driver/zero", Trigger)
        assert response.success, response.message
        assert "restart the node" in response.message
        records = read_calibration(calibration_path_for(device_file))
        assert set(records) == {"knee", "ankle"}
        assert all(r.method == "set_zero" and r.zero_offset == 0.0 for r in records.values())
        time.sleep(1.0)  # the motors are silent for a while after setting zero
        assert not s.probe.lifecycle("can_driver", "activate")
        assert s.probe.lifecycle_state("can_driver") == "inactive"
        assert "activate refused: a zero was set by ~/zero" in s.driver.log()
        assert s.driver.stop() == 0, s.driver.log()
        s.start_driver(name="can_driver_restarted")  # applies the record: may activate
        wait_for(lambda: s.probe.lifecycle_state("can_driver") == "active", 30,
                 lambda: "can_driver active after the restart\n" + s.driver.log())
    finally:
        s.close()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_zero_torque_before_exit(healthy, sig):
    s = healthy
    s.command(-5.0, 0.0, seconds=1.2)
    assert s.sim()["knee"][2] == pytest.approx(-5.0, abs=0.1), s.driver.log()
    # Keep commanding while the driver dies: only the driver's own exit path can stop it.
    s.driver.proc.send_signal(sig)
    s.command(-5.0, 0.0, seconds=1.0)
    assert s.driver.proc.wait(10) == 0, s.driver.log()
    assert abs(s.sim()["knee"][2]) < 0.05
    s.driver.stop()
    s.start_driver(name=f"can_driver_after_{sig.name}")


def test_invalid_patient_file_stops_with_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(PATIENT.read_text().replace("mass_kg: 65.0", "mass_kg: 650.0"))
    proc = NodeProcess("exo_ros.nodes.can_driver", ["-p", f"patient_file:={bad}",
                                                    "-p", "bus.interface:=virtual"],
                       fresh_domain(), tmp_path)
    assert proc.proc.wait(60) == 2
    log = proc.log()
    assert f"{bad}: patient.mass_kg: 650 outside the allowed range [20, 250]" in log
    assert "Traceback" not in log


def test_motor_without_temperature_is_announced_at_configure(tmp_path):
    """`motors.<joint>.temperature: none` runs that motor without thermal protection: the
    driver says so at every configure (here one that then fails: no motors on the bus)."""
    proc = NodeProcess("exo_ros.nodes.can_driver", [
        "-p", f"patient_file:={PATIENT}", "-p", "bus.interface:=virtual",
        "-p", f"exoskeleton_file:={config_path('exoskeleton.yaml')}",
        "-p", "motors.knee.temperature:=none", "-p", "autostart_retry_s:=0.0",
        "-p", "startup_timeout:=0.1"], fresh_domain(), tmp_path)
    try:
        wait_for(lambda: "configure failed" in proc.log(), 60, "the failed configure")
    finally:
        proc.stop()
    log = proc.log()
    assert "knee (id 1): motors.knee.temperature: none" in log
    assert "NO over-temperature protection" in log and "ankle (id 2): motors.ankle" not in log
    assert "Traceback" not in log


@pytest.mark.parametrize("node", ["can_driver", "exo_controller", "master_leg", "sim_plant"])
def test_params_file_that_is_not_yaml_stops_with_one_line(tmp_path, node):
    """rclpy.init would end in a traceback (RCLError "Couldn't parse params file")."""
    bad = tmp_path / "broken.yaml"
    bad.write_text(PATIENT.read_text().replace("mass_kg: 65.0", "mass_kg: [65.0"))
    line = next(i for i, text in enumerate(bad.read_text().splitlines(), 1) if "[65.0" in text)
    proc = subprocess.run([sys.executable, "-m", f"exo_ros.nodes.{node}", "--ros-args",
                           "--params-file", str(bad), "-p", "bus.interface:=virtual"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()),
                                   PYTHONPATH=str(ROOT)))
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    lines = [text for text in out.splitlines() if text.strip()]
    assert len(lines) == 1 and "Traceback" not in out, out
    assert str(bad) in lines[0] and "not valid YAML (line" in lines[0], out
    reported = int(lines[0].split("(line ")[1].split(")")[0])
    assert abs(reported - line) <= 1, out  # the parser notices at the next token
