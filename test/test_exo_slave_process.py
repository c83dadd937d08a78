"""`exo_slave` (exo_controller and can_driver composed, one loop) as a process: sim_plant over
python-can udp_multicast, master_leg playing the knee sine, watched over DDS, in an isolated
network namespace.

One session, in order: it follows the master from hanging, publishing every topic the two
nodes publish (a command per measurement, with the measurement's stamp); a stale master falls
back to hold; the e-stop removes the motors' torque; ~/reset and re-activation as documented.
Rates are modest (loop 250 Hz, plant 500 Hz, master 100 Hz) and the watchdogs generous
(0.5 s), as in test_suite_session.py: what is asserted holds at any rate the product supports.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rosproc import PATIENTS, NodeProcess, Probe, fresh_domain, fresh_group, needs_netns, wait_for
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from exo_ros.nodes.qos import ESTOP_QOS
from exo_ros.patient import load_patient_file

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

PATIENT_FILE = PATIENTS / "subject2_65kg_170cm.yaml"
LIMITS = load_patient_file(PATIENT_FILE).limits
STOP_TIME = 2.0  # s, exo_slave's stop_time (the controller's and the driver's e-stop stop)
DEG = math.radians(1.0)
WARN, ERROR = DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def values(status):
    return {kv.key: kv.value for kv in status.values}


def stamp_s(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def by_name(msg, field):
    return dict(zip(msg.name, getattr(msg, field), strict=False))


class Slave:
    """sim_plant, exo_slave and master_leg as processes, and the probe."""

    def __init__(self, log_dir):
        self.procs: dict[str, NodeProcess] = {}
        self.domain = fresh_domain()
        patient = ["-p", f"patient_file:={PATIENT_FILE}"]
        bus = ["-p", "bus.interface:=udp_multicast", "-p", f"bus.channel:={fresh_group()}",
               *patient]
        self.probe = Probe(self.domain)
        for topic in ("/master/joint_states", "/slave/joint_states", "/slave/joint_commands",
                      "/slave/patient_effort", "/sim/joint_states"):
            self.probe.subscribe(topic, JointState)
        self.probe.subscribe("/diagnostics", DiagnosticArray)
        self.estop_pub = self.probe.publisher("/estop", Bool, ESTOP_QOS)
        self.estop_pub.publish(Bool(data=False))
        # The plant starts at its default pose: knee hanging, the foot at its passive stop.
        self.procs["plant"] = NodeProcess("exo_ros.nodes.sim_plant",
                                          [*bus, "-p", "rate_hz:=500.0"], self.domain, log_dir)
        self.procs["slave"] = NodeProcess("exo_ros.nodes.exo_slave", [
            *bus, "-p", "rate_hz:=250.0", "-p", "reply_timeout:=0.5", "-p", "state_timeout:=0.5",
            "-p", "master_timeout:=0.5", "-p", "tracking_time:=1.0", "-p", "ramp_time:=0.3",
            "-p", "state_lost_time:=10.0", "-p", f"stop_time:={STOP_TIME}",
            "-p", "stop_support_time:=1.5",
            "-p", "diagnostics_rate_hz:=10.0"], self.domain, log_dir)
        self.procs["master"] = NodeProcess("exo_ros.nodes.master_leg", [
            *patient, "-p", "exercise:=knee_sine_20deg_0p5hz", "-p", "start_delay:=1.0",
            "-p", "rate_hz:=100.0"], self.domain, log_dir)

    def log(self, name="slave"):
        return self.procs[name].log()[-3000:]

    def status(self, name, since=-math.inf):
        return self.probe.status(name, since)

    def wait_status(self, name, predicate, timeout, what):
        def check():
            st = self.status(name, time.monotonic() - 0.3)
            return st if st is not None and predicate(st) else None
        return wait_for(check, timeout, f"{what}\n{self.log()}")

    def close(self):
        # One SIGINT each, the loop first (it stops the motors), and wait: a second SIGINT
        # after a node's safe stop, while Python exits, would kill it by the signal.
        for name in ("slave", "master", "plant"):
            self.procs[name].stop()
        self.probe.close()


@pytest.fixture(scope="module")
def slave(tmp_path_factory):
    s = Slave(tmp_path_factory.mktemp("exo_slave"))
    try:
        yield s
    finally:
        s.close()


def knee_tracking(s, start, end):
    """RMS of the slave knee (/slave/joint_states) minus the master's at the same stamp."""
    master = [m for m in s.probe.received("/master/joint_states")
              if start - 0.5 <= stamp_s(m) <= end + 0.5]
    slave = [m for m in s.probe.received("/slave/joint_states")
             if start <= stamp_s(m) <= end and len(m.name) == 2]
    assert len(master) > 100 and len(slave) > 100, (len(master), len(slave))
    mt = np.array([stamp_s(m) for m in master])
    ref = np.interp([stamp_s(m) for m in slave], mt, [by_name(m, "position")["knee"]
                                                       for m in master])
    knee = np.array([by_name(m, "position")["knee"] for m in slave])
    return float(np.sqrt(np.mean((knee - ref) ** 2))), float(knee.min()), float(knee.max())


