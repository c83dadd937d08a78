"""The patient's own body: measured segment fields in the patient file replace the
anthropometric estimate field by field; 0 means "not measured" (every field is declared as a
ROS parameter, so absence needs a value); nonsense is refused with one line; the model report
and `exo_model params` say per field which value was measured and which estimated.
"""

import json
import math

import pytest
from paths import PATIENTS

from exo_ros.cli import exo_model
from exo_ros.model.anthropometry import (
    SHANK_LENGTH_FRACTION,
    SHANK_RADIUS_RATIO,
    MeasuredSegments,
    SegmentMeasurement,
    compute_anthropometry,
    frustum_inertia,
)
from exo_ros.nodes.params import ParamSpec
from exo_ros.patient import patient_schema, validate_patient
from exo_ros.schema import ConfigError, read_parameters_file

SUBJECT1 = PATIENTS / "subject1_90kg_190cm.yaml"


def params(**segments):
    """Subject 1's parameters with `segments` given as {"shank.mass_kg": 4.0, ...}."""
    out = read_parameters_file(SUBJECT1)
    out.update({f"segments.{key.replace('__', '.')}": value for key, value in segments.items()})
    return out


def test_nothing_measured_is_the_paper_pipeline_unchanged():
    patient = validate_patient(read_parameters_file(SUBJECT1), "x")
    assert patient.segments == MeasuredSegments()
    assert patient.anthropometry() == compute_anthropometry(90.0, 1.90)
    assert patient.leg_model().coefficients.G1_cos_th1 == pytest.approx(19.0664, abs=1e-4)
    assert patient.body_model() == patient.leg_model()


def test_a_measured_field_replaces_only_its_estimate():
    est = compute_anthropometry(90.0, 1.90)
    # The shank's mass: m1 and (through the frustum) I1 change; lengths, COMs and the foot stay.
    got = validate_patient(params(shank__mass_kg=5.0), "x").anthropometry()
    assert got.shank_segment_mass == 5.0 and got.shank_mass == pytest.approx(5.0 + 0.13)
    assert got.shank_inertia == pytest.approx(
        frustum_inertia(5.13, est.density, est.shank_length, SHANK_RADIUS_RATIO))
    for same in ("shank_length", "shank_com", "foot_length", "foot_mass", "foot_com",
                 "foot_inertia"):
        assert getattr(got, same) == getattr(est, same), same
    assert got.measured == ("shank.mass_kg",)
    assert got.source("shank.mass_kg") == "measured" and got.source("shank.com_m") == "estimated"
    # A measured inertia replaces Eq. (5) (and the radius ratio behind it); the link adds the
    # exoskeleton's share in proportion to mass.
    got = validate_patient(params(foot__inertia_kgm2=0.012), "x").anthropometry()
    assert got.foot_segment_inertia == 0.012
    assert got.foot_inertia == pytest.approx(0.012 * est.foot_mass / est.foot_segment_mass)
    assert got.shank_inertia == est.shank_inertia
    # A measured length moves the estimated COM (table fraction) and enters the frustum.
    got = validate_patient(params(shank__length_m=0.50), "x").anthropometry()
    assert got.shank_length == 0.50 and got.shank_com == pytest.approx(0.25)
    assert got.shank_inertia != est.shank_inertia
    assert est.shank_length == pytest.approx(SHANK_LENGTH_FRACTION * 1.90)
    # A measured COM wins over the table's fraction, and moves the gravity moment with it.
    patient = validate_patient(params(foot__com_m=0.10), "x")
    assert patient.anthropometry().foot_com == 0.10
    c = patient.leg_model().coefficients
    assert c.G2_cos_th12 == pytest.approx(9.8 * est.foot_mass * 0.10)


def test_every_field_measured():
    fields = {"length_m": 0.45, "mass_kg": 4.0, "com_m": 0.2, "inertia_kgm2": 0.06}
    foot = {"length_m": 0.25, "mass_kg": 1.2, "com_m": 0.09, "inertia_kgm2": 0.008}
    patient = validate_patient(params(**{f"shank__{k}": v for k, v in fields.items()},
                                      **{f"foot__{k}": v for k, v in foot.items()}), "x")
    a = patient.anthropometry()
    assert len(a.measured) == 8
    model = patient.leg_model()
    assert (model.length1, model.lc1, model.mass1) == (0.45, 0.2, pytest.approx(4.13))
    assert (model.length2, model.lc2, model.mass2) == (0.25, 0.09, pytest.approx(1.9))
    assert model.inertia1 == pytest.approx(0.06 * 4.13 / 4.0)
    assert model.inertia2 == pytest.approx(0.008 * 1.9 / 1.2)


