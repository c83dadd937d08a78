"""The device file with `protocol: cia402`: the shipped one, its round trip, its refusals."""

from __future__ import annotations

import pytest

from exo_ros.canbus.cia402 import Cia402Spec
from exo_ros.canbus.protocol import get_protocol
from exo_ros.device import config_path, read_device_file, validate_device
from exo_ros.schema import ConfigError


@pytest.fixture(scope="module")
def params() -> dict:
    return read_device_file(config_path("exoskeleton_cia402.yaml")).to_parameters()


def test_shipped_cia402_device(params) -> None:
    device = validate_device(params, "shipped")
    assert device.protocol == "cia402"
    knee = device.motors["knee"]
    assert isinstance(knee.spec, Cia402Spec) and knee.can_id == 1
    assert knee.spec.rated_torque_nm == 10.0 and knee.spec.t_max == 30.0
    assert knee.spec.eds.endswith("eds/generic_cia402.eds")
    assert knee.torque_limit == 25.0 and device.motors["ankle"].torque_limit == 15.0
    assert validate_device(device.to_parameters()).motors == device.motors  # round trip
    proto = get_protocol(device.protocol, {m.can_id: m.spec for m in device.motors.values()})
    assert proto.motor_ids == (1, 2)


@pytest.mark.parametrize(("key", "value", "words"), [
    ("motors.knee.rated_torque_nm", None, "needs rated_torque_nm"),
    ("motors.knee.model", "AK70-10", "needs model 'cia402'"),
    ("motors.knee.firmware", "v3", "an AK setting"),
    ("motors.knee.temperature", "none", "an AK setting"),
    ("motors.knee.mode", 8, "mode"),
    ("motors.knee.eds", "/nonexistent.eds", "no such file"),
    ("motors.knee.torque_limit", 31.0, "torque_limit"),
    ("motors.knee.t_max", 400.0, "per-mille"),
])
def test_cia402_device_refusals(params, key, value, words) -> None:
    with pytest.raises(ConfigError, match=words):
        validate_device({**params, key: value}, "lab.yaml")
