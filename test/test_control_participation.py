"""The participation estimate (exo_ros.control.participation): the patient's own joint torque.

Unit tests feed a model-consistent synthetic motion (the motor torque is the model's inverse
dynamics minus a known patient torque) and check the estimate against that torque through the
stated first-order filter; closed-loop tests run ControlCore following a master around the model
leg (test/leg_sim.py ClosedLoop) with a simulated patient pushing, in simulated time.
"""

import math

import pytest
from leg_sim import PASSIVE_RANGE, ClosedLoop, EstimatingCore, plant_with_passive_stops
from paths import PATIENTS

from exo_ros.control import ControlGains, Controller, Mode
from exo_ros.control.participation import (
    DEFAULT_FILTER_TAU,
    MAX_GAP,
    ParticipationEstimator,
)
from exo_ros.control.tick import ControlCore, ControlSettings
from exo_ros.model import JointSpaceLeg, LegModel
from exo_ros.model.frames import JointFrame
from exo_ros.patient import load_patient_file
from exo_ros.safety import SafetyConfig, SafetyLayer
from exo_ros.sim.patient import PatientSettings, SimulatedPatient
from exo_ros.sim.plant import rest_pose

SUBJECT2 = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
#: A leg whose thigh is pitched and whose foot swings widely: M(q) and Coriolis both matter.
LEG = JointSpaceLeg(LegModel.from_anthropometrics(80.0, 1.80, friction=(0.4, 0.2)),
                    JointFrame(0.3))
MOTORS = (25.0, 15.0)  # config/exoskeleton.yaml: AK70-10 knee, AK60-6 ankle
TWO_PI = 2.0 * math.pi


def motion(t):
    """A smooth two-joint motion: (q, q̇, q̈), anatomical."""
    wk, wa = TWO_PI * 0.7, TWO_PI * 1.1
    q = (0.8 + 0.5 * math.sin(wk * t), -0.1 + 0.3 * math.sin(wa * t + 0.3))
    qd = (0.5 * wk * math.cos(wk * t), 0.3 * wa * math.cos(wa * t + 0.3))
    qdd = (-0.5 * wk * wk * math.sin(wk * t), -0.3 * wa * wa * math.sin(wa * t + 0.3))
    return q, qd, qdd


def feed(estimator, patient_torque, seconds, rate=500.0, leg=LEG, friction=(0.0, 0.0)):
    """Feed `estimator` the motion with the motor torque that leaves `patient_torque(t)` to the
    patient; returns [(t, estimate, true patient torque)]."""
    out = []
    for k in range(round(seconds * rate) + 1):
        t = k / rate
        q, qd, qdd = motion(t)
        need = leg.inverse(q, qd, qdd)
        tp = patient_torque(t)
        fr = tuple(f * math.tanh(v / 0.05) for f, v in zip(friction, qd, strict=True))
        motor = (need[0] - tp[0] + fr[0], need[1] - tp[1] + fr[1])
        out.append((t, estimator.update(t, q, qd, motor), tp))
    return out


def test_a_constant_patient_torque_is_recovered_exactly_while_the_leg_moves():
    """Inertia (M changes with the ankle), Coriolis, gravity and viscous friction all cancel:
    what is left is the patient's torque, to well under a millinewton-metre."""
    est = ParticipationEstimator(LEG)
    trace = feed(est, lambda t: (3.0, -1.2), 1.0)
    assert trace[0][1] is None  # one sample is no difference yet
    settled = [e for t, e, _ in trace if t > 0.3]
    assert max(abs(e[0] - 3.0) for e in settled) < 2e-3
    assert max(abs(e[1] + 1.2) for e in settled) < 2e-3
    # The terms do matter: the motor torque alone is far from the answer.
    q, qd, qdd = motion(0.5)
    assert abs(LEG.inverse(q, qd, qdd)[0]) > 10.0


