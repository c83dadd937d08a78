"""Every node's loops and watchdogs run on the steady clock (`exo_ros.nodes.clock.steady_timer`),
whatever use_sim_time says.

On the ROS clock a timer stops when use_sim_time is true and no /clock arrives: the driver's
bus cycle (its command timeout and reply checks with it) would stop while the motors keep the
last torque. The nodes are built in this process (rclpy, no other process) on a python-can
virtual bus; rclpy needs the isolated network namespace like the process tests.
"""

from __future__ import annotations

import itertools
import re
import threading
import time

import can
import pytest
from paths import PATIENTS, ROOT
from rosproc import fresh_domain, needs_netns

PATIENT = PATIENTS / "subject2_65kg_170cm.yaml"
_channels = itertools.count()


def test_no_node_creates_a_timer_on_the_ros_clock():
    """Only clock.steady_timer calls create_timer (a static guard for new timers)."""
    offenders = []
    for path in sorted((ROOT / "exo_ros" / "nodes").glob("*.py")):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"\bcreate_timer\(", line) and path.name != "clock.py":
                offenders.append(f"{path.name}:{n}: {line.strip()}")
    assert not offenders, offenders


@pytest.fixture
def context():
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=fresh_domain())
    yield ctx
    ctx.try_shutdown()


def _params(**values):
    from rclpy.parameter import Parameter

    return [Parameter(k.replace("__", "."), value=v) for k, v in values.items()]


def _spin(node, seconds: float) -> None:
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    executor.remove_node(node)


def _all_steady(node) -> list[str]:
    from rclpy.clock import ClockType

    return [str(t.clock.clock_type) for t in node.timers
            if t.clock.clock_type != ClockType.STEADY_TIME]




@pytest.mark.netns
@pytest.mark.ros
@needs_netns
def test_sim_plant_and_master_leg_keep_running_with_sim_time_and_no_clock(context):
    """use_sim_time true, no /clock: the plant still steps and the master still publishes."""
    from exo_ros.nodes.master_leg import MasterLegNode
    from exo_ros.nodes.sim_plant import SimPlantNode

    plant = SimPlantNode(context=context, parameter_overrides=_params(
        use_sim_time=True, patient_file=str(PATIENT), bus__interface="virtual",
        bus__channel=f"steady-{next(_channels)}", rate_hz=200.0))
    master = MasterLegNode(context=context, parameter_overrides=_params(
        use_sim_time=True, patient_file=str(PATIENT), rate_hz=100.0))
    try:
        assert _all_steady(plant) == [] and _all_steady(master) == []
        _spin(plant, 0.5)
        _spin(master, 0.5)
        assert plant.plant.scheduler.steps > 10
        assert master.ticks > 5
    finally:
        plant.close()
        plant.destroy_node()
        master.close()
        master.destroy_node()


@pytest.mark.netns
@pytest.mark.ros
@needs_netns
def test_driver_and_controller_timers_are_steady(context):
    """The driver's bus cycle (created at configure) and the controller's loop."""
    from exo_ros.calibration import load_device_file
    from exo_ros.canbus.emulator import AkMotorEmulator
    from exo_ros.device import config_path
    from exo_ros.nodes.can_driver import CanDriverNode
    from exo_ros.nodes.exo_controller import ExoControllerNode

    channel = f"steady-{next(_channels)}"
    device = load_device_file(config_path("exoskeleton.yaml"))
    emus = {m.can_id: AkMotorEmulator(m.can_id, m.spec) for m in device.motors.values()}
    bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def answer():
        while not stop.is_set():
            msg = bus.recv(0.01)
            if msg is not None and msg.arbitration_id in emus:
                emu = emus[msg.arbitration_id]
                reply = emu.handle(bytes(msg.data), time.monotonic())
                if reply is not None:
                    bus.send(can.Message(arbitration_id=emu.reply_arbitration_id, data=reply,
                                         is_extended_id=False))

    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    driver = CanDriverNode(context=context, parameter_overrides=_params(
        patient_file=str(PATIENT), bus__interface="virtual", bus__channel=channel,
        autostart=False))
    controller = ExoControllerNode(context=context, parameter_overrides=_params(
        patient_file=str(PATIENT)))
    try:
        driver.trigger_configure()
        assert driver.lifecycle_state() == "inactive"
        assert len(list(driver.timers)) >= 2  # bus cycle + diagnostics
        assert _all_steady(driver) == [] and _all_steady(controller) == []
    finally:
        driver.safe_stop()
        driver.destroy_node()
        controller.destroy_node()
        stop.set()
        thread.join(2)
        bus.shutdown()
