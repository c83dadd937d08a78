"""The nodes' clocks: every loop and watchdog on the steady clock, `use_sim_time` refused."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.timer import Timer

from exo_ros.schema import ConfigError


def steady_timer(node: Node, period: float, callback: Callable[[], None]) -> Timer:
    """A timer on the steady clock: loops and watchdogs never depend on ROS time.

    On the node's ROS clock a timer stops when `use_sim_time` is set and no /clock arrives:
    the bus cycle, the command timeout and the reply checks would stop while the motors keep
    their last torque.
    """
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


SIM_TIME_REFUSED = ("use_sim_time: true is refused: this node drives the motors on the steady "
                    "clock and stamps with the system clock; a simulated /clock must never pace "
                    "or stamp it")


def refuse_sim_time(node: Node) -> None:
    """`use_sim_time: true` stops the node at start (ConfigError) and is refused at run time."""
    if node.get_parameter("use_sim_time").value is True:
        raise ConfigError(f"node {node.get_name()}: {SIM_TIME_REFUSED}")

    def check(params: Sequence[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name == "use_sim_time" and param.value is True:
                return SetParametersResult(successful=False, reason=SIM_TIME_REFUSED)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(check)
