"""The device file: validated once, with one line naming the source and the key."""

import math

import pytest

from exo_ros.device import config_path, load_device_file, validate_device
from exo_ros.patient import ConfigError, read_parameters_file

SHIPPED = config_path("exoskeleton.yaml")


@pytest.fixture
def params():
    return dict(read_parameters_file(SHIPPED))


def test_shipped_device_file_loads_with_its_mechanical_ranges():
    device = load_device_file(SHIPPED)
    assert device.bus.interface == "socketcan" and device.bus.channel == "can0"
    assert [m.can_id for m in device.motors.values()] == [1, 2]
    knee, ankle = device.motors["knee"], device.motors["ankle"]
    assert knee.position_range == pytest.approx((math.radians(-10), math.radians(160)), abs=1e-4)
    assert ankle.position_range == pytest.approx((math.radians(-55), math.radians(40)), abs=1e-4)
    # The simulated leg's anatomical stops lie inside the frame's range (sim_plant starts there).
    from exo_ros.nodes.sim_plant import PASSIVE_RANGE

    for joint, (lo, hi) in PASSIVE_RANGE.items():
        frame_lo, frame_hi = device.motors[joint].position_range
        assert frame_lo < lo and hi < frame_hi


def test_round_trip_through_parameters(params):
    device = validate_device(params, "x.yaml")
    again = validate_device(device.to_parameters(), "again")
    assert again.motors == device.motors and again.bus == device.bus


def test_mechanical_range_is_optional(params):
    for key in [k for k in params if k.endswith(("position_min", "position_max"))]:
        del params[key]
    device = validate_device(params, "x.yaml")
    assert device.motors["knee"].position_range == (-math.inf, math.inf)
    assert "motors.knee.position_min" not in device.to_parameters()


def test_temperature_none_must_be_explicit(params):
    """Replies without a temperature are only accepted when the file says so (the driver
    refuses them otherwise: test_driver_safety.py)."""
    device = validate_device(params, "x.yaml")
    assert device.motors["knee"].temperature_reported
    params["motors.knee.temperature"] = "none"
    device = validate_device(params, "x.yaml")
    assert not device.motors["knee"].temperature_reported
    assert device.motors["ankle"].temperature_reported
    assert device.to_parameters()["motors.knee.temperature"] == "none"
    assert validate_device(device.to_parameters(), "again").motors == device.motors


@pytest.mark.parametrize("key, value, message", [
    ("motors.knee.temperature", "off", "x.yaml: motors.knee.temperature: 'off' is not one of "
                                       "reported, none"),
    ("motors.knee.model", "AK99-1", "x.yaml: motors.knee.model: 'AK99-1' is not one of"),
    ("motors.knee.can_id", 0, "x.yaml: motors.knee.can_id: 0 outside the allowed range"),
    ("motors.ankle.can_id", 1, "x.yaml: motors: CAN ids must be distinct, got [1, 1]"),
    ("motors.knee.direction", 0, "x.yaml: motors.knee.direction: must be 1 or -1"),
    ("motors.knee.torque_limit", 500.0, "x.yaml: motors.knee.torque_limit: 500.0 outside"),
    ("motors.knee.torque_limit", 0.0, "x.yaml: motors.knee.torque_limit: must be positive"),
    ("motors.knee.position_min", 3.0, "x.yaml: motors.knee.position_min: 3 must be below "
                                      "position_max 2.7925"),
    ("motors.ankle.position_max", 7.0, "x.yaml: motors.ankle.position_max: 7.0 outside"),
    ("motors.ankle.position_max", "high", "x.yaml: motors.ankle.position_max: expected a number"),
    ("motors.knee.positon_max", 1.0, "x.yaml: motors.knee.positon_max: unknown key"),
    ("bus.bitrate", 123, "x.yaml: bus.bitrate: 123 outside the allowed range"),
    ("protocol", "canopen", "x.yaml: protocol: 'canopen' is not one of"),
])
def test_invalid_values_name_the_file_and_the_key(params, key, value, message):
    params[key] = value
    with pytest.raises(ConfigError) as info:
        validate_device(params, "x.yaml")
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)
