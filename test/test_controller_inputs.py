"""exo_controller as a process checks its inputs like the driver checks its commands.

The probe (this process) plays the driver's /slave/joint_states and the master leg; a second
probe node is the intruder (a second publisher, a bag replay). Provoked from outside, each
test reads the controller's commands and diagnostics. Run inside an isolated network
namespace (scripts/in-netns.sh), like every node test.
"""

import math
import re
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from paths import PATIENTS
from rosproc import NodeProcess, Probe, fresh_domain, needs_netns, wait_for
from sensor_msgs.msg import JointState
from test_suite_session import Streamer, values

from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.qos import STATE_QOS
from exo_ros.patient import load_patient_file

pytestmark = [pytest.mark.netns, pytest.mark.ros, needs_netns]

PATIENT_FILE = PATIENTS / "subject2_65kg_170cm.yaml"
LEG = load_patient_file(PATIENT_FILE).joint_space_leg()
POSE = (math.radians(45.0), 0.0)
CONTROL = "exo_controller: control"
WARN, ERROR = DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def joint_state(probe, position, velocity=(0.0, 0.0), age=0.0):
    """A knee+ankle JointState stamped `age` s ago on the probe's clock."""
    msg = JointState(name=list(JOINT_NAMES), position=[float(v) for v in position],
                     velocity=[float(v) for v in velocity], effort=[0.0, 0.0])
    ns = probe.node.get_clock().now().nanoseconds - int(age * 1e9)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return msg


class Rig:
    """exo_controller with the probe as its driver (a still leg at POSE) and master; its
    watchdogs at 0.5 s, so that a stall of the shared host does not look like a refusal."""

    def __init__(self, log_dir, mode):
        self.domain = fresh_domain()
        self.node = NodeProcess("exo_ros.nodes.exo_controller", [
            "-p", f"patient_file:={PATIENT_FILE}", "-p", f"mode:={mode}",
            "-p", "rate_hz:=250.0", "-p", "state_timeout:=0.5", "-p", "master_timeout:=0.5",
            "-p", "ramp_time:=0.3", "-p", "engage_time:=0.3", "-p", "diagnostics_rate_hz:=20.0",
            "-p", "state_lost_time:=5.0"], self.domain, log_dir)
        self.probe = Probe(self.domain)
        self.intruder = None
        self.probe.subscribe("/slave/joint_commands", JointState, STATE_QOS)
        self.probe.subscribe("/diagnostics", DiagnosticArray)
        self.slave_age = 0.0  # the stamps the "driver" sends, s old
        self.master = (POSE, (0.0, 0.0))  # (position, velocity) the "master" sends
        slave = self.probe.publisher("/slave/joint_states", JointState)
        self._streams = [Streamer(slave, lambda t: joint_state(self.probe, POSE,
                                                               age=self.slave_age))]
        if mode == "follow":
            master = self.probe.publisher("/master/joint_states", JointState)
            self._streams.append(Streamer(master, lambda t: joint_state(self.probe,
                                                                        *self.master)))

    def control(self, since):
        found = [st for arr in self.probe.received("/diagnostics", since) for st in arr.status
                 if st.name == CONTROL]
        return found[-1] if found else None

    def wait_control(self, predicate, timeout, what):
        def check():
            st = self.control(time.monotonic() - 0.2)
            return st if st is not None and predicate(st) else None
        return wait_for(check, timeout, lambda: f"{what}\n{self.node.log()[-3000:]}")

    def knee_commands(self, since):
        return [m.effort[0] for m in self.probe.received("/slave/joint_commands", since)]

    def torque_on(self, timeout=30.0):
        """Wait until the torque is fully ramped in; the knee command then."""
        self.wait_control(lambda st: values(st)["ramp"] == "1.00" and st.level < ERROR,
                          timeout, "torque ramped in")
        time.sleep(0.5)  # engaged
        # the latest command (a loaded host may deliver none in a short window: wait for one)
        return wait_for(lambda: self.knee_commands(time.monotonic() - 0.5), 5.0,
                        "a command after the ramp")[-1]

    def intrude(self, topic):
        """A second node publishing `topic` (a second driver or master, a bag replay)."""
        self.intruder = Probe(self.domain, name="intruder")
        pub = self.intruder.publisher(topic, JointState)
        pub.publish(joint_state(self.intruder, POSE))
        return pub

    def close(self):
        for stream in self._streams:
            stream.stop()
        for probe in (self.intruder, self.probe):
            if probe is not None:
                probe.close()
        assert self.node.stop() == 0, self.node.log()


