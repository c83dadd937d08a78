"""Engagement blend: the reference joins the master's from the slave's pose, never steps."""

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from leg_sim import LegWithStops
from paths import PATIENTS

from exo_ros.control import ControlGains, Controller, EngageBlend, Mode
from exo_ros.patient import load_patient_file
from exo_ros.safety import Fault, SafetyLayer

angles = st.floats(-2.0, 2.0)
speeds = st.floats(-5.0, 5.0)


def test_duration_is_validated():
    for bad in (-0.1, math.nan, math.inf, 10.5, "2"):
        with pytest.raises(ValueError, match="engage duration"):
            EngageBlend(bad)


def test_the_longest_duration_and_zero_are_accepted():
    assert EngageBlend(10.0).duration == 10.0
    assert EngageBlend(0).duration == 0.0


def test_a_blend_never_armed_is_complete_and_passes_the_master_through():
    blend = EngageBlend(2.0)
    assert blend.progress(0.0) == 1.0
    assert blend.apply(0.0, (0.8, -0.1), (0.3, 0.2)) == ((0.8, -0.1), (0.3, 0.2))
    blend.postpone(5.0)  # torque ramping in with nothing armed: still complete
    assert blend.progress(5.0) == 1.0 and blend.progress(6.0) == 1.0


def test_a_disabled_blend_is_complete_at_any_time_a_nan_clock_included():
    step = EngageBlend(0.0)
    step.rearm(1.0, (1.5, -0.5), (0.5, 0.1))
    for now in (0.0, 1.0, math.nan):
        assert step.progress(now) == 1.0


def test_no_offset_arms_nothing_even_for_a_tick_stamped_before_the_rearm():
    blend = EngageBlend(2.0)
    blend.rearm(1.0, (0.8, -0.1), (0.8, -0.1))  # slave already at the master
    assert blend.progress(0.5) == 1.0 and blend.progress(1.0) == 1.0
    assert blend.apply(0.5, (0.8, -0.1), (0.3, 0.0)) == ((0.8, -0.1), (0.3, 0.0))


def test_the_blend_is_complete_exactly_at_its_end():
    """At now == start + blend, even where (now − start)/blend rounds to just under 1."""
    blend = EngageBlend(0.1)
    blend.rearm(0.7, (1.5, 0.0), (0.8, 0.0))  # 40° offset: the whole 0.1 s
    end = 0.7 + 0.1
    assert (end - 0.7) / 0.1 < 1.0  # the rounding this test is about
    assert blend.progress(end) == 1.0
    assert blend.apply(end, (0.8, 0.0), (0.2, 0.0)) == ((0.8, 0.0), (0.2, 0.0))


@given(q=st.tuples(angles, angles), r=st.tuples(angles, angles), v=st.tuples(speeds, speeds),
       duration=st.floats(0.1, 10.0))
def test_starts_at_the_measured_pose_with_the_master_velocity(q, r, v, duration):
    blend = EngageBlend(duration)
    blend.rearm(5.0, q, r)
    pos, vel = blend.apply(5.0, r, v)
    assert pos == pytest.approx(q, abs=1e-12)
    assert vel == pytest.approx(v, abs=1e-12)  # ṡ(0) = 0: no velocity step either
    if max(abs(a - b) for a, b in zip(q, r, strict=True)) > 1e-9:
        assert blend.progress(5.0) == 0.0


@given(q=st.tuples(angles, angles), r=st.tuples(angles, angles), v=st.tuples(speeds, speeds),
       duration=st.floats(0.1, 10.0), late=st.floats(0.0, 100.0))
def test_is_the_master_exactly_after_the_duration(q, r, v, duration, late):
    blend = EngageBlend(duration)
    blend.rearm(1.0, q, r)
    assert blend.apply(1.0 + duration + late, r, v) == ((r[0], r[1]), (v[0], v[1]))
    assert blend.progress(1.0 + duration + late) == 1.0


@pytest.mark.parametrize("offset_deg, expected_s", [(40.0, 2.0), (20.0, 2.0), (10.0, 1.0),
                                                    (2.0, 0.2), (-5.0, 0.5)])
