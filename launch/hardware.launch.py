"""The real device: master leg over CAN, controller, and the slave leg's CAN driver.

    sudo ip link set can0 up type can bitrate 1000000
    exo_estop --heartbeat          # in its own terminal, first: the software e-stop
    ros2 launch exo_ros hardware.launch.py patient:=/path/to/patient.yaml

The slave side runs composed by default: one process, `exo_slave` (exo_controller's law inside
can_driver's bus cycle: measurement → command → frames in one cycle, no DDS hop; its services
are /exo_slave/reset and /exo_slave/zero), at `rate_hz:=1000.0`. Why: it is the arrangement
that holds the rate it is given. Under a two-core load with real-time scheduling the composed
loop kept 948–995 ticks/s of 1 kHz with no fault, while the four processes (master, controller,
driver, and the motors) needed the whole real-time share of two cores at 1 kHz and latched a
fault in three runs of four (bench/README.md, "Under load at 1 kHz", and "The loop's cost").
One process is one SCHED_FIFO thread to give a core, and nothing between the measurement and
the command but the computation. `composed:=false` runs can_driver + exo_controller instead
(development, a controller elsewhere); they keep their parameter files' rate (500 Hz by
default), which is what the separate processes hold, and `rate_hz` does not apply to them.
See the README (Composed slave loop) for when to use which. `view:=true` adds exo_view (the
session live in Foxglove at ws://127.0.0.1:8765, read-only, its own process); `rviz:=true`
RViz with robot_state_publisher on the patient's generated URDF and the master's ghost.

The master leg's frame reads its motors in passive MIT mode (kp = kd = t_ff = 0) on
`master_channel` (default can1, a second bus); the slave leg's motors are on the device file's
bus (can0). Check the e-stop and the joint signs with the patient out of the device first.

The e-stop deadman is on (`estop.heartbeat_timeout`, HEARTBEAT_TIMEOUT): can_driver and
exo_controller treat silence of the heartbeat (a fresh identified message on /estop/sources;
the anonymous /estop Bool is never one) as a press, so `exo_estop --heartbeat` must run and be
released before the driver starts (else it stays out of motor mode until released and
`ros2 service call /can_driver/reset std_srvs/srv/Trigger`).

Real-time hygiene is on (`realtime.*`, exo_ros/realtime.py): SCHED_FIFO (the driver,
whose watchdogs are the last line, above the master leg, above the controller), memory locked,
the start-up heap frozen out of the GC. It needs rtprio and memlock rights (a node that is
refused says so in one warning line and runs without). CPU affinity stays off: which core to
give a loop depends on the machine (isolcpus); pass `realtime.cpu` there.
"""

from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from exo_ros.nodes.launch_viewers import viewers
from launch import LaunchDescription

#: s without a heartbeat on /estop/sources before the driver and the controller treat it as
#: pressed.
HEARTBEAT_TIMEOUT = 0.5
#: Hz: the composed loop's default rate (launch argument `rate_hz`): the rate it holds under
#: load with real-time scheduling (see the module docstring).
COMPOSED_RATE_HZ = "1000.0"
#: SCHED_FIFO priority per node (1..98).
REALTIME_PRIORITY = {"can_driver": 80, "exo_slave": 80, "master_leg": 75, "exo_controller": 70}


def realtime(node: str) -> dict[str, object]:
    """The `realtime.*` parameters of `node` on the device."""
    return {"realtime.priority": REALTIME_PRIORITY[node], "realtime.lock_memory": True,
            "realtime.gc": "freeze"}


def generate_launch_description() -> LaunchDescription:
    """master_leg (can) → exo_slave ⇄ can0 (or → exo_controller → can_driver ⇄ can0)."""
    config = PathJoinSubstitution([FindPackageShare("exo_ros"), "config"])
    files = [LaunchConfiguration("patient"), LaunchConfiguration("exoskeleton")]
    composed = LaunchConfiguration("composed")
    driver = {"estop.heartbeat_timeout": HEARTBEAT_TIMEOUT,
              # finds the homing record beside it (exo_can zero)
              "exoskeleton_file": LaunchConfiguration("exoskeleton")}
    return LaunchDescription([
        DeclareLaunchArgument("patient", description="patient parameters YAML (required)"),
        DeclareLaunchArgument(
            "exoskeleton", default_value=PathJoinSubstitution([config, "exoskeleton.yaml"]),
            description="device parameters YAML"),
        DeclareLaunchArgument("master_channel", default_value="can1",
                              description="CAN channel of the master leg's frame"),
        DeclareLaunchArgument("mode", default_value="gravity",
                              description="exo_controller start mode (follow after checks)"),
        DeclareLaunchArgument("composed", default_value="true",
                              description="true (default): exo_slave, controller and driver in "
                                          "one loop, the arrangement that holds its rate; "
                                          "false: exo_controller + can_driver"),
        DeclareLaunchArgument("rate_hz", default_value=COMPOSED_RATE_HZ,
                              description="exo_slave's loop rate, Hz (composed only; the "
                                          "separate nodes keep their files' rate_hz)"),
        Node(package="exo_ros", executable="can_driver", name="can_driver", output="screen",
             parameters=[*files, {**driver, **realtime("can_driver")}],
             condition=UnlessCondition(composed)),
        Node(package="exo_ros", executable="exo_controller", name="exo_controller",
             output="screen", parameters=[*files, {"mode": LaunchConfiguration("mode"),
                                                   "estop.heartbeat_timeout": HEARTBEAT_TIMEOUT,
                                                   **realtime("exo_controller")}],
             condition=UnlessCondition(composed)),
        Node(package="exo_ros", executable="exo_slave", name="exo_slave", output="screen",
             parameters=[*files, {**driver, "mode": LaunchConfiguration("mode"),
                                  "rate_hz": LaunchConfiguration("rate_hz"),
                                  **realtime("exo_slave")}],
             condition=IfCondition(composed)),
        Node(package="exo_ros", executable="master_leg", name="master_leg", output="screen",
             parameters=[*files, {"source": "can",
                                  "master_bus.interface": "socketcan",
                                  "master_bus.channel": LaunchConfiguration("master_channel"),
                                  **realtime("master_leg")}]),
        *viewers(files, LaunchConfiguration("patient")),
    ])