@pytest.fixture
def follow(tmp_path):
    rig = Rig(tmp_path, "follow")
    yield rig
    rig.close()


@pytest.fixture
def gravity(tmp_path):
    rig = Rig(tmp_path, "gravity")
    yield rig
    rig.close()


def test_a_master_at_1e6_rad_s_is_refused_and_the_knee_torque_does_not_jump(follow):
    """The review case: 1e6 rad/s at the same pose moved the knee torque from −12 to +8 N·m in
    0.2 s. Refused → fallback hold: the knee torque stays its holding torque."""
    before = follow.torque_on()
    assert before == pytest.approx(LEG.gravity_torque(*POSE)[0], abs=0.5)
    t0 = time.monotonic()
    follow.master = (POSE, (1e6, 0.0))
    st = follow.wait_control(lambda st: st.level == WARN and "master refused" in st.message,
                             3.0, "WARN master refused")
    assert "1e+06 rad/s" in st.message and values(st)["mode"] == "hold"
    time.sleep(0.5)
    knee = follow.knee_commands(t0)
    # 250 Hz for 0.5 s at least: a loaded host delivers fewer, every one of them must hold
    assert len(knee) > 25 and max(abs(k - before) for k in knee) < 0.5, (min(knee), max(knee))
    assert values(follow.control(t0))["faults"] == "none"
    assert int(values(follow.control(t0))["master_refused"]) > 50
    assert "master sample refused: knee velocity 1e+06 rad/s" in follow.node.log()


def test_a_nan_master_is_the_fallback_not_a_category_0_drop_of_the_leg(follow):
    """A NaN master sample: hold (the slave's own feedback is still trusted), no NONFINITE
    fault, torque kept; the master back → following again, no ~/reset."""
    before = follow.torque_on()
    t0 = time.monotonic()
    follow.master = ((math.nan, 0.0), (0.0, 0.0))
    follow.wait_control(lambda st: st.level == WARN and "not finite" in st.message, 3.0,
                        "WARN master refused (not finite)")
    time.sleep(0.3)
    knee = follow.knee_commands(t0)
    assert knee and max(abs(k - before) for k in knee) < 0.5
    assert all(values(st)["faults"] == "none" for arr in follow.probe.received(
        "/diagnostics", t0) for st in arr.status if st.name == CONTROL)
    follow.master = (POSE, (0.0, 0.0))
    follow.wait_control(lambda st: values(st)["mode"] == "follow" and st.level < WARN, 3.0,
                        "following again")


def test_a_second_master_publisher_is_refused(follow):
    follow.torque_on()
    follow.intrude("/master/joint_states")
    # (the first count may come before the intruder's node name is discovered)
    st = follow.wait_control(lambda st: "2 publishers on /master/joint_states" in st.message
                             and "intruder" in st.message, 5.0,
                             "WARN master refused: 2 publishers, one the intruder")
    assert st.level == WARN and values(st)["mode"] == "hold"
    assert values(st)["faults"] == "none"


def test_a_second_slave_state_publisher_latches_zero_torque(gravity):
    """A second node on /slave/joint_states (a bag replay, a second driver): which one is the
    leg is unknown: FAULT STATE_SOURCE, zero torque at once (category 0), latched."""
    assert abs(gravity.torque_on()) > 1.0
    gravity.intrude("/slave/joint_states")
    st = gravity.wait_control(lambda st: "STATE_SOURCE" in values(st)["faults"], 5.0,
                              "FAULT STATE_SOURCE")
    assert st.level == ERROR
    t = time.monotonic()
    time.sleep(0.3)
    assert all(k == 0.0 for k in gravity.knee_commands(t))
    assert "FAULT STATE_SOURCE: 2 publishers on /slave/joint_states" in gravity.node.log()


@pytest.mark.parametrize("age", [10.0, -10.0])
def test_slave_samples_stamped_long_ago_or_in_the_future_are_dropped(gravity, age):
    """A replayed bag's old stamps (or a clock 10 s ahead) never refresh the slave's state:
    the samples are dropped and counted, the data goes stale: zero torque."""
    assert abs(gravity.torque_on()) > 1.0
    gravity.slave_age = age
    st = gravity.wait_control(lambda st: "slave data stale" in st.message, 3.0,
                              "ERROR slave data stale")
    assert int(values(st)["slave_refused_stamps"]) > 0
    t = time.monotonic()
    time.sleep(0.3)
    assert all(k == 0.0 for k in gravity.knee_commands(t))
    when = "old" if age > 0 else "in the future"
    assert re.search(rf"slave sample dropped: stamp (9\.9|10\.0)\d* s {when}", gravity.node.log())