@pytest.mark.parametrize("tau", [0.01, DEFAULT_FILTER_TAU, 0.1])
def test_a_sine_patient_torque_comes_out_through_the_stated_first_order_filter(tau):
    """Amplitude 1/√(1+(ωT)²), phase lag atan(ωT): the steady state of 1/(T s + 1)."""
    est = ParticipationEstimator(LEG, tau)
    w = TWO_PI * 0.5

    def patient(t):
        return 8.0 * math.sin(w * t), 2.0 * math.sin(w * t)

    gain, lag = 1.0 / math.hypot(1.0, w * tau), math.atan(w * tau)
    worst = max(
        max(abs(e[0] - 8.0 * gain * math.sin(w * t - lag)),
            abs(e[1] - 2.0 * gain * math.sin(w * t - lag)))
        for t, e, _ in feed(est, patient, 3.0) if t > 12 * tau)
    assert worst < 0.01


@pytest.mark.parametrize("tau", [DEFAULT_FILTER_TAU, 0.1])
@pytest.mark.parametrize("rate", [200.0, 1000.0])
def test_the_estimate_lags_a_ramp_by_the_filter_time_constant(tau, rate):
    """A ramping torque is estimated T behind (not T + Δt/2: the difference and the mean of
    the other terms are centred on the same interval), at any sample rate."""
    est = ParticipationEstimator(LEG, tau)
    slope = 10.0  # N·m/s
    for t, e, _ in feed(est, lambda t: (slope * t, -slope * t), 1.5, rate=rate):
        if t > 12 * tau:
            assert e[0] == pytest.approx(slope * (t - tau), abs=0.01 * slope * tau)
            assert e[1] == pytest.approx(-slope * (t - tau), abs=0.01 * slope * tau)


def test_coulomb_friction_counts_when_the_model_has_it():
    """A leg with Coulomb friction: given it, the estimator removes it; without, the friction
    shows as a torque against the motion."""
    with_it = ParticipationEstimator(LEG, coulomb=(1.5, 0.4))
    without = ParticipationEstimator(LEG)
    for t, e, _ in feed(with_it, lambda t: (2.0, 0.5), 1.0, friction=(1.5, 0.4)):
        if t > 0.3:
            assert e == pytest.approx((2.0, 0.5), abs=5e-3)
    trace = feed(without, lambda t: (2.0, 0.5), 1.0, friction=(1.5, 0.4))
    t, e, _ = trace[-1]
    qd = motion(t)[1]
    assert e[0] - 2.0 == pytest.approx(-1.5 * math.copysign(1.0, qd[0]), abs=0.2)


def test_non_finite_samples_are_skipped_and_the_estimate_holds():
    est = ParticipationEstimator(LEG)
    feed(est, lambda t: (3.0, -1.0), 0.5)
    held = est.estimate
    q, qd, _ = motion(0.6)
    bad = [((math.nan, q[1]), qd, (0.0, 0.0)), (q, (qd[0], math.inf), (0.0, 0.0)),
           (q, qd, (math.nan, 0.0)), (q, qd, (0.0, -math.inf)),
           ((1e200, 0.0), (1e200, -1e200), (0.0, 0.0))]
    for i, (pos, vel, eff) in enumerate(bad):
        assert est.update(0.6 + 0.002 * i, pos, vel, eff) == held
    assert est.skipped == len(bad) and est.estimate == held
    # The next good sample only restarts the difference; the one after updates again.
    t0 = 0.62
    q, qd, qdd = motion(t0)
    need = LEG.inverse(q, qd, qdd)
    assert est.update(t0, q, qd, (need[0] - 3.0, need[1] + 1.0)) == held
    q, qd, qdd = motion(t0 + 0.002)
    need = LEG.inverse(q, qd, qdd)
    after = est.update(t0 + 0.002, q, qd, (need[0] - 3.0, need[1] + 1.0))
    assert after != held and after == pytest.approx((3.0, -1.0), abs=0.05)
    assert all(math.isfinite(v) for v in after)


def test_repeated_old_and_gapped_stamps_are_not_differentiated():
    est = ParticipationEstimator(LEG)
    feed(est, lambda t: (1.0, 0.0), 0.4)
    held = est.estimate
    q, qd, _ = motion(0.4)
    # The same stamp again with another state would be an infinite derivative; an older one
    # a negative interval: both skipped.
    assert est.update(0.4, (q[0] + 0.1, q[1]), qd, (0.0, 0.0)) == held
    assert est.update(0.3, q, qd, (0.0, 0.0)) == held
    assert est.skipped == 2
    # A gap longer than MAX_GAP restarts the difference: nothing is taken across it.
    assert est.update(0.4 + 2 * MAX_GAP, (0.0, 0.0), (0.0, 0.0), (50.0, 50.0)) == held
    assert est.skipped == 2