@pytest.mark.parametrize("key,value,needle", [
    ("shank__mass_kg", 0.1, "0.1 outside the physical range [0.3, 15] of the shank mass "
                            "without the exoskeleton, kg (0 = not measured)"),
    ("foot__length_m", 0.9, "outside the allowed range [0, 0.4]"),
    ("shank__inertia_kgm2", -0.01, "outside the allowed range"),
    ("foot__com_m", math.nan, "must be finite"),
    ("foot__mass_kg", "heavy", "expected a number"),
    ("shank__com_m", 0.55, "shank centre of mass 0.55 m must lie inside the segment "
                           "(length 0.4674 m)"),
])
def test_nonsense_is_refused_with_file_key_and_range(key, value, needle):
    with pytest.raises(ConfigError) as err:
        validate_patient(params(**{key: value}), "p.yaml")
    message = str(err.value)
    assert message.startswith(f"p.yaml: segments.{key.replace('__', '.')}: ")
    assert needle in message


def test_a_typo_in_the_new_sections_is_an_unknown_key():
    with pytest.raises(ConfigError, match=r"segments\.shank\.mass: unknown key"):
        validate_patient({**params(), "segments.shank.mass": 4.0}, "x")
    with pytest.raises(ConfigError, match=r"model\.gravity_scale\.hip: unknown key"):
        validate_patient({**params(), "model.gravity_scale.hip": 1.1}, "x")
    with pytest.raises(ConfigError, match=r"model.gravity_scale.knee: 3 outside the allowed "
                                          r"range \[0.5, 2\]"):
        validate_patient({**params(), "model.gravity_scale.knee": 3.0}, "x")


def test_every_value_round_trips_and_fits_the_declared_parameter():
    """The nodes declare every schema key with its range (rclpy refuses a value outside it):
    not-measured (0) and measured values, and the gravity scales, all fit."""
    patient = validate_patient({**params(shank__mass_kg=4.0, foot__com_m=0.1),
                                "model.gravity_scale.ankle": 1.15}, "x")
    values = patient.to_parameters()
    assert validate_patient(values, "x") == patient
    assert values["segments.shank.length_m"] == 0.0
    for field in patient_schema():
        spec = ParamSpec.of(field, values[field.name])
        assert spec.reason(values[field.name]) == "", field.name


def test_the_gravity_scales_enter_the_controller_model_only():
    patient = validate_patient({**params(), "model.gravity_scale.knee": 1.2,
                                "model.gravity_scale.ankle": 1.1}, "x")
    body, model = patient.body_model().coefficients, patient.leg_model().coefficients
    assert model.G1_cos_th1 == pytest.approx(1.2 * body.G1_cos_th1)
    assert model.G1_cos_th12 == pytest.approx(1.1 * body.G1_cos_th12)
    assert model.G2_cos_th12 == pytest.approx(1.1 * body.G2_cos_th12)
    assert (model.M11_const, model.M22, model.b1) == (body.M11_const, body.M22, body.b1)
    _, ankle = patient.joint_space_leg().gravity_torque(0.5, -0.2)
    assert ankle == pytest.approx(1.1 * patient.joint_space_leg().dynamics.model.gravity
                                  * patient.body_model().mass2 * patient.body_model().lc2
                                  * math.cos(patient.thigh_pitch - 0.5 - 0.2 + math.pi / 2))


def test_params_says_measured_or_estimated_per_field(tmp_path, capsys):
    text = SUBJECT1.read_text(encoding="utf-8")
    path = tmp_path / "measured.yaml"
    path.write_text(text + "    segments:\n      shank: {mass_kg: 4.0}\n"
                    "      foot: {com_m: 0.1, length_m: 0.0}\n"
                    "    model:\n      gravity_scale: {knee: 1.1}\n", encoding="utf-8")
    assert exo_model.main(["params", "--patient", str(path)]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()
             if line.strip().startswith(("shank.", "foot.", "gravity"))}
    assert "measured" in lines["shank.mass_kg"] and "4.000000" in lines["shank.mass_kg"]
    assert "measured" in lines["foot.com_m"]
    assert "estimated" in lines["foot.length_m"]  # 0 = not measured
    assert "estimated (Hanavan frustum" in lines["shank.inertia_kgm2"]
    assert "knee 1.1" in lines["gravity"]
    assert exo_model.main(["params", "--patient", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["sources"]["shank.mass_kg"] == "measured"
    assert data["sources"]["shank.length_m"] == "estimated"
    assert data["parameters"]["m1"] == pytest.approx(4.13)
    assert data["gravity_scale"] == {"knee": 1.1, "ankle": 1.0, "source": "identified"}


def test_the_model_report_lists_the_sources():
    from exo_ros.paper_report import _patient_section

    patient = validate_patient(params(foot__mass_kg=1.5), "x")
    text = "\n".join(_patient_section(patient))
    assert "| `segments.foot.mass_kg` | 1.5 kg | measured | patient file |" in text
    assert "| `segments.shank.mass_kg` | 4.185 kg | estimated |" in text


def test_measured_segments_refuse_non_positive_values_in_the_core():
    with pytest.raises(ValueError, match="mass_kg"):
        SegmentMeasurement(mass_kg=0.0)