def test_small_offsets_blend_proportionally_faster(offset_deg, expected_s):
    """A short master dropout (a few degrees of offset) does not cost a 2 s blend; from 20°
    on the whole engage_time is used. The largest joint offset sets the time."""
    blend = EngageBlend(2.0)
    blend.rearm(0.0, (0.8 + math.radians(offset_deg), 0.01), (0.8, 0.0))
    assert blend.progress(expected_s * 0.999) < 1.0
    assert blend.progress(expected_s * 1.001) == 1.0
    assert blend.progress(expected_s / 2) == pytest.approx(0.5)


def test_velocity_is_the_derivative_of_the_position():
    """The reference velocity fed to the D term is consistent with the position it blends."""
    blend, duration = EngageBlend(2.0), 2.0
    q, r0 = (1.57, -0.6), (0.79, 0.0)
    blend.rearm(0.0, q, r0)

    def master(t):  # a moving master: the blend rides on its motion
        return (r0[0] + 0.3 * math.sin(3.0 * t), 0.1 * t), (0.9 * math.cos(3.0 * t), 0.1)

    h = 1e-6
    for t in (0.1, 0.5, 1.0, 1.7, 1.99):
        (p_plus, _), (p_minus, _) = (blend.apply(t + h, *master(t + h)),
                                     blend.apply(t - h, *master(t - h)))
        _, vel = blend.apply(t, *master(t))
        for j in range(2):
            assert vel[j] == pytest.approx((p_plus[j] - p_minus[j]) / (2 * h), abs=1e-6)
    # Monotone: the remaining offset only shrinks.
    gaps = [abs(blend.apply(t, r0, (0.0, 0.0))[0][0] - r0[0])
            for t in [i * duration / 50 for i in range(51)]]
    assert all(b <= a + 1e-15 for a, b in itertools.pairwise(gaps))
    assert gaps[0] == pytest.approx(abs(q[0] - r0[0])) and gaps[-1] == 0.0


def test_zero_duration_and_nonfinite_input_pass_the_master_through():
    r, v = (0.5, 0.1), (0.2, 0.0)
    step = EngageBlend(0.0)
    step.rearm(0.0, (1.5, -0.5), r)
    assert step.apply(0.0, r, v) == (r, v) and step.progress(0.0) == 1.0
    blend = EngageBlend(2.0)
    blend.rearm(0.0, (math.nan, -0.5), r)  # nothing measured: no offset to remove
    assert blend.apply(0.1, r, v) == (r, v)
    blend.rearm(0.0, (1.5, -0.5), (math.inf, 0.0))
    assert blend.apply(0.1, r, v) == (r, v)


def test_postpone_keeps_the_whole_offset():
    blend = EngageBlend(2.0)
    blend.rearm(0.0, (1.5, 0.0), (0.8, 0.0))
    blend.postpone(0.7)  # torque still ramping in at 0.7 s
    assert blend.apply(0.7, (0.8, 0.0), (0.0, 0.0))[0][0] == pytest.approx(1.5)
    assert blend.apply(1.7, (0.8, 0.0), (0.0, 0.0))[0][0] == pytest.approx(1.15)
    step = EngageBlend(0.0)
    step.postpone(1.0)  # nothing armed: still a pass-through
    assert step.apply(1.0, (0.8, 0.0), (0.0, 0.0))[0][0] == 0.8


def test_rearm_restarts_from_the_new_pose():
    blend = EngageBlend(2.0)
    blend.rearm(0.0, (1.5, 0.0), (0.8, 0.0))
    assert blend.apply(1.0, (0.8, 0.0), (0.0, 0.0))[0][0] == pytest.approx(1.15)
    blend.rearm(1.0, (1.2, 0.0), (0.8, 0.0))  # torque came back with the leg elsewhere
    assert blend.apply(1.0, (0.8, 0.0), (0.0, 0.0))[0][0] == pytest.approx(1.2)


# ----- closed loop: a hanging leg engaging a master that is already at the exercise pose --------


