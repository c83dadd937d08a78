"""The simulated patient's and the participation estimate's parameters (no processes):
sim_plant's `patient_effort.*` table, exo_sim's `--patient-effort` forms, the controller's
`participation.filter_tau`. The patient's joining and intent are the runtime's
(test_sim_runtime.py)."""

import pytest

from exo_ros.cli.exo_sim import patient_effort_overrides
from exo_ros.control.participation import DEFAULT_FILTER_TAU, FILTER_TAU_RANGE
from exo_ros.nodes.exo_controller import controller_params
from exo_ros.nodes.sim_plant_params import patient_params
from exo_ros.schema import ConfigError
from exo_ros.sim.patient import PatientKind, PatientSettings
from exo_ros.sim.runtime import patient_settings

SPECS = {s.name: s for s in patient_params()}


def defaults():
    return {name: s.default for name, s in SPECS.items()}


def test_the_default_patient_is_passive():
    settings = patient_settings(defaults())
    assert settings.kind == PatientKind.PASSIVE and not settings.active
    assert all(s.dynamic and s.description for s in SPECS.values())


@pytest.mark.parametrize("name", sorted(n for n, s in SPECS.items() if s.range))
def test_every_value_in_a_declared_range_is_one_the_patient_accepts(name):
    """The declared ranges are PatientSettings' own bounds: both ends are accepted, and just
    beyond the top the declaration refuses what PatientSettings would refuse too."""
    lo, hi = SPECS[name].range
    for value in (lo, hi):
        values = {**defaults(), name: value}
        assert isinstance(patient_settings(values), PatientSettings)
    assert SPECS[name].reason(hi * 1.01 + 0.01)
    if name != "patient_effort.start_after_s":  # the node's own: PatientSettings has none
        with pytest.raises(ValueError):
            patient_settings({**defaults(), name: hi * 1.01 + 0.01})


@pytest.mark.parametrize("spec,expected", [
    ("passive", {}),
    ("fraction:0.5", {"kind": "fraction", "fraction": 0.5}),
    ("delayed:0.5:0.2", {"kind": "delayed", "fraction": 0.5, "delay_s": 0.2}),
    ("sine:8", {"kind": "sine", "amplitude.knee": 8.0, "amplitude.ankle": 0.0}),
    ("sine:8,2:0.25", {"kind": "sine", "amplitude.knee": 8.0, "amplitude.ankle": 2.0,
                       "frequency_hz": 0.25}),
])
def test_exo_sim_patient_effort_forms(spec, expected):
    got = patient_effort_overrides(spec)
    assert got == {f"patient_effort.{k}": v for k, v in expected.items()}
    settings = patient_settings({**defaults(), **got})
    assert settings.kind.value == expected.get("kind", "passive")


@pytest.mark.parametrize("spec,needle", [
    ("fraction", "expected one of passive, fraction:F"),
    ("sine:a", "expected one of"),
    ("sine:1,2,3", "expected one of"),
    ("strong:1", "expected one of"),
    ("sine:80", "patient_effort.amplitude.knee: 80 outside the allowed range [0, 60]"),
    ("delayed:0.5:3", "patient_effort.delay_s: 3 outside the allowed range [0, 2]"),
    ("fraction:nan", "patient_effort.fraction: must be finite"),
])
def test_exo_sim_refuses_a_bad_patient_effort_in_one_line(spec, needle):
    with pytest.raises(ConfigError) as exc:
        patient_effort_overrides(spec)
    message = str(exc.value)
    assert needle in message and "\n" not in message and spec in message


def test_the_controller_declares_the_estimate_filter():
    (spec,) = [s for s in controller_params() if s.name == "participation.filter_tau"]
    assert spec.default == DEFAULT_FILTER_TAU and spec.range == FILTER_TAU_RANGE
    assert spec.dynamic and "lag" in spec.description
    assert spec.reason(0.0) and not spec.reason(0.05)
