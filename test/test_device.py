"""The device file: validated once, with one line naming the source and the key."""

import math

import pytest

from exo_ros.calibration import load_device_file
from exo_ros.device import config_path, validate_device
from exo_ros.schema import ConfigError, read_parameters_file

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


@pytest.mark.parametrize("key", ["motors.knee.position_min", "motors.ankle.position_max"])
def test_mechanical_range_is_required(params, key):
    """No silent ±inf: without the frame's range neither the start-up check nor the driver's
    hard-range cut has anything to check against (issue 17)."""
    del params[key]
    with pytest.raises(ConfigError) as info:
        validate_device(params, "x.yaml")
    assert str(info.value).startswith(f"x.yaml: {key}: missing: give the frame's mechanical")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("offset", "direction", "ok"), [
    (0.0, 1, True), (9.7, 1, True), (-9.7, -1, True),
    # 11 rad + 160° = 13.8 rad, past the AK70-10's +12.5 rad field: the top of the range
    # cannot be commanded (the codec clamps p_des to 12.5 rad).
    (11.0, 1, False), (-11.0, -1, False), (-12.4, 1, False),
])
def test_zero_offset_that_puts_the_range_outside_the_position_field_is_refused(
        params, offset, direction, ok):
    params["motors.knee.zero_offset"] = offset
    params["motors.knee.direction"] = direction
    if ok:
        validate_device(params, "x.yaml")
        return
    with pytest.raises(ConfigError) as info:
        validate_device(params, "x.yaml")
    text = str(info.value)
    assert text.startswith(f"x.yaml: motors.knee.zero_offset: {offset:g} rad puts knee's range "
                           "-10.0°..160.0° at motor positions")
    assert "outside the MIT frame's position field -12.5..12.5 rad (AK70-10)" in text


def test_temperature_none_must_be_explicit(params):
    """Replies without a temperature are only accepted when the file says so (the driver
    refuses them otherwise: test_canbus_driver_safety.py)."""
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
    ("motors.knee.torque_limit", 500.0, "x.yaml: motors.knee.torque_limit: 500 outside"),
    ("motors.knee.torque_limit", 0.0, "x.yaml: motors.knee.torque_limit: must be positive"),
    ("motors.knee.position_min", 3.0, "x.yaml: motors.knee.position_min: 3 must be below "
                                      "position_max 2.7925"),
    ("motors.ankle.position_max", 7.0, "x.yaml: motors.ankle.position_max: 7 outside"),
    ("motors.ankle.position_max", "high", "x.yaml: motors.ankle.position_max: expected a number"),
    ("motors.knee.positon_max", 1.0, "x.yaml: motors.knee.positon_max: unknown key"),
    ("motors.kne.zero_offset", 0.3, "x.yaml: motors.kne.zero_offset: unknown key"),
    ("bus.bitrate", 123, "x.yaml: bus.bitrate: 123 outside the allowed range"),
    ("protocol", "canopen", "x.yaml: protocol: 'canopen' is not one of"),
])
def test_invalid_values_name_the_file_and_the_key(params, key, value, message):
    params[key] = value
    with pytest.raises(ConfigError) as info:
        validate_device(params, "x.yaml")
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)


# ----- firmware profiles ------------------------------------------------------------------------

def test_firmware_defaults_to_legacy_and_selects_the_ranges(params):
    device = validate_device(params, "x.yaml")
    assert {m.spec.firmware for m in device.motors.values()} == {"legacy"}
    assert device.motors["ankle"].spec.v_max == 45.0  # AK60-6, manual V1.0.8
    params["motors.ankle.firmware"] = "v3"
    params["motors.ankle.torque_limit"] = 12.0
    ankle = validate_device(params, "x.yaml").motors["ankle"].spec
    assert (ankle.firmware, ankle.p_max, ankle.v_max, ankle.t_max) == ("v3", 12.56, 60.0, 12.0)


@pytest.mark.parametrize(("extra", "message"), [
    ({"motors.knee.firmware": "V3.1"},
     "x.yaml: motors.knee.firmware: 'V3.1' is not one of legacy, v3"),
    ({"motors.knee.firmware": "v3"},
     "x.yaml: motors.knee.firmware: motor model AK70-10 with firmware v3: no reported MIT range"),
    ({"motors.ankle.firmware": "v3"},  # AK60-6 V3 spans ±12 N·m: 15 cannot be commanded
     "x.yaml: motors.ankle.torque_limit: 15 outside the allowed range [0, 12]"),
    ({"motors.knee.v3_speed_unit": "rpm"},
     "x.yaml: motors.knee.v3_speed_unit: 'rpm' is not one of deg_s10, erpm10"),
    ({"motors.knee.t_max": -3.0}, "x.yaml: motors.knee.t_max: -3 outside the allowed range"),
])
def test_firmware_errors_are_one_line(params, extra, message):
    params.update(extra)
    with pytest.raises(ConfigError) as err:
        validate_device(params, "x.yaml")
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


def test_explicit_ranges_win_and_round_trip(params):
    params.update({"motors.knee.firmware": "v3", "motors.knee.p_max": 12.5,
                   "motors.knee.v_max": 50.0, "motors.knee.t_max": 25.0,
                   "motors.knee.v3_speed_unit": "erpm10"})
    device = validate_device(params, "x.yaml")
    knee = device.motors["knee"].spec
    assert (knee.firmware, knee.t_min, knee.t_max, knee.v3_speed_unit) == (
        "v3", -25.0, 25.0, "erpm10")
    again = validate_device(device.to_parameters(), "again")
    assert again.motors == device.motors
    # Ranges equal to the registry's are not written out: changing the firmware on top of
    # the parameters then picks the new firmware's ranges instead of pinning the old ones.
    legacy = validate_device(dict(read_parameters_file(SHIPPED)), "x.yaml").to_parameters()
    assert not any(k.endswith(("p_max", "v_max", "t_max")) for k in legacy)


def test_session_firmware_substitutes_only_where_needed_and_says_so(params):
    from exo_ros.device import session_firmware

    device = validate_device(params, "x.yaml")
    overrides, notes = session_firmware(device, "v3")
    v3 = validate_device({**device.to_parameters(), **overrides}, "x.yaml")
    assert {m.spec.firmware for m in v3.motors.values()} == {"v3"}
    # Knee AK70-10: no V3 range reported -> the smallest documented V3 range covering 25 N·m.
    assert (v3.motors["knee"].spec.t_max, v3.motors["knee"].spec.v_max) == (54.0, 28.0)
    assert notes[0].startswith("knee: AK70-10 has no reported v3 range; this simulated session "
                               "uses the AK10-9 v3 ranges")
    # Ankle AK60-6: its V3 range (±12 N·m) cannot express 15 N·m -> AK80-9 V3 (±18).
    assert v3.motors["ankle"].spec.t_max == 18.0
    assert "lower motors.ankle.torque_limit" in notes[1]
    assert session_firmware(device, "legacy") == (
        {"motors.knee.firmware": "legacy", "motors.ankle.firmware": "legacy"}, [])
    params.update({"motors.ankle.firmware": "v3", "motors.ankle.torque_limit": 12.0})
    overrides, notes = session_firmware(validate_device(params, "x.yaml"), "v3")
    assert "motors.ankle.t_max" not in overrides and len(notes) == 1  # its own V3 range fits
