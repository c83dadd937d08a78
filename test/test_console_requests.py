"""What the page may ask (exo_ros.console.requests) and the patients directory it lists
(exo_ros.console.patients): validated like the nodes' parameters, limits read-only.
"""

import math
import shutil
from datetime import datetime

import pytest
from paths import PATIENTS, ROOT

from exo_ros.console.patients import (
    find_patient,
    list_patients,
    new_session_dir,
    patients_dir,
    sessions_of,
)
from exo_ros.console.requests import ASSISTANCE, MODES, RequestError, validate_start
from exo_ros.control.assist import ERROR_GAIN_RANGE, AssistSettings
from exo_ros.schema import ConfigError

EXERCISES = ROOT / "config" / "exercises.yaml"
GOOD = {"patient": "subject2_65kg_170cm", "exercise": "knee_sine_20deg_0p5hz",
        "rom_scale": 0.8, "mode": "follow"}


@pytest.fixture
def patients(tmp_path):
    for f in PATIENTS.glob("*.yaml"):
        shutil.copy(f, tmp_path)
    (tmp_path / "broken.yaml").write_text(
        (PATIENTS / "subject2_65kg_170cm.yaml").read_text().replace("65.0", "650.0"))
    (tmp_path / "notes.txt").write_text("not a patient")
    return tmp_path


def test_the_directory_lists_every_patient_file_validated(patients):
    entries = list_patients(patients)
    assert [e.key for e in entries] == ["broken", "subject1_90kg_190cm", "subject2_65kg_170cm",
                                        "subject3_50kg_150cm"]
    broken = entries[0]
    assert "650" in broken.error and "outside the allowed range" in broken.error
    s2 = entries[2].to_dict()
    assert (s2["id"], s2["mass_kg"], s2["height_m"], s2["side"]) == ("subject2", 65.0, 1.7,
                                                                     "right")
    assert s2["limits"]["knee"] == {"min_deg": 0.0, "max_deg": 120.0, "max_velocity": 2.0,
                                    "max_effort": 15.0}
    assert s2["error"] == ""
    with pytest.raises(ConfigError, match="650"):
        find_patient(entries, "broken")
    with pytest.raises(ConfigError, match="no such patient file"):
        find_patient(entries, "nobody")


def test_the_device_caps_the_listed_torque_as_the_nodes_do(patients):
    # A patient max_effort above the device's torque is refused at start by every node.
    entries = list_patients(patients, {"knee": 10.0, "ankle": 10.0})
    assert all(e.error for e in entries)


def test_session_folders_per_patient_oldest_first(patients):
    when = datetime(2026, 12, 25, 9, 30, 0)
    first = new_session_dir(patients, "subject2", when)
    assert first == patients / "sessions" / "subject2" / "20261225-093000"
    (first / "bag").mkdir(parents=True)
    second = new_session_dir(patients, "subject2", when)  # same second: kept apart
    assert second.name == "20261225-093000-2"
    (second / "bag").mkdir(parents=True)
    (patients / "sessions" / "subject2" / "progress").mkdir()  # no bag: not a session
    assert sessions_of(patients, "subject2") == [first, second]
    assert sessions_of(patients, "subject9") == []


def test_the_default_patients_directory_starts_with_the_shipped_examples(tmp_path,
                                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    folder = patients_dir(None)
    assert sorted(p.name for p in folder.glob("*.yaml")) == sorted(
        p.name for p in PATIENTS.glob("*.yaml"))
    assert patients_dir(folder) == folder
    with pytest.raises(ConfigError, match="no such directory"):
        patients_dir(tmp_path / "missing")


def test_a_valid_start(patients):
    req = validate_start({**GOOD, "mode": "assist", "assistance": "high"},
                         list_patients(patients), EXERCISES)
    assert (req.patient.id, req.exercise, req.rom_scale, req.mode, req.assistance) == (
        "subject2", "knee_sine_20deg_0p5hz", 0.8, "assist", "high")
    assert req.describe() == ("patient subject2, exercise knee_sine_20deg_0p5hz, rom_scale "
                              "0.8, mode assist, assistance high")
    defaults = validate_start({"patient": GOOD["patient"], "exercise": "hold"},
                              list_patients(patients), EXERCISES)
    assert (defaults.rom_scale, defaults.mode, defaults.assistance) == (1.0, "follow", "normal")


@pytest.mark.parametrize(("change", "reason"), [
    ({"rom_scale": 1.5}, "rom_scale 1.5 outside the allowed range [0, 1]"),
    ({"rom_scale": -0.1}, "rom_scale -0.1 outside the allowed range [0, 1]"),
    ({"rom_scale": math.nan}, "rom_scale nan: must be a number in [0, 1]"),
    ({"rom_scale": "0.5"}, "rom_scale '0.5': must be a number"),
    ({"rom_scale": True}, "rom_scale True: must be a number"),
    ({"mode": "hold"}, "mode 'hold': must be one of follow, assist, gravity, mirror_gait"),
    ({"mode": "off"}, "mode 'off': must be one of"),
    ({"assistance": "max"}, "assistance 'max': must be one of low, normal, high"),
    ({"exercise": "jump"}, "exercise 'jump': not in exercises.yaml"),
    ({"patient": "broken"}, "patient broken: .*650"),
    ({"patient": None}, "patient None: no such patient file"),
])
def test_bad_values_are_refused_with_the_reason(patients, change, reason):
    with pytest.raises(RequestError, match=reason.replace("[", r"\[").replace("]", r"\]")
                       if "*" not in reason else reason):
        validate_start({**GOOD, **change}, list_patients(patients), EXERCISES)


@pytest.mark.parametrize("key", ["joint_limits", "gains", "patient_model", "max_effort",
                                 "gains.knee.kp", "mass_kg"])
def test_limits_gains_and_the_model_cannot_be_changed_from_the_page(patients, key):
    with pytest.raises(RequestError, match=f"{key}: not accepted from the console"):
        validate_start({**GOOD, key: 1.0}, list_patients(patients), EXERCISES)


def test_an_exercise_outside_the_patients_range_is_refused_as_master_leg_refuses_it(
        patients, tmp_path):
    narrow = tmp_path / "narrow"
    narrow.mkdir()
    text = (PATIENTS / "subject2_65kg_170cm.yaml").read_text()
    assert "max_position: 2.0944" in text
    (narrow / "p.yaml").write_text(text.replace("max_position: 2.0944", "max_position: 0.6"))
    with pytest.raises(RequestError, match=r"knee reaches .* above max_position"):
        validate_start({**GOOD, "patient": "p", "exercise": "sit_to_extend_min_jerk",
                        "rom_scale": 1.0}, list_patients(narrow), EXERCISES)


def test_a_body_that_is_no_object_is_refused(patients):
    for body in (None, [], "start"):
        with pytest.raises(RequestError, match="JSON object"):
            validate_start(body, list_patients(patients), EXERCISES)


def test_the_choices_are_the_controllers():
    from exo_ros.cli.exo_sim import MODES as SIM_MODES

    assert set(MODES) <= set(SIM_MODES)
    assert ASSISTANCE["normal"] == AssistSettings().error_gain
    lo, hi = ERROR_GAIN_RANGE
    assert all(lo <= g <= hi for g in ASSISTANCE.values())
