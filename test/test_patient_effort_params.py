"""The simulated patient's and the participation estimate's parameters (no processes):
sim_plant's `patient_effort.*` table, exo_sim's `--patient-effort` forms, the controller's
`participation.filter_tau`."""

import math
from types import SimpleNamespace

import pytest
from sensor_msgs.msg import JointState

from exo_ros.cli.exo_sim import patient_effort_overrides
from exo_ros.control.participation import DEFAULT_FILTER_TAU, FILTER_TAU_RANGE
from exo_ros.control.tick import LatestJointState
from exo_ros.model import JointSpaceLeg, LegModel
from exo_ros.nodes.exo_controller import controller_params
from exo_ros.nodes.sim_plant import SimPlantNode, patient_params, patient_settings
from exo_ros.schema import ConfigError
from exo_ros.sim.patient import PatientKind, PatientSettings, SimulatedPatient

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


# ----- sim_plant's patient handling, on a stand-in for the node (no DDS) -----------------------

class FakePlantNode:
    """What SimPlantNode's patient methods use: the plant's clock and motors, the patient,
    the parameters; the methods themselves are the node's."""

    _on_master = SimPlantNode._on_master
    _join_patient = SimPlantNode._join_patient
    _attach_patient = SimPlantNode._attach_patient

    def __init__(self, settings, start_after_s=3.0):
        self.leg = JointSpaceLeg(LegModel.from_anthropometrics(65.0, 1.70))
        self.simulated_patient = SimulatedPatient(self.leg, settings)
        self.emulators = {"knee": SimpleNamespace(motor_mode=False),
                          "ankle": SimpleNamespace(motor_mode=False)}
        self.plant = SimpleNamespace(state=SimpleNamespace(time=0.0), patient=None,
                                     emulators=self.emulators)
        self.params = {"patient_effort.start_after_s": start_after_s}
        self.patient_joined = False
        self._motor_mode_since = math.inf
        self._sine_sign = 0.0
        self._intent = LatestJointState()
        self.logged = []

    def get_logger(self):
        return SimpleNamespace(info=self.logged.append)


def joint_state(stamp, position, velocity):
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), round(stamp % 1 * 1e9)
    msg.name = ["ankle", "knee"]  # by name, not by order
    msg.position = [position[1], position[0]]
    msg.velocity = [velocity[1], velocity[0]]
    return msg


def test_the_master_sample_is_the_patients_intent_on_the_plants_clock():
    """A fraction patient copies the master: its torque is the share of what the master's
    motion (position, velocity, acceleration estimated from the stamped velocities) needs."""
    node = FakePlantNode(PatientSettings(kind="fraction", fraction=0.5))
    for k in range(20):
        node.plant.state.time = 5.0 + 0.002 * k  # the plant's clock, not the stamps'
        node._on_master(joint_state(1000.0 + 0.002 * k, (0.5, 0.1), (1.0 + 0.004 * k, 0.0)))
    need = node.leg.inverse((0.5, 0.1), (1.0 + 0.004 * 19, 0.0), node._intent.acceleration)
    assert node._intent.acceleration[0] == pytest.approx(2.0, rel=0.01)
    assert node.simulated_patient.torque(5.04, (0.5, 0.1), (1.076, 0.0)) == pytest.approx(
        (0.5 * need[0], 0.5 * need[1]))


def test_the_patient_joins_after_motor_mode_and_a_sine_at_a_zero_crossing():
    node = FakePlantNode(PatientSettings(kind="sine", amplitude=(6.0, 1.5), frequency_hz=0.5),
                         start_after_s=0.0)
    node._join_patient(0.3)
    assert not node.patient_joined  # no motor mode yet
    for emu in node.emulators.values():
        emu.motor_mode = True
    for t in (0.3, 0.6, 0.9):  # sin(πt) > 0 throughout: no crossing yet
        node._join_patient(t)
        assert not node.patient_joined and node.plant.patient is None
    node._join_patient(1.01)  # crossed zero at 1.0 s
    assert node.patient_joined and node.plant.patient is node.simulated_patient
    assert node.logged


def test_the_patient_waits_start_after_s_of_motor_mode():
    node = FakePlantNode(PatientSettings(kind="fraction", fraction=0.5), start_after_s=30.0)
    for emu in node.emulators.values():
        emu.motor_mode = True
    node._join_patient(0.0)
    assert not node.patient_joined
    node.params["patient_effort.start_after_s"] = 0.0
    node._join_patient(0.0)
    assert node.patient_joined and node.plant.patient is node.simulated_patient
    # A passive patient is never evaluated by the plant.
    node.simulated_patient.settings = PatientSettings()
    node._attach_patient()
    assert node.plant.patient is None
