"""`realtime.*` parameters on a node process: what is asked for applies to the running node.

Run inside an isolated network namespace (scripts/in-netns.sh), like every node test. The
machine runs the tests as root, so SCHED_FIFO is granted (the refusal path is in
test_realtime.py).
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from paths import PATIENTS, ROOT
from rosproc import NodeProcess, Probe, fresh_domain, needs_netns, thread_policies, wait_for
from sensor_msgs.msg import JointState

from exo_ros.nodes.qos import STATE_QOS

pytestmark = [pytest.mark.netns, pytest.mark.ros, needs_netns]

PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"


def test_a_node_started_with_a_priority_runs_under_sched_fifo(tmp_path):
    domain = fresh_domain()
    node = NodeProcess("exo_ros.nodes.exo_controller",
                       ["-p", f"patient_file:={PATIENT}", "-p", "rate_hz:=100.0",
                        "-p", "realtime.priority:=10", "-p", "realtime.gc:=freeze"],
                       domain, tmp_path)
    probe = Probe(domain)
    try:
        probe.subscribe("/slave/joint_commands", JointState, STATE_QOS)
        wait_for(lambda: probe.received("/slave/joint_commands"), 30,
                 lambda: "exo_controller commands\n" + node.log())
        assert os.sched_getscheduler(node.pid) == os.SCHED_FIFO, node.log()
        assert os.sched_getparam(node.pid).sched_priority == 10
        threads = thread_policies(node.pid)
        assert len(threads) > 1  # DDS threads exist: they are real-time too
        assert set(threads.values()) == {(os.SCHED_FIFO, 10)}, threads
        log = node.log()
        assert "SCHED_FIFO priority 10 (" in log and "realtime: gc frozen" in log, log
        count = len(probe.received("/slave/joint_commands"))
        wait_for(lambda: len(probe.received("/slave/joint_commands")) > count + 20, 10,
                 "commands keep coming under SCHED_FIFO")
    finally:
        probe.close()
        assert node.stop() == 0, node.log()


def test_a_node_without_realtime_parameters_stays_sched_other(tmp_path):
    domain = fresh_domain()
    node = NodeProcess("exo_ros.nodes.exo_controller",
                       ["-p", f"patient_file:={PATIENT}", "-p", "rate_hz:=100.0"],
                       domain, tmp_path)
    probe = Probe(domain)
    try:
        probe.subscribe("/slave/joint_commands", JointState, STATE_QOS)
        wait_for(lambda: probe.received("/slave/joint_commands"), 30,
                 lambda: "exo_controller commands\n" + node.log())
        assert set(thread_policies(node.pid).values()) == {(os.SCHED_OTHER, 0)}
        assert "realtime:" not in node.log()
    finally:
        probe.close()
        assert node.stop() == 0, node.log()


def test_a_priority_out_of_range_stops_the_node_with_one_line():
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()), PYTHONPATH=str(ROOT),
               OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-m", "exo_ros.nodes.exo_controller", "--ros-args",
         "-p", f"patient_file:={PATIENT}", "-p", "realtime.priority:=99"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    fatal = [line for line in proc.stderr.splitlines() if line.startswith("[FATAL]")]
    assert len(fatal) == 1 and "realtime.priority" in fatal[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_the_parameters_are_declared_with_ranges_and_freeze_brings_its_collector():
    """In this process: a plain node gets `realtime.*` declared read-only with their ranges,
    and `gc: freeze` (automatic collection off) comes with the timer of explicit collections,
    without which the node's cyclic garbage would never be freed."""
    import gc

    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from exo_ros import realtime
    from exo_ros.nodes.run import apply_node_realtime

    context = Context()
    rclpy.init(context=context, domain_id=fresh_domain())
    node = Node("rt_probe", context=context,
                parameter_overrides=[Parameter("realtime.gc", value="freeze")])
    try:
        timers_before = len(list(node.timers))
        report = apply_node_realtime(node)
        assert report.gc_frozen and not gc.isenabled()
        assert len(list(node.timers)) == timers_before + 1
        assert node.realtime_gc.calls == 0
        descriptor = node.describe_parameter("realtime.priority")
        assert descriptor.read_only
        assert (descriptor.integer_range[0].from_value,
                descriptor.integer_range[0].to_value) == (0, realtime.MAX_PRIORITY)
        assert node.describe_parameter("realtime.gc").additional_constraints == (
            "one of: default, freeze")
    finally:
        realtime.restore_defaults()
        node.destroy_node()
        context.try_shutdown()
    assert gc.isenabled()
