"""The optional viewers both launch files offer (`view:=true`, `rviz:=true`), written once.

Used by launch/sim.launch.py and launch/hardware.launch.py only. launch and launch_ros are
imported when the function runs, inside a `ros2 launch` (they are not on PyPI, so a module
that imported them at load would break every tool that walks the package).
"""

from __future__ import annotations

from typing import Any


def viewers(files: list[Any], patient: Any) -> list[Any]:
    """`view:=true`: exo_view (Foxglove, ws://127.0.0.1:8765); `rviz:=true`: RViz with
    robot_state_publisher on the patient's generated URDF (/slave/joint_states) and the
    master's translucent ghost under ``master/`` (/master/joint_states).
    """
    from launch.actions import DeclareLaunchArgument
    from launch.conditions import IfCondition
    from launch.substitutions import Command, LaunchConfiguration, PathJoinSubstitution
    from launch_ros.actions import Node
    from launch_ros.parameter_descriptions import ParameterValue
    from launch_ros.substitutions import FindPackageShare

    urdf = ParameterValue(Command(["exo_model urdf --patient ", patient]), value_type=str)
    rviz = IfCondition(LaunchConfiguration("rviz"))
    rviz_config = PathJoinSubstitution([FindPackageShare("exo_ros"), "config", "rviz",
                                        "exo.rviz"])
    return [
        DeclareLaunchArgument("view", default_value="false",
                              description="true: exo_view, the session live in Foxglove "
                                          "(ws://127.0.0.1:8765, read-only)"),
        DeclareLaunchArgument("rviz", default_value="false",
                              description="true: RViz with robot_state_publisher on the "
                                          "patient's URDF (a full ROS install)"),
        Node(package="exo_ros", executable="exo_view", name="exo_view", output="screen",
             parameters=[*files], condition=IfCondition(LaunchConfiguration("view"))),
        Node(package="robot_state_publisher", executable="robot_state_publisher",
             name="robot_state_publisher", parameters=[{"robot_description": urdf}],
             remappings=[("joint_states", "/slave/joint_states")], condition=rviz),
        Node(package="robot_state_publisher", executable="robot_state_publisher",
             name="master_state_publisher",
             parameters=[{"robot_description": urdf, "frame_prefix": "master/"}],
             remappings=[("joint_states", "/master/joint_states"),
                         ("robot_description", "/master/robot_description")], condition=rviz),
        Node(package="tf2_ros", executable="static_transform_publisher",
             name="master_ghost_root",
             arguments=["--frame-id", "base_link", "--child-frame-id", "master/base_link"],
             condition=rviz),
        Node(package="rviz2", executable="rviz2", name="rviz2", arguments=["-d", rviz_config],
             condition=rviz),
    ]
