"""Therapy trajectories: analytic derivatives, boundary conditions, YAML loader, limits, scaling."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paths import PATIENTS, ROOT

from exo_ros.master.trajectory import (
    GAIT_RANGE,
    Chirp,
    Exercise,
    Gait,
    Hold,
    MinJerk,
    Scaled,
    Sine,
    Waypoint,
    check_limits,
    joint_extremes,
    load_exercise,
    load_exercises,
)
from exo_ros.patient import JointLimits, load_patient_file
from exo_ros.schema import ConfigError

EXERCISES = ROOT / "config" / "exercises.yaml"
D = math.radians

SINE = Sine(amplitude=D(20), centre=D(45), frequency_hz=0.5, phase=0.3, ramp_s=2.0)
MINJERK = MinJerk(D(90), (Waypoint(D(10), 4.0, 2.0), Waypoint(D(90), 4.0, 2.0)), repeat=True)
GAIT_KNEE = Gait("knee", 24.0, ramp_s=5.0)
GAIT_ANKLE = Gait("ankle", 24.0, ramp_s=5.0, phase=0.25)
CHIRP = Chirp(D(4), D(45), 0.1, 2.0, sweep_s=10.0, ramp_s=2.0)
PROFILES = {"sine": SINE, "min_jerk": MINJERK, "gait_knee": GAIT_KNEE,
            "gait_ankle": GAIT_ANKLE, "scaled": Scaled(SINE, 0.6, 0.1), "hold": Hold(0.2),
            "chirp": CHIRP}


def _fd(profile, t: float, h: float = 1e-5) -> tuple[float, float]:
    """Central finite differences of position and velocity."""
    p_plus, v_plus, _ = profile.sample(t + h)
    p_minus, v_minus, _ = profile.sample(t - h)
    return (p_plus - p_minus) / (2 * h), (v_plus - v_minus) / (2 * h)


# ----- analytic derivatives and continuity ----------------------------------------------------


@pytest.mark.parametrize("name", sorted(PROFILES))
@settings(max_examples=150, deadline=None)
@given(t=st.floats(0.001, 30.0))
def test_analytic_derivatives_match_finite_differences(name: str, t: float) -> None:
    profile = PROFILES[name]
    _, v, a = profile.sample(t)
    v_fd, a_fd = _fd(profile, t)
    assert v == pytest.approx(v_fd, abs=1e-5)
    assert a == pytest.approx(a_fd, abs=1e-3)


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_position_and_velocity_are_continuous(name: str) -> None:
    """No step anywhere: dense samples change by at most (max speed) × dt."""
    profile = PROFILES[name]
    dt = 1e-4
    prev = profile.sample(-dt)
    horizon = 2 * profile.horizon_s + 1.0
    for i in range(int(horizon / dt)):
        cur = profile.sample(i * dt)
        assert abs(cur.position - prev.position) < 2.5 * dt + 1e-12
        assert abs(cur.velocity - prev.velocity) < 15.0 * dt + 1e-12
        prev = cur


@pytest.mark.parametrize("profile", [SINE, Sine(D(10), 0.0, 1.0, phase=math.pi / 2, ramp_s=1.0),
                                     GAIT_KNEE, GAIT_ANKLE])
def test_ramp_in_starts_at_rest_at_the_centre(profile) -> None:
    q, v, a = profile.sample(0.0)
    assert q == pytest.approx(profile.centre, abs=1e-12)
    assert v == 0.0 and a == 0.0
    assert profile.sample(-5.0) == profile.sample(0.0)  # before the start: the start pose


def test_sine_reaches_full_amplitude_after_the_ramp() -> None:
    ext = joint_extremes(Sine(D(20), D(45), 0.5, ramp_s=2.0))
    assert ext.max_position == pytest.approx(D(65), abs=1e-6)
    assert ext.min_position == pytest.approx(D(25), abs=1e-6)
    assert ext.max_speed == pytest.approx(D(20) * math.pi, rel=1e-3)
    # Strictly periodic after the ramp.
    assert SINE.sample(2.3).position == pytest.approx(SINE.sample(4.3).position, abs=1e-12)


def test_sine_without_ramp_starts_at_full_amplitude() -> None:
    s = Sine(D(10), D(30), 1.0, phase=math.pi / 2)
    assert s.sample(0.0).position == pytest.approx(D(40))
    assert s.sample(0.0).velocity == pytest.approx(0.0, abs=1e-12)


# ----- minimum jerk ---------------------------------------------------------------------------


def test_min_jerk_boundary_conditions() -> None:
    """Zero velocity and acceleration at both ends of every move, exact positions."""
    mj = MinJerk(0.0, (Waypoint(1.0, 2.0, 0.5), Waypoint(-0.5, 1.0), Waypoint(0.0, 3.0, 1.0)))
    t = 0.0
    q0 = mj.start
    for w in mj.waypoints:
        for tt, q in ((t, q0), (t + w.duration_s, w.position)):
            for eps in (0.0, 1e-9):
                s = mj.sample(tt + eps) if tt > 0 else mj.sample(tt)
                assert s.position == pytest.approx(q, abs=1e-8)
                assert s.velocity == pytest.approx(0.0, abs=1e-7)
                assert s.acceleration == pytest.approx(0.0, abs=1e-6)
        mid = mj.sample(t + w.duration_s / 2)
        assert mid.position == pytest.approx(0.5 * (q0 + w.position))
        assert abs(mid.velocity) == pytest.approx(1.875 * abs(w.position - q0) / w.duration_s)
        assert mid.acceleration == pytest.approx(0.0, abs=1e-9)
        t += w.duration_s + w.hold_s
        q0 = w.position
    assert mj.sample(t + 100.0) == (0.0, 0.0, 0.0)  # holds the last waypoint
    assert mj.duration_s == pytest.approx(7.5)


def test_min_jerk_repeat_is_periodic_and_must_close() -> None:
    period = MINJERK.duration_s
    for t in (0.7, 3.3, 5.0, 9.1):
        assert MINJERK.sample(t + 3 * period) == pytest.approx(MINJERK.sample(t), abs=1e-9)
    with pytest.raises(ValueError, match="must end at its start"):
        MinJerk(0.0, (Waypoint(1.0, 1.0),), repeat=True)
    with pytest.raises(ValueError, match="duration_s"):
        Waypoint(1.0, 0.0)
    with pytest.raises(ValueError, match="at least one"):
        MinJerk(0.0, ())


# ----- gait -----------------------------------------------------------------------------------


@pytest.mark.parametrize("joint", ["knee", "ankle"])
def test_gait_range_period_and_shape(joint: str) -> None:
    g = Gait(joint, 24.0)
    assert g.period_s == 5.0
    lo, hi = GAIT_RANGE[joint]
    ext = joint_extremes(g)
    assert ext.min_position == pytest.approx(lo, abs=1e-6)
    assert ext.max_position == pytest.approx(hi, abs=1e-6)
    assert g.sample(1.3).position == pytest.approx(g.sample(6.3).position, abs=1e-12)
    phase_of = {"min": ext.t_min / g.period_s, "max": ext.t_max / g.period_s}
    if joint == "knee":  # swing-phase peak flexion, near-straight in terminal stance
        assert 0.65 < phase_of["max"] < 0.8
        assert 0.3 < phase_of["min"] < 0.5 or phase_of["min"] > 0.95
    else:  # peak plantarflexion just after toe-off, peak dorsiflexion in late stance
        assert 0.55 < phase_of["min"] < 0.7
        assert 0.35 < phase_of["max"] < 0.55


def test_gait_custom_range_and_validation() -> None:
    g = Gait("knee", 30.0, minimum=D(10), maximum=D(40))
    ext = joint_extremes(g)
    assert (ext.min_position, ext.max_position) == pytest.approx((D(10), D(40)), abs=1e-6)
    with pytest.raises(ValueError, match="cadence_spm"):
        Gait("knee", 0.0)
    with pytest.raises(ValueError, match="below maximum"):
        Gait("ankle", 20.0, minimum=0.1, maximum=0.0)
    with pytest.raises(ValueError, match="joint"):
        Gait("hip", 20.0)


# ----- scaling --------------------------------------------------------------------------------


def test_rom_scale_scales_about_the_centre_and_offset_shifts() -> None:
    base = Exercise("x", Sine(D(20), D(45), 0.5, ramp_s=2.0), MINJERK)
    half = base.scaled(0.5, (D(5), D(-2)))
    for t in (0.0, 1.1, 2.7, 6.0, 11.0):
        b, h = base.sample(t), half.sample(t)
        assert h.position[0] == pytest.approx(D(45) + 0.5 * (b.position[0] - D(45)) + D(5))
        c = MINJERK.centre
        assert h.position[1] == pytest.approx(c + 0.5 * (b.position[1] - c) - D(2))
        assert h.velocity == pytest.approx(tuple(0.5 * v for v in b.velocity))
        assert h.acceleration == pytest.approx(tuple(0.5 * a for a in b.acceleration))
    ext = joint_extremes(half.knee)
    assert (ext.min_position, ext.max_position) == pytest.approx((D(40), D(60)), abs=1e-6)
    still = base.scaled(0.0)
    assert still.sample(3.0).position == pytest.approx((D(45), MINJERK.centre))
    assert still.sample(3.0).velocity == (0.0, 0.0)
    assert base.scaled(1.0) is base
    with pytest.raises(ValueError, match="rom_scale"):
        base.scaled(1.5)


def test_exercise_sample_layout_and_start_pose() -> None:
    ex = Exercise("k", SINE, Hold(0.1))
    s = ex.sample(1.0)
    assert s.position == (SINE.sample(1.0).position, 0.1)
    assert s.velocity[1] == 0.0
    assert ex.start_position == (SINE.centre, 0.1)
    assert ex.sample(-1.0) == ex.sample(0.0)
    with pytest.raises(KeyError):
        ex.profile("hip")


def test_a_chirp_sweeps_its_frequency_logarithmically_and_rests_at_both_ends() -> None:
    c = Chirp(D(4), D(45), 0.1, 2.0, sweep_s=60.0, ramp_s=3.0)
    assert c.frequency_hz(0.0) == 0.1 and c.frequency_hz(60.0) == pytest.approx(2.0)
    assert c.frequency_hz(30.0) == pytest.approx(math.sqrt(0.2))  # the geometric mean
    for t in (0.0, 60.0, 61.0, -1.0):
        assert c.sample(t) == (D(45), 0.0, 0.0)
    assert c.sample(59.9999).velocity == pytest.approx(0.0, abs=1e-6)
    # between the ramps: full amplitude, the phase's rate the instantaneous frequency
    t = 40.0
    q, v, _ = c.sample(t)
    f = c.frequency_hz(t)
    assert math.hypot((q - D(45)) / D(4), v / (D(4) * 2 * math.pi * f)) == pytest.approx(1.0)
    ext = joint_extremes(c)
    assert ext.max_position == pytest.approx(D(49), abs=1e-4)
    assert ext.min_position == pytest.approx(D(41), abs=1e-4)


@pytest.mark.parametrize("kw", [dict(f_start_hz=2.0, f_end_hz=1.0), dict(f_start_hz=0.0),
                                dict(f_end_hz=6.0), dict(ramp_s=40.0), dict(sweep_s=0.0),
                                dict(amplitude=-0.1)])
def test_a_chirp_refuses_a_backward_or_impossible_sweep(kw) -> None:
    args = dict(amplitude=D(4), centre=D(45), f_start_hz=0.1, f_end_hz=2.0, sweep_s=60.0,
                ramp_s=3.0) | kw
    with pytest.raises(ValueError):
        Chirp(**args)


def test_the_shipped_chirp_exercise_is_a_sweep_of_both_joints() -> None:
    ex = load_exercise(EXERCISES, "chirp")
    # flexed to 70°, where the knee's holding torque leaves room for the sweep's inertial
    # torque at 2 Hz (I·A·ω² ≈ 5.7 N·m) under the 15 N·m limit
    assert ex.knee == Chirp(D(3), D(70), 0.1, 2.0, 60.0, 3.0)
    assert ex.ankle == Chirp(D(3), D(-5), 0.1, 2.0, 60.0, 3.0)
    patient = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
    check_limits(ex, patient.limits)


# ----- YAML loader ----------------------------------------------------------------------------


def test_shipped_exercises_load() -> None:
    ex = load_exercises(EXERCISES)
    assert {"knee_sine_20deg_0p5hz", "knee_ankle_sine", "sit_to_extend_min_jerk", "gait_like",
            "hold"} <= set(ex)
    k = ex["knee_sine_20deg_0p5hz"]
    assert k.knee == Sine(D(20), D(45), 0.5, 0.0, 2.0)
    assert k.ankle == Hold(0.0)
    assert k.sample(0.0).velocity == (0.0, 0.0)
    assert isinstance(ex["sit_to_extend_min_jerk"].knee, MinJerk)
    assert isinstance(ex["gait_like"].ankle, Gait)


@pytest.mark.parametrize("patient", sorted(p.name for p in PATIENTS.glob("*.yaml")))
def test_shipped_exercises_fit_every_shipped_patient(patient: str) -> None:
    limits = load_patient_file(PATIENTS / patient).limits
    for exercise in load_exercises(EXERCISES).values():
        check_limits(exercise, limits, patient)


def test_radians_and_degrees_keys(tmp_path: Path) -> None:
    path = tmp_path / "e.yaml"
    path.write_text("exercises:\n  a:\n    knee: {type: hold, position: 0.5}\n"
                    "    ankle: {type: hold, position_deg: -10}\n")
    a = load_exercise(path, "a")
    assert a.start_position == pytest.approx((0.5, D(-10)))


GOOD = ("exercises:\n  ex1:\n    description: d\n"
        "    knee: {type: sine, amplitude_deg: 10, centre_deg: 40, frequency_hz: 0.5}\n"
        "    ankle: {type: hold, position_deg: 0}\n")

BAD = {
    "not a mapping": ("- 1\n", "expected a mapping with an 'exercises:'"),
    "unknown top key": (GOOD + "extra: 1\n", "extra: unknown top-level key"),
    "empty section": ("exercises: {}\n", "exercises: expected a non-empty mapping"),
    "missing joint": ("exercises:\n  ex1:\n    knee: {type: hold, position: 0}\n",
                      "ex1.ankle: missing"),
    "missing type": (GOOD.replace("type: hold, ", ""), "ex1.ankle.type: missing"),
    "unknown type": (GOOD.replace("type: hold", "type: spline"),
                     "ex1.ankle.type: 'spline' is not one of"),
    "missing key": (GOOD.replace("frequency_hz: 0.5", "phase: 0"),
                    "ex1.knee.frequency_hz: missing"),
    "missing angle": (GOOD.replace("centre_deg: 40, ", ""), "ex1.knee.centre: missing"),
    "not a number": (GOOD.replace("frequency_hz: 0.5", "frequency_hz: fast"),
                     "ex1.knee.frequency_hz: expected a number, got 'fast'"),
    "boolean": (GOOD.replace("frequency_hz: 0.5", "frequency_hz: true"),
                "ex1.knee.frequency_hz: expected a number"),
    "nan": (GOOD.replace("amplitude_deg: 10", "amplitude_deg: .nan"),
            "ex1.knee.amplitude_deg: must be finite"),
    "out of range": (GOOD.replace("frequency_hz: 0.5", "frequency_hz: 0"),
                     "ex1.knee.frequency_hz: 0 outside the allowed range (0, 5]"),
    "negative amplitude": (GOOD.replace("amplitude_deg: 10", "amplitude_deg: -10"),
                           "ex1.knee.amplitude_deg: -10 outside the allowed range [0, 180]"),
    "unknown key": (GOOD.replace("frequency_hz: 0.5", "frequency_hz: 0.5, frequencey: 1"),
                    "ex1.knee.frequencey: unknown key"),
    "rad and deg": (GOOD.replace("position_deg: 0", "position_deg: 0, position: 0"),
                    "ex1.ankle.position: give position (rad) or position_deg"),
    "profile not mapping": (GOOD.replace("{type: hold, position_deg: 0}", "3"),
                            "ex1.ankle: expected a mapping"),
    "description type": (GOOD.replace("description: d", "description: [1]"),
                         "ex1.description: expected a string"),
    "no waypoints": (GOOD.replace("{type: hold, position_deg: 0}",
                                  "{type: min_jerk, start: 0, waypoints: []}"),
                     "ex1.ankle.waypoints: expected a non-empty list"),
    "waypoint duration": (GOOD.replace("{type: hold, position_deg: 0}",
                                       "{type: min_jerk, start: 0, waypoints: "
                                       "[{position: 0.1, duration_s: 0}]}"),
                          "ex1.ankle.waypoints[0].duration_s: 0 outside the allowed range "
                          "(0, 3600]"),
    "waypoint key": (GOOD.replace("{type: hold, position_deg: 0}",
                                  "{type: min_jerk, start: 0, waypoints: "
                                  "[{position: 0.1, duration_s: 1, hold: 1}]}"),
                     "ex1.ankle.waypoints[0].hold: unknown key"),
    "repeat not closed": (GOOD.replace("{type: hold, position_deg: 0}",
                                       "{type: min_jerk, start: 0, repeat: true, waypoints: "
                                       "[{position: 0.1, duration_s: 1}]}"),
                          "ex1.ankle.repeat: a repeating move must end at its start"),
    "repeat not bool": (GOOD.replace("{type: hold, position_deg: 0}",
                                     "{type: min_jerk, start: 0, repeat: 1, waypoints: "
                                     "[{position: 0, duration_s: 1}]}"),
                        "ex1.ankle.repeat: expected true or false"),
    "gait range": (GOOD.replace("{type: hold, position_deg: 0}",
                                "{type: gait, cadence_spm: 20, min_deg: 5, max_deg: -5}"),
                   "ex1.ankle.min: 5° must be below max"),
    "gait cadence": (GOOD.replace("{type: hold, position_deg: 0}",
                                  "{type: gait, cadence_spm: 500}"),
                     "ex1.ankle.cadence_spm: 500 outside the allowed range [1, 130]"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_loader_errors_are_one_line_naming_file_exercise_and_key(case: str,
                                                                  tmp_path: Path) -> None:
    text, expected = BAD[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_exercises(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    assert expected in message


def test_loader_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_exercises(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("exercises:\n  a: [\n")
    with pytest.raises(ConfigError, match=r"not valid YAML \(line"):
        load_exercises(broken)
    with pytest.raises(ConfigError, match=r"exercise 'nope' not found; the file has: .*gait_like"):
        load_exercise(EXERCISES, "nope")


# ----- limits ---------------------------------------------------------------------------------

LIMITS = {"knee": JointLimits(0.0, D(120), 2.0, 15.0),
          "ankle": JointLimits(D(-40), D(20), 2.0, 15.0)}


def test_check_limits_passes_and_reports_extremes() -> None:
    ex = Exercise("ok", SINE, Hold(0.0))
    found = check_limits(ex, LIMITS)
    assert found["knee"].max_position == pytest.approx(D(65), abs=1e-6)


@pytest.mark.parametrize(("exercise", "expected"), [
    (Exercise("too_far", Sine(D(60), D(45), 0.1), Hold(0.0)),
     r"exercise too_far: knee reaches -0.2618 rad \(-15.0°\) at t=.* below min_position 0.0000"),
    (Exercise("toes_up", Hold(0.5), MinJerk(0.0, (Waypoint(D(25), 5.0),))),
     r"exercise toes_up: ankle reaches 0.4363 rad \(25.0°\) at t=5.000 s, above max_position "
     r"0.3491 rad \(20.0°\) of subjectX"),
    (Exercise("fast", Sine(D(20), D(45), 2.0), Hold(0.0)),
     r"exercise fast: knee moves at 4.38. rad/s .* above max_velocity 2 rad/s of subjectX"),
])
def test_check_limits_names_joint_time_and_limit(exercise: Exercise, expected: str) -> None:
    with pytest.raises(ConfigError, match=expected):
        check_limits(exercise, LIMITS, "subjectX")


def test_offset_can_push_out_and_rom_scale_can_bring_in() -> None:
    ex = Exercise("big", Sine(D(60), D(55), 0.2), Hold(0.0))
    with pytest.raises(ConfigError, match="below min_position"):
        check_limits(ex, LIMITS)
    check_limits(ex.scaled(0.8), LIMITS)  # 55 ± 48°
    with pytest.raises(ConfigError, match="ankle reaches"):
        check_limits(ex.scaled(0.8, (0.0, D(-45))), LIMITS)
