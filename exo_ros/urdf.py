"""URDF of the patient's leg, so RViz, robot_state_publisher and other engines share the model.

Frames follow REP-103 (x forward, y left, z up). The thigh is fixed to `base_link` (the pelvis
centre) at the patient's thigh pitch, beside it on the patient's `side` (the slave leg);
`knee` and `ankle` are revolute joints whose positive direction is the anatomical one (knee
flexion, ankle dorsiflexion), so joint states from the topics drive the URDF as they are.
Link frames sit at the proximal joint, with the link along its local +x.

Built from a `Patient` (the model, the limits, the side and the name), so it sits beside
exo_ros.patient, above exo_ros.model (test/test_layers.py).
"""

from __future__ import annotations

import math
from xml.sax.saxutils import escape

from exo_ros.model.anthropometry import (
    FOOT_RADIUS_RATIO,
    SHANK_RADIUS_RATIO,
    body_density,
    frustum_small_radius,
)
from exo_ros.patient import Patient

THIGH_LENGTH_FRACTION = 0.245  # Drillis & Contini, Table 1
#: The hip joint's lateral offset from the pelvis centre (`base_link`), × height: half the hip
#: width of Drillis & Contini (0.191 H). REP-103: +y is left, so a left leg sits at +y.
HIP_OFFSET_FRACTION = 0.191 / 2


def _axial_inertia(mass: float, small: float, large: float) -> float:
    """Solid frustum about its own axis: (3/10) m (R⁵ − r⁵)/(R³ − r³)."""
    if abs(large - small) < 1e-12:
        return 0.5 * mass * large * large
    return 0.3 * mass * (large**5 - small**5) / (large**3 - small**3)


def _link(name: str, mass: float, com: float, inertia: float, axial: float, length: float,
          radius: float) -> str:
    return f"""  <link name="{name}">
    <inertial>
      <origin xyz="{com:.6f} 0 0" rpy="0 0 0"/>
      <mass value="{mass:.6f}"/>
      <inertia ixx="{axial:.8f}" ixy="0" ixz="0" iyy="{inertia:.8f}" iyz="0" izz="{inertia:.8f}"/>
    </inertial>
    <visual>
      <origin xyz="{length / 2:.6f} 0 0" rpy="0 {math.pi / 2:.6f} 0"/>
      <geometry><cylinder length="{length:.6f}" radius="{radius:.6f}"/></geometry>
    </visual>
    <collision>
      <origin xyz="{length / 2:.6f} 0 0" rpy="0 {math.pi / 2:.6f} 0"/>
      <geometry><cylinder length="{length:.6f}" radius="{radius:.6f}"/></geometry>
    </collision>
  </link>
"""


#: ros2_control's topic-based system (ros-controls/topic_based_hardware_interfaces): C++
#: hardware that talks to the device's own topics, since a Python hardware interface is not
#: possible. can_driver stays the hardware, with every limit and watchdog.
ROS2_CONTROL_PLUGIN = "joint_state_topic_hardware_interface/JointStateTopicSystem"
ROS2_CONTROL_COMMANDS = "/slave/joint_commands"
ROS2_CONTROL_STATES = "/slave/joint_states"
#: The system publishes only when the summed |position state − position command| exceeds this
#: threshold. An effort-only joint has no position command (it stays 0), so near 0 rad (a
#: straight knee, the ankle at its zero) the default 1e-5 would leave the torques unpublished
#: and can_driver's command watchdog would stop the motors: negative = always publish.
ROS2_CONTROL_TRIGGER_THRESHOLD = -1.0


def ros2_control_tag(joints: tuple[tuple[str, float], ...]) -> str:
    """The ``<ros2_control>`` tag for (joint, max effort N·m) pairs: an effort command
    interface bounded to ±max effort, position/velocity/effort state interfaces.
    """
    lines = ['  <ros2_control name="exo_slave" type="system">\n',
             "    <hardware>\n",
             f"      <plugin>{ROS2_CONTROL_PLUGIN}</plugin>\n",
             f'      <param name="joint_commands_topic">{ROS2_CONTROL_COMMANDS}</param>\n',
             f'      <param name="joint_states_topic">{ROS2_CONTROL_STATES}</param>\n',
             '      <param name="trigger_joint_command_threshold">'
             f"{ROS2_CONTROL_TRIGGER_THRESHOLD:g}</param>\n",
             '      <param name="sum_wrapped_joint_states">false</param>\n',
             "    </hardware>\n"]
    for name, effort in joints:
        lines += [f'    <joint name="{escape(name)}">\n',
                  '      <command_interface name="effort">\n',
                  f'        <param name="min">{-effort:.4f}</param>\n',
                  f'        <param name="max">{effort:.4f}</param>\n',
                  "      </command_interface>\n",
                  '      <state_interface name="position"/>\n',
                  '      <state_interface name="velocity"/>\n',
                  '      <state_interface name="effort"/>\n',
                  "    </joint>\n"]
    lines.append("  </ros2_control>\n")
    return "".join(lines)


