"""Closed loop without ROS: controller (2 ms) + safety layer + simulated slave leg (1 ms RK4).

The slave starts hanging (knee 90°, foot resting at its plantarflexion stop), the master leg
moves to 45° in 2 s and then swings a 0.5 Hz ±20° knee sine; errors are measured from the
second cycle on. The plant has passive end stops (tissue) beyond the hard limits, as a real leg.
"""

import math

import pytest
from leg_sim import LegWithStops
from paths import PATIENTS

from exo_ros.control import ControlGains, Controller, Mode
from exo_ros.patient import load_patient_file
from exo_ros.safety import Fault, SafetyConfig, SafetyLayer

PLANT_DT = 0.001
CONTROL_EVERY = 2  # controller and safety layer at 2 ms
MOTORS = (25.0, 15.0)  # config/exoskeleton.yaml: AK70-10 knee, AK60-6 ankle
APPROACH = 2.0  # s
CENTRE, AMPLITUDE, FREQ = math.radians(45.0), math.radians(20.0), 0.5


def master(t, start):
    """Master (q, q̇, q̈): cosine blend from the slave's start pose, then the knee sine."""
    k0, a0 = start
    if t < APPROACH:
        w = math.pi / APPROACH
        s = 0.5 - 0.5 * math.cos(w * t)
        sd = 0.5 * w * math.sin(w * t)
        sdd = 0.5 * w * w * math.cos(w * t)
        dk, da = CENTRE - k0, -a0
        return (k0 + dk * s, a0 + da * s), (dk * sd, da * sd), (dk * sdd, da * sdd)
    w = 2.0 * math.pi * FREQ
    tt = t - APPROACH
    return ((CENTRE + AMPLITUDE * math.sin(w * tt), 0.0), (AMPLITUDE * w * math.cos(w * tt), 0.0),
            (-AMPLITUDE * w * w * math.sin(w * tt), 0.0))


def simulate(patient, gains, config=None, plant_mass_scale=1.0, duration=8.0):
    leg = patient.joint_space_leg()
    plant = LegWithStops(patient, plant_mass_scale)
    limits = (patient.limits["knee"], patient.limits["ankle"])
    ctrl = Controller(leg, gains, patient.limits)
    layer = SafetyLayer.for_patient(patient, MOTORS, config, period=PLANT_DT * CONTROL_EVERY)

    start = (math.radians(90.0), limits[1].min_position)
    q, qd, tau = start, (0.0, 0.0), (0.0, 0.0)
    ctrl.set_mode(Mode.FOLLOW)
    sq_err = [0.0, 0.0]
    n_err = 0
    peak_tau = [0.0, 0.0]
    faults = Fault.NONE
    for k in range(round(duration / PLANT_DT)):
        t = k * PLANT_DT
        if k % CONTROL_EVERY == 0:
            qm, vm, am = master(t, start)
            out = layer.step(t, ctrl.compute(q, qd, qm, vm, am), q, qd, qm, enable=True)
            tau = out.torque
            faults |= out.faults
            for i in range(2):
                assert math.isfinite(tau[i]) and abs(tau[i]) <= layer.torque_limits[i]
                peak_tau[i] = max(peak_tau[i], abs(tau[i]))
            if t >= APPROACH + 1.0 / FREQ:
                n_err += 1
                for i in range(2):
                    sq_err[i] += (qm[i] - q[i]) ** 2
        q, qd = plant.step(q, qd, tau, PLANT_DT)
    rms = tuple(math.degrees(math.sqrt(s / n_err)) for s in sq_err)
    return rms, tuple(peak_tau), faults


SUBJECT2 = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
#: wide enough that the uncompensated run is compared, not stopped by a tracking fault
WIDE = SafetyConfig(tracking_bound=(0.7, 0.7))


@pytest.fixture(scope="module")
def runs():
    return {
        "gc": simulate(SUBJECT2, ControlGains()),
        "no_gc": simulate(SUBJECT2, ControlGains(gravity_fraction=0.0), WIDE),
    }


def test_gravity_compensation_clearly_reduces_tracking_error(runs):
    (knee_gc, ankle_gc), _, _ = runs["gc"]
    (knee_pd, ankle_pd), _, _ = runs["no_gc"]
    assert knee_gc / knee_pd < 0.3 and ankle_gc / ankle_pd < 0.3
    assert knee_gc < 3.0 and ankle_gc < 1.5  # degrees RMS


def test_torque_stays_within_limits_and_no_fault_with_default_safety(runs):
    _, peak, faults = runs["gc"]
    assert faults == Fault.NONE  # default tracking bound and time, ramp and slew
    assert peak[0] < 15.0 and peak[1] < 15.0
    assert peak[0] > 5.0  # the knee really carries its shank and foot


def test_feedforward_tracks_a_correct_model_almost_exactly():
    (knee, ankle), _, faults = simulate(SUBJECT2, ControlGains(feedforward=True))
    assert faults == Fault.NONE and knee < 0.2 and ankle < 0.2


def test_ten_percent_model_error_still_tracks():
    (knee, ankle), _, faults = simulate(SUBJECT2, ControlGains(), plant_mass_scale=1.1)
    assert faults == Fault.NONE and knee < 4.0 and ankle < 2.0
