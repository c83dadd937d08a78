"""Patient files: one validation for every node and CLI, errors that name file, key and range."""

import math
import textwrap

import pytest
from paths import PATIENTS

from exo_ros.patient import load_patient_file, validate_patient
from exo_ros.schema import ConfigError, read_parameters_file

SHIPPED = sorted(PATIENTS.glob("*.yaml"))


def good_params():
    return read_parameters_file(PATIENTS / "subject1_90kg_190cm.yaml")


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_patients_valid(path):
    patient = load_patient_file(path)
    assert patient.leg_model().mass1 > 0
    assert set(patient.limits) == {"knee", "ankle"}


def test_paper_subjects_shipped():
    got = sorted((p.mass_kg, p.height_m) for p in map(load_patient_file, SHIPPED))
    assert got == [(50.0, 1.5), (65.0, 1.7), (90.0, 1.9)]


def test_round_trip_through_parameters():
    patient = validate_patient(good_params(), "x")
    assert validate_patient(patient.to_parameters(), "x") == patient


@pytest.mark.parametrize(
    "key,value,needle",
    [
        ("patient.mass_kg", 300.0, "outside the allowed range [20, 250]"),
        ("patient.mass_kg", 10, "outside the allowed range [20, 250]"),
        ("patient.height_m", 2.5, "[0.8, 2.3]"),
        ("patient.mass_kg", "ninety", "expected a number"),
        ("patient.mass_kg", True, "expected a number"),
        ("patient.height_m", math.nan, "must be finite"),
        ("patient.side", "middle", "not one of left, right"),
        ("patient.segment_table", "dempster", "not one of"),
        ("patient.id", "", "non-empty string"),
        ("joint_limits.knee.max_effort", 40.0, "outside the allowed range [0, 15]"),
        ("joint_limits.ankle.max_velocity", 0.0, "outside the allowed range"),
        ("joint_limits.knee.max_position", 4.0, "outside the allowed range"),
        ("added_mass.foot_kg", -1.0, "outside the allowed range"),
    ],
)
def test_bad_value_names_source_key_and_range(key, value, needle):
    params = good_params()
    params[key] = value
    with pytest.raises(ConfigError) as err:
        validate_patient(params, "p.yaml")
    message = str(err.value)
    assert message.startswith(f"p.yaml: {key}: ")
    assert needle in message
    assert "\n" not in message


@pytest.mark.parametrize("key", ["patient.mass_kg", "patient.id", "joint_limits.ankle.max_effort"])
def test_missing_key_named(key):
    params = good_params()
    del params[key]
    with pytest.raises(ConfigError, match=f"p.yaml: {key}: missing"):
        validate_patient(params, "p.yaml")


def test_min_not_below_max():
    params = good_params()
    params["joint_limits.knee.min_position"] = 1.0
    params["joint_limits.knee.max_position"] = 1.0
    with pytest.raises(ConfigError, match=r"knee\.min_position: 1 must be below max_position 1"):
        validate_patient(params, "p.yaml")


def test_limit_beyond_motor():
    params = good_params()
    params["joint_limits.knee.max_effort"] = 20.0
    validate_patient(params, "p", motor_torque_limits={"knee": 25.0})
    with pytest.raises(ConfigError, match=r"\[0, 18\]"):
        validate_patient(params, "p", motor_torque_limits={"knee": 18.0})


def test_unknown_key_in_patient_section_is_a_typo():
    params = good_params()
    params["patient.mass_kgs"] = 90.0
    with pytest.raises(ConfigError, match=r"patient\.mass_kgs: unknown key"):
        validate_patient(params, "p.yaml")


def test_other_sections_ignored():
    params = good_params()
    params["controller.kp.knee"] = 40.0
    validate_patient(params, "p.yaml")


def test_defaults_for_optional_keys():
    params = good_params()
    for key in ("patient.segment_table", "added_mass.shank_kg", "friction.knee"):
        del params[key]
    patient = validate_patient(params)
    assert patient.segment_table == "paper"
    assert patient.added.shank_kg == 0.13
    assert patient.friction[0] == 0.3


def test_file_errors_are_one_line(tmp_path):
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("/**:\n  ros__parameters: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML \(line"):
        load_patient_file(bad_yaml)
    with pytest.raises(ConfigError, match="cannot read"):
        load_patient_file(tmp_path / "missing.yaml")
    no_section = tmp_path / "flat.yaml"
    no_section.write_text("patient:\n  mass_kg: 90\n")
    with pytest.raises(ConfigError, match="no '/\\*\\*: ros__parameters:' section"):
        load_patient_file(no_section)


def test_node_section_overrides(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(
        (PATIENTS / "subject2_65kg_170cm.yaml").read_text()
        + textwrap.dedent(
            """
            exo_controller:
              ros__parameters:
                patient:
                  mass_kg: 66.0
            """
        )
    )
    assert read_parameters_file(path)["patient.mass_kg"] == 65.0
    assert read_parameters_file(path, "exo_controller")["patient.mass_kg"] == 66.0


@pytest.mark.parametrize("joint", ["knee", "ankle"])
def test_range_of_motion_under_10_degrees_is_refused(joint):
    """A range the soft limits cannot live in: refused here, not a traceback in the node."""
    params = good_params()
    lo = params[f"joint_limits.{joint}.min_position"]
    params[f"joint_limits.{joint}.max_position"] = lo + math.radians(5.0)
    with pytest.raises(ConfigError) as err:
        validate_patient(params, "p.yaml")
    assert str(err.value).startswith(f"p.yaml: joint_limits.{joint}.max_position: ")
    assert "range of motion 5.0°" in str(err.value) and "more than 10°" in str(err.value)


def test_range_of_motion_of_10_degrees_is_accepted():
    params = good_params()
    params["joint_limits.knee.max_position"] = (params["joint_limits.knee.min_position"]
                                                + math.radians(10.0) + 1e-9)
    validate_patient(params, "p.yaml")


@pytest.mark.parametrize(("key", "value", "frame_key"), [
    ("joint_limits.knee.max_position", math.radians(145.0), "motors.knee.position_max"),
    ("joint_limits.ankle.min_position", math.radians(-50.0), "motors.ankle.position_min"),
])
def test_patient_range_outside_the_frames_mechanical_range(key, value, frame_key):
    frame = {"knee": (math.radians(-5.0), math.radians(140.0)),
             "ankle": (math.radians(-45.0), math.radians(35.0))}
    params = good_params()
    params[key] = value
    validate_patient(params, "p.yaml")  # without the device: within the physiological bounds
    with pytest.raises(ConfigError) as err:
        validate_patient(params, "p.yaml", position_ranges=frame)
    message = str(err.value)
    assert message.startswith(f"p.yaml: {key}: ") and frame_key in message, message
    assert "outside the device frame's mechanical range" in message


def test_shipped_patients_fit_the_shipped_frame():
    from exo_ros.calibration import load_device_file
    from exo_ros.device import config_path

    device = load_device_file(config_path("exoskeleton.yaml"))
    ranges = {j: m.position_range for j, m in device.motors.items()}
    for path in SHIPPED:
        load_patient_file(path, device.torque_limits(), position_ranges=ranges)
