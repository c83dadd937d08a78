"""After a driver fault that keeps motor mode and its reset, exo_controller re-engages from the
measured pose, never towards a HOLD target captured before the fault.

sim_plant ⇄ CAN (udp_multicast) ⇄ can_driver ⇄ DDS ⇄ exo_controller, the probe playing the
master. The leg is lifted to knee 70° and held there (mode hold); the plant's knee motor then
reports under-voltage (error code 4: the driver latches MOTOR_ERROR, zero torque, motor mode
kept, the replies keep coming), the leg sinks; the error clears and the driver is reset. The
controller sees the fault on the driver's "can_driver: bus" status, so its torque is zero
during it and ramps in holding the pose the leg sank to. Before, it kept the 70° target and
the driver's reset ramped in the full lift towards it. Run inside scripts/in-netns.sh.
"""

import math
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from paths import PATIENTS
from rosproc import NodeProcess, Probe, fresh_domain, fresh_group, needs_netns, wait_for
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from test_controller_inputs import joint_state
from test_suite_session import Streamer, values

from exo_ros.nodes.qos import ESTOP_QOS, STATE_QOS
from exo_ros.patient import load_patient_file

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

PATIENT_FILE = PATIENTS / "subject2_65kg_170cm.yaml"
LEG = load_patient_file(PATIENT_FILE).joint_space_leg()
LIFTED = (math.radians(70.0), 0.0)  # a fall from higher swings the knee out of its range
DEG = math.radians(1.0)


def statuses(probe, name, since):
    return [st for arr in probe.received("/diagnostics", since) for st in arr.status
            if st.name == name]


def latest_pose(probe, window=0.5):
    """The latest (knee, ankle) of the last `window` s, joint by joint (a message of
    /slave/joint_states carries only the motors that replied since the last one); None when
    one of them was not heard."""
    latest = {}
    for m in probe.received("/slave/joint_states", time.monotonic() - window):
        latest.update(zip(m.name, m.position, strict=True))
    return (latest["knee"], latest["ankle"]) if {"knee", "ankle"} <= latest.keys() else None


def at_rest(probe, since):
    """The latest pose once the knee has stayed within 2° over the last 0.5 s (none of it
    before `since`), else None."""
    msgs = [m for m in probe.received("/slave/joint_states", max(time.monotonic() - 0.5, since))
            if "knee" in m.name]
    knee = [m.position[list(m.name).index("knee")] for m in msgs]
    pose = latest_pose(probe)
    return pose if len(knee) > 20 and max(knee) - min(knee) < 2 * DEG else None


@pytest.fixture
def chain(tmp_path):
    domain = fresh_domain()
    patient = ["-p", f"patient_file:={PATIENT_FILE}"]
    bus = ["-p", "bus.interface:=udp_multicast", "-p", f"bus.channel:={fresh_group()}",
           *patient]
    probe = Probe(domain)
    for topic in ("/slave/joint_states", "/slave/joint_commands"):
        probe.subscribe(topic, JointState, STATE_QOS)
    probe.subscribe("/diagnostics", DiagnosticArray)
    master = probe.publisher("/master/joint_states", JointState)
    # the e-stop released and latched: the driver starts without its 2 s wait for a state
    probe.publisher("/estop", Bool, ESTOP_QOS).publish(Bool(data=False))
    stream = Streamer(master, lambda t: joint_state(probe, LIFTED))
    procs = [NodeProcess("exo_ros.nodes.sim_plant", [*bus, "-p", "rate_hz:=500.0"], domain,
                         tmp_path)]
    try:
        # the driver's diagnostics at their default 2 Hz: its fault reaches the controller
        # because every change of it is published at once
        procs.append(NodeProcess("exo_ros.nodes.can_driver", [
            *bus, "-p", "rate_hz:=250.0", "-p", "reply_timeout:=0.5",
            "-p", "command_timeout:=0.5"], domain, tmp_path))
        wait_for(lambda: latest_pose(probe), 60, lambda: "/slave/joint_states\n" + procs[1].log())
        procs.append(NodeProcess("exo_ros.nodes.exo_controller", [
            *patient, "-p", "rate_hz:=250.0", "-p", "state_timeout:=0.5",
            "-p", "master_timeout:=0.5", "-p", "tracking_time:=2.0", "-p", "ramp_time:=0.3",
            "-p", "engage_time:=1.5", "-p", "diagnostics_rate_hz:=20.0",
            "-p", "state_lost_time:=10.0", "-p", "tracking_bound.knee:=0.7"], domain,
            tmp_path))
        yield probe, procs
    finally:
        stream.stop()
        for proc in reversed(procs):
            proc.stop()
        probe.close()