PLANT_DT, CONTROL_EVERY = 0.001, 2
START = (math.radians(90.0), math.radians(-35.0))  # seated, knee hanging, foot down
MASTER = (math.radians(45.0), 0.0)  # the exercise's start pose, held


def engage_run(duration):
    """(peak knee speed rad/s, peak |knee torque| N·m, faults, final knee error rad) over 4 s."""
    patient = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
    leg = patient.joint_space_leg()
    ctrl = Controller(leg, ControlGains(), patient.limits)
    ctrl.set_mode(Mode.FOLLOW)
    layer = SafetyLayer.for_patient(patient, (25.0, 15.0), period=PLANT_DT * CONTROL_EVERY)
    blend = EngageBlend(duration)
    plant = LegWithStops(patient)
    q, qd, tau = START, (0.0, 0.0), (0.0, 0.0)
    rearm, peak_speed, peak_tau, faults = True, 0.0, 0.0, Fault.NONE
    for k in range(round(4.0 / PLANT_DT)):
        t = k * PLANT_DT
        if k % CONTROL_EVERY == 0:
            if rearm:
                blend.rearm(t, q, MASTER)
            ref, vel = blend.apply(t, MASTER, (0.0, 0.0))
            out = layer.step(t, ctrl.compute(q, qd, ref, vel), q, qd, ref, enable=True)
            rearm, tau, faults = out.ramp == 0.0, out.torque, faults | out.faults
            if 0.0 < out.ramp < 1.0:
                blend.postpone(t)
            peak_tau = max(peak_tau, abs(tau[0]))
        q, qd = plant.step(q, qd, tau, PLANT_DT)
        peak_speed = max(peak_speed, abs(qd[0]))
    return peak_speed, peak_tau, faults, abs(q[0] - MASTER[0])


def test_engaging_a_distant_master_is_gentle_and_arrives():
    """45° between the hanging knee and the master: a 2 s blend after the 1 s torque ramp
    lifts the leg at under half the speed of a reference step (measured 0.64 vs 1.68 rad/s),
    no faster than a pure 2 s cosine would, with no fault, and ends on the master."""
    step_speed, step_tau, _, _ = engage_run(0.0)
    speed, tau, faults, error = engage_run(2.0)
    print(f"peak knee speed {speed:.2f} rad/s blended vs {step_speed:.2f} stepped; peak "
          f"torque {tau:.1f} vs {step_tau:.1f} N·m; final error {math.degrees(error):.2f}°")
    assert speed < 0.5 * step_speed
    assert speed < 1.1 * math.pi / 2 * (MASTER[0] - START[0]) / -2.0  # cosine peak speed
    assert tau <= step_tau
    assert faults == Fault.NONE
    assert error < math.radians(2.0)


def test_a_tick_before_the_blend_started_keeps_the_whole_offset():
    """A clock that steps back (or a postponed start later than `now`): progress 0, the
    reference the measured pose, the master's velocity — never beyond the pose."""
    blend = EngageBlend(2.0)
    blend.rearm(1.0, (1.5, -0.2), (0.8, 0.0))
    assert blend.progress(0.5) == 0.0
    assert blend.apply(0.5, (0.8, 0.0), (0.3, 0.1)) == ((1.5, -0.2), (0.3, 0.1))
    assert blend.duration == 2.0


def test_the_blend_midway_by_hand():
    """Offset (0.7, −0.2) rad, 2 s: at 0.5 s s = (1 − cos(π/4))/2, ṡ = (π/4)·sin(π/4)."""
    blend = EngageBlend(2.0)
    blend.rearm(0.0, (1.5, -0.2), (0.8, 0.0))
    (p0, p1), (v0, v1) = blend.apply(0.5, (0.8, 0.0), (0.1, -0.1))
    remaining = 0.5 + 0.5 * math.cos(math.pi / 4)
    rate = math.pi / 4 * math.sin(math.pi / 4)
    assert (p0, p1) == pytest.approx((0.8 + remaining * 0.7, -remaining * 0.2), rel=1e-12)
    assert (v0, v1) == pytest.approx((0.1 - rate * 0.7, -0.1 + rate * 0.2), rel=1e-12)