def test_filter_tau_is_bounded():
    with pytest.raises(ValueError, match="filter_tau"):
        ParticipationEstimator(LEG, 0.0)
    est = ParticipationEstimator(LEG)
    with pytest.raises(ValueError, match="filter_tau"):
        est.filter_tau = math.nan
    est.filter_tau = 0.05
    assert est.filter_tau == 0.05


# ----- closed loop: the controller follows a master while the patient pushes -------------------

CENTRE, AMPLITUDE, FREQ = math.radians(45.0), math.radians(20.0), 0.5


def knee_sine(t):
    """The master: 0.5 Hz ±20° knee sine around 45°, ankle neutral (the default exercise)."""
    w = TWO_PI * FREQ
    return (CENTRE + AMPLITUDE * math.sin(w * t), 0.0), (AMPLITUDE * w * math.cos(w * t), 0.0)




def follow_with_patient(settings, seconds=10.0, rate=500.0, delay=2):
    leg = SUBJECT2.joint_space_leg()
    period = 1.0 / rate
    layer = SafetyLayer.for_patient(SUBJECT2, MOTORS, SafetyConfig(), period=period)
    core = ControlCore(leg, Controller(leg, ControlGains(), SUBJECT2.limits), layer,
                       ControlSettings(period=period))
    core.request_mode(Mode.FOLLOW)
    plant = plant_with_passive_stops(SUBJECT2)
    patient = SimulatedPatient(plant.leg, settings)
    wrapped = EstimatingCore(core, ParticipationEstimator(leg))
    # The slave is seen `delay` ticks late: the sample stamped t shows the leg at t − lag.
    lag = delay * period
    loop = ClosedLoop(wrapped, plant, rest_pose(leg, PASSIVE_RANGE), period=period,
                      delay=delay, patient=patient)
    loop.run(seconds, knee_sine)
    return loop, wrapped.estimates, lag


def rms(values):
    return math.sqrt(sum(v * v for v in values) / len(values))


def test_a_sine_patient_is_estimated_within_15_percent_while_following():
    """The issue's check: 8 N·m knee / 2 N·m ankle at 0.5 Hz while the controller engages from
    the seated rest pose and follows a 0.5 Hz ±20° master; after the engagement the estimate's
    RMS error is under 15 % of the amplitude per joint (the filter alone costs about 4.4 %)."""
    amplitude = (8.0, 2.0)
    loop, estimates, lag = follow_with_patient(PatientSettings(
        kind="sine", amplitude=amplitude, frequency_hz=0.5))
    assert not loop.core.core.safety.faults, loop.core.core.safety.faults
    window = [(t, e) for t, e in estimates if t > 3.0]
    assert len(window) > 3000
    for j in (0, 1):
        # The sample stamped t carries the leg at t − lag: the truth at that instant.
        err = [e[j] - amplitude[j] * math.sin(TWO_PI * 0.5 * (t - lag)) for t, e in window]
        assert rms(err) < 0.15 * amplitude[j], (j, rms(err))
        # ... and it is the filter, not luck: the estimate follows the sine (corr. sign, size).
        peak = max(abs(e[j]) for _, e in window)
        assert 0.8 * amplitude[j] < peak < 1.2 * amplitude[j]


def test_a_passive_patient_is_estimated_near_zero_while_following():
    loop, estimates, _ = follow_with_patient(PatientSettings(kind="passive"))
    assert not loop.core.core.safety.faults
    window = [e for t, e in estimates if t > 3.0]
    # The controller's own torque reaches several N·m here; none of it is read as the patient's.
    commanded = max(abs(r[3][0]) for r in loop.trace if r[0] > 3.0)
    assert commanded > 3.0
    assert rms([e[0] for e in window]) < 0.05 and rms([e[1] for e in window]) < 0.05
