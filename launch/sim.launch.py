"""The simulated suite as four processes on SocketCAN vcan0 (a real ROS 2 Jazzy install).

    sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set vcan0 up
    ros2 launch exo_ros sim.launch.py patient:=/path/to/patient.yaml [exercise:=gait_like]

Arguments: patient (patient YAML), exoskeleton (device YAML), exercise (from exercises.yaml),
mode (exo_controller mode), channel (CAN channel, default vcan0), view (true: exo_view, the
session live in Foxglove at ws://127.0.0.1:8765), rviz (true: RViz on the patient's URDF).
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from exo_ros.nodes.launch_viewers import viewers
from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    """master_leg (trajectory) → exo_controller → can_driver ⇄ vcan0 ⇄ sim_plant."""
    config = PathJoinSubstitution([FindPackageShare("exo_ros"), "config"])
    patient = LaunchConfiguration("patient")
    exoskeleton = LaunchConfiguration("exoskeleton")
    bus = {"bus.interface": "socketcan", "bus.channel": LaunchConfiguration("channel")}
    files = [patient, exoskeleton]
    return LaunchDescription([
        DeclareLaunchArgument(
            "patient",
            default_value=PathJoinSubstitution([config, "patients", "subject2_65kg_170cm.yaml"]),
            description="patient parameters YAML"),
        DeclareLaunchArgument(
            "exoskeleton", default_value=PathJoinSubstitution([config, "exoskeleton.yaml"]),
            description="device parameters YAML"),
        DeclareLaunchArgument("exercise", default_value="knee_sine_20deg_0p5hz",
                              description="exercise name in exercises.yaml"),
        DeclareLaunchArgument("mode", default_value="follow",
                              description="exo_controller mode: off, gravity, follow, hold, "
                                          "assist, mirror_gait"),
        DeclareLaunchArgument("channel", default_value="vcan0", description="CAN channel"),
        Node(package="exo_ros", executable="sim_plant", name="sim_plant", output="screen",
             parameters=[*files, bus]),
        Node(package="exo_ros", executable="can_driver", name="can_driver", output="screen",
             parameters=[*files, {"homing.check": False}, bus]),  # a simulated plant
        Node(package="exo_ros", executable="exo_controller", name="exo_controller",
             output="screen", parameters=[*files, {"mode": LaunchConfiguration("mode")}]),
        Node(package="exo_ros", executable="master_leg", name="master_leg", output="screen",
             parameters=[*files, {"source": "trajectory",
                                  "exercise": LaunchConfiguration("exercise")}]),
        *viewers(files, patient),
    ])