def test_exo_slave_follows_stops_and_recovers(slave):
    s = slave
    control = "exo_controller: control"
    s.wait_status(control, lambda st: values(st)["mode"] == "follow" and values(st)["ramp"] ==
                  "1.00" and values(st)["engage"] == "1.00", 60, "exo_slave following")
    time.sleep(1.0)
    t0, start = time.monotonic(), s.probe.node.get_clock().now().nanoseconds * 1e-9
    time.sleep(4.0)  # two periods of the sine
    rms, low, high = knee_tracking(s, start, start + 3.9)
    print(f"knee RMS tracking error {math.degrees(rms):.2f}°, knee "
          f"{math.degrees(low):.1f}..{math.degrees(high):.1f}°")
    # 2° on a quiet host (the law's own lag); a loaded host's stalls leave the leg open-loop
    # for a moment: bounded by half the sine's amplitude, and by the tracking fault (none).
    assert rms < 10.0 * DEG
    assert low < 35.0 * DEG and high > 55.0 * DEG
    seen = s.probe.received("/diagnostics", since=t0)
    names = {st.name for arr in seen for st in arr.status}
    assert names >= {control, "exo_controller: torque", "exo_controller: model",
                     "exo_controller: e-stop", "can_driver: bus", "can_driver: e-stop",
                     "can_driver: knee motor", "can_driver: ankle motor"}
    faults = {values(st)["faults"] for arr in seen for st in arr.status if st.name == control}
    assert faults == {"none"}
    assert {values(st)["fault"] for arr in seen for st in arr.status
            if st.name == "can_driver: bus"} == {"none"}
    # One command per cycle, stamped like the measurement it was computed from (one loop).
    commands = s.probe.received("/slave/joint_commands", since=t0)
    states = s.probe.received("/slave/joint_states", since=t0)
    assert len(commands) > 100 and all(
        abs(by_name(c, "effort")[j]) <= LIMITS[j].max_effort for c in commands
        for j in ("knee", "ankle"))
    command_stamps = {(c.header.stamp.sec, c.header.stamp.nanosec) for c in commands}
    same = [(m.header.stamp.sec, m.header.stamp.nanosec) in command_stamps for m in states]
    assert sum(same) >= 0.9 * len(same)
    effort = s.probe.received("/slave/patient_effort", since=t0)
    assert len(effort) > 50 and list(effort[-1].name) == ["knee", "ankle"]
    assert all(math.isfinite(v) for m in effort for v in m.effort)

    # The master goes silent: hold where the leg is.
    s.procs["master"].stop()
    st = s.wait_status(control, lambda st: st.level == WARN and "master data stale" in
                       st.message, 3.0, "WARN master data stale")
    assert values(st)["mode"] == "hold" and values(st)["faults"] == "none"
    held_from = time.monotonic()
    time.sleep(1.5)
    knees = [by_name(m, "position")["knee"]
             for m in s.probe.received("/slave/joint_states", since=held_from)
             if len(m.name) == 2]
    assert len(knees) > 50 and max(knees) - min(knees) < 8.0 * DEG
    assert max(knees) < 75.0 * DEG  # held up, not hanging (90°)

    # The e-stop: the driver's controlled stop, then no torque at the motors.
    pressed = time.monotonic()
    s.estop_pub.publish(Bool(data=True))
    s.wait_status("can_driver: bus", lambda st: st.message.startswith("FAULT ESTOP"),
                  STOP_TIME + 3.0, "the end of the driver's controlled stop")

    def torque_off():
        sim = s.probe.timed("/sim/joint_states", since=time.monotonic() - 0.05)
        return sim and all(abs(v) < 0.05 for _, m in sim for v in m.effort) and sim[0][0]

    off_at = wait_for(torque_off, 2.0, "zero motor torque on /sim/joint_states")
    print(f"motor torque off {off_at - pressed:.2f} s after the e-stop")
    assert off_at - pressed < STOP_TIME + 1.0
    st = s.wait_status(control, lambda st: "ESTOP" in values(st)["faults"], 2.0,
                       "the controller's ESTOP fault")
    assert st.level == ERROR

    # Released: one ~/reset clears the controller; the driver's e-stop wants re-activation.
    s.estop_pub.publish(Bool(data=False))
    s.wait_status("can_driver: e-stop", lambda st: values(st)["engaged"] == "False", 3.0,
                  "the e-stop released")
    answer = s.probe.call("/exo_slave/reset", Trigger)
    assert not answer.success and "re-activate" in answer.message, answer.message
    s.wait_status(control, lambda st: values(st)["faults"] == "none", 2.0,
                  "the controller's fault cleared")
    assert s.probe.lifecycle("exo_slave", "deactivate")
    assert s.probe.lifecycle("exo_slave", "activate")
    s.wait_status("can_driver: bus", lambda st: values(st)["fault"] == "none" and
                  st.message == "enabled", 3.0, "the driver enabled again")
    s.wait_status(control, lambda st: values(st)["mode"] == "hold" and values(st)["ramp"] ==
                  "1.00", 5.0, "holding with torque again")