def set_params(probe, node, **values_):
    results = probe.set_parameters(node, **values_)
    assert results and all(r.successful for r in results), [r.reason for r in results]


def test_after_a_driver_fault_and_its_reset_torque_ramps_in_at_the_measured_pose(chain):
    probe, (_, _, controller) = chain
    wait_for(lambda: (p := latest_pose(probe)) and abs(p[0] - LIFTED[0]) < 4 * DEG
             and any(values(st)["ramp"] == "1.00" for st in statuses(
                 probe, "exo_controller: control", time.monotonic() - 0.2)),
             60, "the leg lifted to 70° and torque on\n" + controller.log()[-2000:])
    set_params(probe, "exo_controller", mode="hold")  # holds 70°
    time.sleep(1.0)
    pose = wait_for(lambda: latest_pose(probe), 5.0, "/slave/joint_states")
    assert abs(pose[0] - LIFTED[0]) < 4 * DEG
    t_fault = time.monotonic()
    set_params(probe, "sim_plant", fault__knee__error_code=4)  # under-voltage: motor mode kept
    wait_for(lambda: any(values(st)["fault"] == "MOTOR_ERROR" for st in statuses(
        probe, "can_driver: bus", t_fault)), 3.0, "the driver's MOTOR_ERROR")
    # The leg sinks at zero torque and settles (33° from the target: inside the tracking
    # bound, so the code before this change was not stopped by a TRACKING fault either).
    sunk = wait_for(lambda: at_rest(probe, t_fault + 0.5), 20.0, "the leg at rest after sinking")
    assert sunk[0] > LIFTED[0] + 10 * DEG, sunk  # it did sink
    seen = statuses(probe, "exo_controller: control", t_fault + 0.3)
    assert seen and all("driver fault MOTOR_ERROR: zero torque" in st.message
                        for st in seen), {st.message for st in seen}
    assert all(m.effort[0] == 0.0 for m in probe.received("/slave/joint_commands",
                                                          t_fault + 0.3))
    set_params(probe, "sim_plant", fault__knee__error_code=0)
    time.sleep(0.2)
    t_reset = time.monotonic()
    response = probe.call("/can_driver/reset", Trigger)
    assert response.success, response.message
    time.sleep(2.0)
    poses, latest = [], {}  # (stamp, (knee, ankle)) joint by joint, as the controller sees it
    for m in probe.received("/slave/joint_states", t_reset):
        latest.update(zip(m.name, m.position, strict=True))
        if {"knee", "ankle"} <= latest.keys():
            stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
            poses.append((stamp, (latest["knee"], latest["ankle"])))
    commands = probe.received("/slave/joint_commands", t_reset)
    assert len(commands) > 100 and len(poses) > 100  # 250 Hz for 2 s: 500 each, unloaded
    # Every command after the reset is the measured pose's holding torque at most (ramping
    # in), never the lift back to 70° (which saturates at the 15 N·m limit).
    worst = 0.0
    for cmd in commands:
        stamp = cmd.header.stamp.sec + 1e-9 * cmd.header.stamp.nanosec
        before = [q for t, q in poses if t <= stamp]
        if before:
            q = before[-1]
            worst = max(worst, abs(cmd.effort[0] - LEG.gravity_torque(q[0], q[1])[0]))
    print(f"sank to knee {math.degrees(sunk[0]):.1f}°; after the reset the knee command is "
          f"within {worst:.2f} N·m of the measured pose's holding torque")
    # The bug this guards against, the lift back to 70° after the reset, saturates at the
    # 15 N·m limit, ~10 N·m or more away. The hold's PD answering the leg's sag while torque
    # ramps in, paired with poses across two processes by stamp: measured 2.2-3.1 N·m.
    assert worst < 5.0
    # Where the leg comes to rest once the torque is on: a loaded host stretches the ramp-in
    # and the sag it lets happen, so the pose is judged when the leg has stopped moving, not at
    # a fixed time (a lift back towards 70° never comes to rest near the sunk pose).
    final = wait_for(lambda: at_rest(probe, t_reset + 1.0), 20.0, lambda: (
        f"the leg at rest after the reset: {latest_pose(probe)}\n" + controller.log()[-2000:]))
    assert abs(final[0] - sunk[0]) < 5 * DEG, (math.degrees(final[0]), math.degrees(sunk[0]))
    st = statuses(probe, "exo_controller: control", time.monotonic() - 0.2)[-1]
    assert values(st)["faults"] == "none" and values(st)["ramp"] == "1.00", st.message
    assert "driver" not in st.message
