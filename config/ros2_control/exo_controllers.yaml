# ros2_control on the exoskeleton: a route for ROS integrators (README "ros2_control").
# The URDF: exo_model urdf --patient PATIENT.yaml --ros2-control > exo_leg.urdf, whose
# <ros2_control> tag is the topic-based system (joint_state_topic_hardware_interface/
# JointStateTopicSystem, package topic_based_hardware_interfaces) on /slave/joint_commands and
# /slave/joint_states. can_driver stays the hardware and keeps every limit and watchdog (soft
# limits, torque limits, the command watchdog, the e-stop): ros2_control is one more command
# source, run in place of exo_controller (can_driver takes commands from one publisher only).
#
#   ros2 run exo_ros can_driver --ros-args --params-file PATIENT.yaml
#   ros2 run controller_manager ros2_control_node --ros-args \
#     --params-file exo_controllers.yaml -p robot_description:="$(cat exo_leg.urdf)"
#   ros2 run controller_manager spawner joint_state_broadcaster effort_controller
#
# The update rate is the driver's default command rate: can_driver's command watchdog
# (command_timeout, 50 ms) stops the motors if the torques stop coming.
controller_manager:
  ros__parameters:
    update_rate: 500  # Hz

    joint_state_broadcaster:
      type: joint_state_broadcaster/JointStateBroadcaster

    effort_controller:
      type: effort_controllers/JointGroupEffortController

effort_controller:
  ros__parameters:
    joints:
      - knee
      - ankle
