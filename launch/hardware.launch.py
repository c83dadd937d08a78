"""The real device: master leg over CAN, controller, and the slave leg's CAN driver.

    sudo ip link set can0 up type can bitrate 1000000
    ros2 launch exo_ros hardware.launch.py patient:=/path/to/patient.yaml

The master leg's frame reads its motors in passive MIT mode (kp = kd = t_ff = 0) on
`master_channel` (default can1, a second bus); the slave leg's motors are on the device file's
bus (can0). Check the e-stop and the joint signs with the patient out of the device first.
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    """master_leg (can) → exo_controller → can_driver ⇄ can0."""
    config = PathJoinSubstitution([FindPackageShare("exo_ros"), "config"])
    files = [LaunchConfiguration("patient"), LaunchConfiguration("exoskeleton")]
    return LaunchDescription([
        DeclareLaunchArgument("patient", description="patient parameters YAML (required)"),
        DeclareLaunchArgument(
            "exoskeleton", default_value=PathJoinSubstitution([config, "exoskeleton.yaml"]),
            description="device parameters YAML"),
        DeclareLaunchArgument("master_channel", default_value="can1",
                              description="CAN channel of the master leg's frame"),
        DeclareLaunchArgument("mode", default_value="gravity",
                              description="exo_controller start mode (follow after checks)"),
        Node(package="exo_ros", executable="can_driver", name="can_driver", output="screen",
             parameters=files),
        Node(package="exo_ros", executable="exo_controller", name="exo_controller",
             output="screen", parameters=[*files, {"mode": LaunchConfiguration("mode")}]),
        Node(package="exo_ros", executable="master_leg", name="master_leg", output="screen",
             parameters=[*files, {"source": "can",
                                  "master_bus.interface": "socketcan",
                                  "master_bus.channel": LaunchConfiguration("master_channel")}]),
    ])
