"""exo_slave's parameters: the union of exo_controller's and can_driver's, each declared once."""

from __future__ import annotations

import pytest

from exo_ros.canbus.supervisor import driver_config
from exo_ros.nodes.can_driver import driver_params
from exo_ros.nodes.exo_controller import controller_params
from exo_ros.nodes.exo_slave_params import DRIVER_FIXED, SHARED, driver_values, slave_params

JOINTS = ("knee", "ankle")


def test_every_parameter_of_both_nodes_is_declared_once():
    specs = slave_params(JOINTS)
    names = [s.name for s in specs]
    assert len(names) == len(set(names))
    control = {s.name: s for s in controller_params()}
    assert set(control) <= set(names)  # the controller's, under their own names
    for spec in driver_params(JOINTS):
        if spec.name in DRIVER_FIXED or spec.name.startswith("gains."):
            assert spec.name not in names or spec.name in control  # not the driver's
        elif spec.name in control:
            assert spec.name in SHARED or f"driver.{spec.name}" in names
        else:
            assert spec.name in names


def test_shared_parameters_take_both_ranges():
    specs = {s.name: s for s in slave_params(JOINTS)}
    driver = {s.name: s for s in driver_params(JOINTS)}
    control = {s.name: s for s in controller_params()}
    for name in SHARED:
        if driver[name].range is None:  # a string (estop.heartbeat_source): the same spec
            assert specs[name] == control[name] == driver[name]
            continue
        lo = max(driver[name].range[0], control[name].range[0])
        hi = min(driver[name].range[1], control[name].range[1])
        assert specs[name].range == (lo, hi)
    assert specs["rate_hz"].range == (10.0, 1900.0)  # the bus's bound, not the controller's
    assert specs["rate_hz"].reason(2000.0)


def test_the_driver_gets_its_values_under_its_own_names():
    values = {s.name: s.default for s in slave_params(JOINTS)}
    values.update({"driver.ramp_time": 0.25, "ramp_time": 1.5, "driver.stop_damping.knee": 3.0,
                   "stop_damping.knee": 12.0, "gains.knee.kp": 40.0, "rate_hz": 1000.0})
    got = driver_values(values, JOINTS)
    assert set(got) == {s.name for s in driver_params(JOINTS)}
    assert got["ramp_time"] == 0.25 and got["stop_damping.knee"] == 3.0
    assert got["gains.knee.kp"] == 0.0 and got["gains.ankle.kd"] == 0.0  # torque-only commands
    assert got["rate_hz"] == 1000.0 and got["command_timeout"] == DRIVER_FIXED["command_timeout"]
    assert driver_config(got).ramp_time == 0.25


def test_a_shared_stop_time_below_the_drivers_support_time_is_refused():
    values = {s.name: s.default for s in slave_params(JOINTS)}
    values["stop_time"] = 2.0  # stop_support_time stays at its 2 s default
    with pytest.raises(ValueError, match="stop_support_time"):
        driver_config(driver_values(values, JOINTS))