def leg_urdf(patient: Patient, motor_torque: tuple[float, float] | None = None, *,
             ros2_control: bool = False) -> str:
    """The URDF text of the patient's leg (masses include the exoskeleton's added masses).

    Joint effort limits are the patient's `max_effort` (or the given motor torques if lower),
    damping is the model's viscous friction. Gravity is the consumer's (usually 9.81).
    `ros2_control` adds the tag of `ros2_control_tag` with the same effort limits.
    """
    model = patient.leg_model()
    rho = body_density(patient.mass_kg, patient.height_m)
    radii = []
    for mass, length, mu in (
        (model.mass1, model.length1, SHANK_RADIUS_RATIO),
        (model.mass2, model.length2, FOOT_RADIUS_RATIO),
    ):
        small = frustum_small_radius(mass, rho, length, mu)
        radii.append((small, small / mu))
    thigh = THIGH_LENGTH_FRACTION * patient.height_m
    knee, ankle = patient.limits["knee"], patient.limits["ankle"]
    efforts = [knee.max_effort, ankle.max_effort]
    if motor_torque is not None:
        efforts = [min(e, m) for e, m in zip(efforts, motor_torque, strict=True)]
    name = escape(f"exo_leg_{patient.id}_{patient.side}")
    hip_y = (1.0 if patient.side == "left" else -1.0) * HIP_OFFSET_FRACTION * patient.height_m
    parts = [
        '<?xml version="1.0"?>\n',
        f"<!-- Generated by exo_model urdf: patient {escape(patient.id)}, "
        f"{patient.mass_kg:g} kg, {patient.height_m:g} m, segment table "
        f"{escape(patient.segment_table)}, {escape(patient.side)} leg. Do not edit: "
        "regenerate. -->\n",
        f'<robot name="{name}">\n',
        '  <link name="base_link"/>\n',
        '  <link name="thigh">\n    <visual>\n'
        f'      <origin xyz="{thigh / 2:.6f} 0 0" rpy="0 {math.pi / 2:.6f} 0"/>\n'
        f'      <geometry><cylinder length="{thigh:.6f}" radius="0.06"/></geometry>\n'
        "    </visual>\n  </link>\n",
        '  <joint name="thigh_mount" type="fixed">\n'
        '    <parent link="base_link"/>\n    <child link="thigh"/>\n'
        f'    <origin xyz="0 {hip_y:.6f} 0" rpy="0 {-patient.thigh_pitch:.6f} 0"/>\n'
        "  </joint>\n",
        _link(
            "shank",
            model.mass1,
            model.lc1,
            model.inertia1,
            _axial_inertia(model.mass1, *radii[0]),
            model.length1,
            sum(radii[0]) / 2,
        ),
        '  <joint name="knee" type="revolute">\n'
        '    <parent link="thigh"/>\n    <child link="shank"/>\n'
        f'    <origin xyz="{thigh:.6f} 0 0" rpy="0 0 0"/>\n'
        '    <axis xyz="0 1 0"/>\n'
        f'    <limit lower="{knee.min_position:.6f}" upper="{knee.max_position:.6f}" '
        f'effort="{efforts[0]:.4f}" velocity="{knee.max_velocity:.4f}"/>\n'
        f'    <dynamics damping="{model.friction1:.6f}" friction="0"/>\n  </joint>\n',
        _link(
            "foot",
            model.mass2,
            model.lc2,
            model.inertia2,
            _axial_inertia(model.mass2, *radii[1]),
            model.length2,
            sum(radii[1]) / 2,
        ),
        # At ankle = 0 the foot's +x (heel to toes) is at a right angle to the shank, pointing
        # up when seated; +dorsiflexion turns the toes towards the shin, about −y.
        '  <joint name="ankle" type="revolute">\n'
        '    <parent link="shank"/>\n    <child link="foot"/>\n'
        f'    <origin xyz="{model.length1:.6f} 0 0" rpy="0 {-math.pi / 2:.6f} 0"/>\n'
        '    <axis xyz="0 -1 0"/>\n'
        f'    <limit lower="{ankle.min_position:.6f}" upper="{ankle.max_position:.6f}" '
        f'effort="{efforts[1]:.4f}" velocity="{ankle.max_velocity:.4f}"/>\n'
        f'    <dynamics damping="{model.friction2:.6f}" friction="0"/>\n  </joint>\n',
        ros2_control_tag((("knee", efforts[0]), ("ankle", efforts[1]))) if ros2_control
        else "",
        "</robot>\n",
    ]
    return "".join(parts)
