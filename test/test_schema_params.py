"""The patient and device files as a node declares them: every value with the schema's range.

`ros2 param describe <node> motors.knee.zero_offset` shows the range the file validation uses
(exo_ros.device.device_schema), and the declared value is the one in use; a misspelt device
key in a params file stops the node with one line. Run inside an isolated network namespace
(scripts/in-netns.sh), like every node test.
"""

import math
import os
import subprocess
import sys

import pytest
from paths import PATIENTS, ROOT
from rosproc import NodeProcess, Probe, fresh_domain, needs_netns, wait_for
from sensor_msgs.msg import JointState

from exo_ros.calibration import load_device_file
from exo_ros.device import device_schema
from exo_ros.nodes.qos import STATE_QOS
from exo_ros.patient import patient_schema

pytestmark = [pytest.mark.netns, pytest.mark.ros, needs_netns]

PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"
DEVICE = ROOT / "config" / "exoskeleton.yaml"


def test_every_patient_and_device_value_is_declared_with_its_range(tmp_path):
    """As the launch files start a node (both files as --params-file), with one value given
    as an integer where the schema says double (`joint_gear:=2` at the knee)."""
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import DescribeParameters, GetParameters

    device = load_device_file(DEVICE)
    patient_fields = patient_schema(device.torque_limits())
    device_fields = device_schema(device)
    declared = set(device.to_parameters()) | {f.name for f in device_fields
                                              if not f.required and f.default is not None}
    names = [f.name for f in patient_fields] + [f.name for f in device_fields
                                                if f.name in declared]
    domain = fresh_domain()
    node = NodeProcess("exo_ros.nodes.exo_controller",
                       ["--params-file", str(PATIENT), "--params-file", str(DEVICE),
                        "-p", "motors.knee.joint_gear:=2"], domain, tmp_path)
    probe = Probe(domain)
    try:
        probe.subscribe("/slave/joint_commands", JointState, STATE_QOS)
        wait_for(lambda: probe.received("/slave/joint_commands"), 30, lambda: "exo_controller up\n"
                 + node.log())
        described = probe.call("/exo_controller/describe_parameters", DescribeParameters,
                               DescribeParameters.Request(names=names)).descriptors
        values = probe.call("/exo_controller/get_parameters", GetParameters,
                            GetParameters.Request(names=names)).values
        fields = {f.name: f for f in [*patient_fields, *device_fields]}
        numeric = 0
        for name, d, v in zip(names, described, values, strict=True):
            assert d.read_only and d.description == fields[name].description, name
            if d.type == ParameterType.PARAMETER_DOUBLE:
                (r,) = d.floating_point_range
                lo, hi = fields[name].range
                if name != "motors.knee.torque_limit":  # the ceiling doubles with the gear
                    assert (r.from_value, r.to_value) == (lo, hi), name
                assert r.from_value <= v.double_value <= r.to_value, name
                numeric += 1
            elif d.type == ParameterType.PARAMETER_INTEGER:
                (r,) = d.integer_range
                assert r.from_value <= v.integer_value <= r.to_value, name
                numeric += 1
            else:
                assert d.type in (ParameterType.PARAMETER_STRING,
                                  ParameterType.PARAMETER_STRING_ARRAY), name
        assert numeric >= 40, names
        got = dict(zip(names, values, strict=True))
        # the integer given is declared as the double the schema says, the value in use
        assert got["motors.knee.joint_gear"].type == ParameterType.PARAMETER_DOUBLE
        assert got["motors.knee.joint_gear"].double_value == 2.0
        knee = dict(zip(names, described, strict=True))["motors.knee.torque_limit"]
        assert knee.floating_point_range[0].to_value == pytest.approx(
            2 * device.motors["knee"].spec.torque_abs_max)
        zero = dict(zip(names, described, strict=True))["motors.knee.zero_offset"]
        assert zero.floating_point_range[0].to_value == device.motors["knee"].spec.p_max
        assert got["bus.bitrate"].integer_value == device.bus.bitrate
        assert math.isclose(got["patient.mass_kg"].double_value, 65.0)
    finally:
        probe.close()
        assert node.stop() == 0, node.log()


def test_a_misspelt_device_key_in_a_params_file_stops_the_node(tmp_path):
    """`motors.kne.zero_offset` used to be declared and ignored: the knee kept the file's
    zero. Now one line naming the key, exit status 2."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()), PYTHONPATH=str(ROOT),
               OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-m", "exo_ros.nodes.exo_controller", "--ros-args",
         "--params-file", str(PATIENT), "--params-file", str(DEVICE),
         "-p", "motors.kne.zero_offset:=0.3"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [line for line in proc.stderr.strip().splitlines() if line]
    assert len(lines) == 1, proc.stderr
    assert "device parameters: motors.kne.zero_offset: unknown key" in lines[0]
