"""exo_controller as a process: the gains it refuses, its exit path.

Run inside an isolated network namespace (scripts/in-netns.sh), like every node test.
"""

import math
import signal
import subprocess
import sys
import threading
import time

import pytest
from paths import PATIENTS, ROOT
from rosproc import NodeProcess, Probe, fresh_domain, needs_netns, wait_for
from sensor_msgs.msg import JointState

from exo_ros.nodes.qos import STATE_QOS

pytestmark = [pytest.mark.netns, pytest.mark.ros, needs_netns]

PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"


def run_controller(*params, timeout=60):
    import os

    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()), PYTHONPATH=str(ROOT),
               OPENBLAS_NUM_THREADS="1")
    args = [sys.executable, "-m", "exo_ros.nodes.exo_controller", "--ros-args",
            "-p", f"patient_file:={PATIENT}"]
    for p in params:
        args += ["-p", p]
    return subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_a_damping_gain_that_would_ring_at_the_loop_rate_is_refused_at_start():
    """kd·dt/I for the default ankle kd 0.7 on this patient's foot (I ≈ 0.0229 kg·m²) at
    50 Hz is 0.7 · 0.02 / 0.0229 = 0.61 > 0.5: refused with one line, exit status 2 (it used
    to be a warning and the foot rang)."""
    proc = run_controller("rate_hz:=50.0")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [line for line in proc.stderr.strip().splitlines() if line]
    assert len(lines) == 1, proc.stderr
    assert "gains.ankle.kd 0.7" in lines[0] and "50 Hz" in lines[0]
    assert "lower the kd to ≤ 0.573" in lines[0]


def test_a_damping_gain_that_would_ring_is_refused_at_run_time(tmp_path):
    domain = fresh_domain()
    node = NodeProcess("exo_ros.nodes.exo_controller",
                       ["-p", f"patient_file:={PATIENT}", "-p", "rate_hz:=100.0"], domain,
                       tmp_path)
    probe = Probe(domain)
    try:
        probe.subscribe("/slave/joint_commands", JointState, STATE_QOS)
        wait_for(lambda: probe.received("/slave/joint_commands"), 30, lambda: "exo_controller up\n"
                 + node.log())
        # at 100 Hz the ankle's limit is 0.5 · 0.0229 / 0.01 = 1.15 N·m·s/rad
        refused = probe.set_parameters("exo_controller", **{"gains.ankle.kd": 1.5})
        assert refused and not refused[0].successful
        assert "gains.ankle.kd 1.5" in refused[0].reason and "oscillate" in refused[0].reason
        accepted = probe.set_parameters("exo_controller", **{"gains.ankle.kd": 1.0})
        assert accepted and accepted[0].successful, accepted
    finally:
        probe.close()
        assert node.stop() == 0, node.log()


def test_the_last_command_on_exit_is_zero_torque(tmp_path):
    """On SIGINT the controller's last word to the driver is a zero command, so a driver that
    keeps its last command until its own timeout never holds a stale torque."""
    domain = fresh_domain()
    node = NodeProcess("exo_ros.nodes.exo_controller",
                       ["-p", f"patient_file:={PATIENT}", "-p", "mode:=gravity",
                        "-p", "state_timeout:=0.5"], domain, tmp_path)
    probe = Probe(domain)
    slave = probe.publisher("/slave/joint_states", JointState)
    stop = threading.Event()

    def stream():  # a still leg at knee 60°: gravity mode commands its holding torque
        while not stop.is_set():
            msg = JointState(name=["knee", "ankle"], position=[math.radians(60.0), 0.0],
                             velocity=[0.0, 0.0], effort=[0.0, 0.0])
            msg.header.stamp = probe.node.get_clock().now().to_msg()  # unstamped: dropped
            slave.publish(msg)
            time.sleep(0.005)

    thread = threading.Thread(target=stream, daemon=True)
    thread.start()
    try:
        probe.subscribe("/slave/joint_commands", JointState, STATE_QOS)
        wait_for(lambda: any(abs(m.effort[0]) > 1.0 for m in probe.received(
            "/slave/joint_commands")), 30, lambda: "a gravity torque command\n" + node.log())
        node.proc.send_signal(signal.SIGINT)
        node.proc.wait(10)
        time.sleep(0.3)
        last = probe.received("/slave/joint_commands")[-1]
        assert list(last.effort) == [0.0, 0.0] and list(last.name) == ["knee", "ankle"]
    finally:
        stop.set()
        thread.join(1.0)
        probe.close()
        assert node.stop() == 0, node.log()


def test_the_patient_is_declared_with_the_schema_of_the_file_validation(tmp_path):
    """`ros2 param describe /exo_controller patient.mass_kg`: the value in use, its range and
    description come from exo_ros.patient.patient_schema, the one the file validation uses."""
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import DescribeParameters, GetParameters

    from exo_ros.patient import patient_schema

    domain = fresh_domain()
    node = NodeProcess("exo_ros.nodes.exo_controller", ["-p", f"patient_file:={PATIENT}"],
                       domain, tmp_path)
    probe = Probe(domain)
    try:
        probe.subscribe("/slave/joint_commands", JointState, STATE_QOS)
        wait_for(lambda: probe.received("/slave/joint_commands"), 30, lambda: "exo_controller up\n"
                 + node.log())
        schema = {f.name: f for f in patient_schema({"knee": 25.0, "ankle": 15.0})}
        names = ["patient.mass_kg", "patient.side", "joint_limits.ankle.max_effort"]
        described = probe.call("/exo_controller/describe_parameters", DescribeParameters,
                               DescribeParameters.Request(names=names)).descriptors
        values = probe.call("/exo_controller/get_parameters", GetParameters,
                            GetParameters.Request(names=names)).values
        mass, side, effort = described
        assert mass.type == ParameterType.PARAMETER_DOUBLE and mass.read_only
        assert mass.description == schema["patient.mass_kg"].description
        lo, hi = schema["patient.mass_kg"].range
        assert (mass.floating_point_range[0].from_value,
                mass.floating_point_range[0].to_value) == (lo, hi)
        assert values[0].double_value == 65.0
        assert side.additional_constraints == "one of: left, right"
        assert values[1].string_value == "right"
        # the ankle's effort bound is the device's AK60-6 torque (15 N·m), not a copy
        assert effort.floating_point_range[0].to_value == 15.0
    finally:
        probe.close()
        assert node.stop() == 0, node.log()


def test_a_lost_state_timeout_not_longer_than_the_stale_one_is_refused():
    proc = run_controller("state_timeout:=0.5", "state_lost_time:=0.5")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "state_lost_time 0.5 s must exceed state_timeout 0.5 s" in proc.stderr
