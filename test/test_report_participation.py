"""The report's participation (patient vs device work), repetitions and assistance level, on
synthetic bags whose answers are known by construction (exo_ros.recording.synthetic)."""

import json
import math
import re

import numpy as np
import pytest

from exo_ros.cli import exo_report
from exo_ros.recording.metrics import (
    CONTROL_STATUS,
    assistance_levels,
    compute_metrics,
    segment_repetitions,
)
from exo_ros.recording.session import JointSeries, SessionData, StatusSample, load_session
from exo_ros.recording.synthetic import exercise_session, write_bag

T0 = 1_700_000_000 * 10**9
RATE, F, CENTRE, DAMPING, STIFFNESS = 200.0, 0.5, 0.6, 4.0, 10.0
AMPLITUDE = {"knee": 0.3, "ankle": 0.1}
KNEE_SHARES = [0.9, 0.2, 0.4, 0.6, 0.8, 0.3]  # one per period; period 0 precedes repetition 1
ANKLE_SHARE = 0.7
FIRST = 0.5 / RATE  # the bag starts with the first sample, half a period after t = 0


def period_work(amplitude):
    """(∫ max(P, 0), ∫ max(−P, 0)) over one period of the total power P = τ·q̇, independently of
    the code under test: a dense grid of the analytic motion."""
    t = np.linspace(0.0, 1.0 / F, 400_001)[:-1]
    w = 2 * np.pi * F
    qd = amplitude * w * np.cos(w * t)
    power = (DAMPING * qd + STIFFNESS * amplitude * np.sin(w * t)) * qd
    dt = 1.0 / F / len(t)
    return np.sum(np.maximum(power, 0)) * dt, np.sum(np.maximum(-power, 0)) * dt


@pytest.fixture(scope="module")
def metrics(tmp_path_factory):
    entries = exercise_session(T0, rate=RATE, frequency=F, centre=CENTRE, damping=DAMPING,
                               stiffness=STIFFNESS, amplitude=AMPLITUDE,
                               share={"knee": KNEE_SHARES, "ankle": ANKLE_SHARE},
                               truth_bias=0.25, assist_kp={"knee": 22.5, "ankle": 6.0})
    bag = write_bag(tmp_path_factory.mktemp("participation") / "bag", entries)
    return compute_metrics(load_session(bag))


def test_repetitions_are_the_master_knee_cycles(metrics):
    # Upward crossings of the mean at t = 2, 4, 6, 8, 10 s (t = 0 is not one: the knee starts at
    # its mean going up, never below it before).
    assert [r.index for r in metrics.repetitions] == [1, 2, 3, 4]
    for rep, start in zip(metrics.repetitions, (2.0, 4.0, 6.0, 8.0), strict=True):
        assert rep.start == pytest.approx(start - FIRST, abs=1e-6)
        assert rep.end == pytest.approx(start + 2.0 - FIRST, abs=1e-6)


def test_patient_share_per_repetition_is_the_constructed_fraction(metrics):
    part = metrics.participation
    assert part.source == "/slave/patient_effort"
    knee, ankle = part.joints["knee"], part.joints["ankle"]
    assert [w.share for w in knee.repetitions] == pytest.approx(KNEE_SHARES[1:5], abs=1e-9)
    assert [w.share for w in ankle.repetitions] == pytest.approx([ANKLE_SHARE] * 4, abs=1e-9)
    # Every period does the same total work: the shares over several are the mean of the α's.
    assert knee.all_repetitions.share == pytest.approx(np.mean(KNEE_SHARES[1:5]), abs=1e-9)
    assert knee.session.share == pytest.approx(np.mean(KNEE_SHARES), abs=1e-9)
    assert ankle.session.share == pytest.approx(ANKLE_SHARE, abs=1e-9)
    assert knee.samples == ankle.samples == int(12 * RATE)


def test_work_is_the_positive_mechanical_work_in_joules(metrics):
    for joint, jp in metrics.participation.joints.items():
        positive, negative = period_work(AMPLITUDE[joint])
        alphas = KNEE_SHARES[1:5] if joint == "knee" else [ANKLE_SHARE] * 4
        for w, alpha in zip(jp.repetitions, alphas, strict=True):
            # 200 Hz zero-order hold against the dense integral: well under 1 %.
            assert w.patient_work == pytest.approx(alpha * positive, rel=1e-3)
            assert w.device_work == pytest.approx((1 - alpha) * positive, rel=1e-3)
            assert w.patient_braking_work == pytest.approx(alpha * negative, rel=2e-3)
        assert jp.all_repetitions.patient_work == pytest.approx(
            sum(w.patient_work for w in jp.repetitions), rel=1e-12)


def test_the_estimate_is_compared_with_the_simulated_truth(metrics):
    part = metrics.participation
    assert part.truth_source == "/sim/patient_effort"
    assert part.estimate_rms_error["knee"] == pytest.approx(0.25, abs=1e-9)
    # truth = estimate − 0.25 N·m: a different work split, computed the same way.
    assert part.truth["ankle"].session.share != pytest.approx(ANKLE_SHARE, abs=1e-3)
    assert 0.0 < part.truth["ankle"].session.share < 1.0


def test_range_of_motion_and_tracking_over_the_repetitions(metrics):
    knee, ankle = metrics.joints["knee"], metrics.joints["ankle"]
    assert knee.range_of_motion == pytest.approx(2 * AMPLITUDE["knee"], rel=1e-4)
    assert ankle.range_of_motion == pytest.approx(2 * AMPLITUDE["ankle"], rel=1e-4)
    assert knee.repetition_rms_error == pytest.approx(0.02, abs=1e-12)


def test_assistance_level_from_the_controller_diagnostics(metrics):
    assert metrics.assistance["knee"].mean_kp == pytest.approx(22.5)
    assert metrics.assistance["ankle"].samples == 23  # a status every 0.5 s of 12 s
    assert metrics.to_dict()["assistance"]["ankle"]["mean_kp"] == pytest.approx(6.0)


def test_assistance_statistics_and_what_is_ignored():
    def status(t, name=CONTROL_STATUS, **values):
        return StatusSample(round(t * 1e9), name, 0, "", tuple(values.items()))

    statuses = [status(0.0, mode="follow"),  # not in assist: no key
                status(0.5, **{"assist_kp.knee": "30.0"}),
                status(1.0, **{"assist_kp.knee": "20.0", "assist_kp.ankle": "nan"}),
                status(1.5, **{"assist_kp.knee": "n/a"}),
                status(2.0, **{"assist_kp.knee": "25.0"}),
                status(2.5, name="can_driver: bus", **{"assist_kp.knee": "99"})]
    levels = assistance_levels(statuses)
    assert list(levels) == ["knee"]
    assert (levels["knee"].samples, levels["knee"].mean_kp, levels["knee"].min_kp,
            levels["knee"].max_kp) == (3, 25.0, 20.0, 30.0)
    assert assistance_levels(statuses[:1]) == {}


def test_segmentation_ignores_noise_and_follows_uneven_cycles():
    rng = np.random.default_rng(3)
    dt = 0.002
    periods = [1.5, 2.5, 2.0, 3.0, 1.8, 2.2]  # one sine cycle each, from the mean upwards
    bounds = np.concatenate(([0.0], np.cumsum(periods)))
    t = np.arange(0, bounds[-1] - 0.1, dt)  # ends 0.1 s before the last crossing
    k = np.searchsorted(bounds, t, side="right") - 1
    q = 0.8 + 0.4 * np.sin(2 * np.pi * (t - bounds[k]) / np.asarray(periods)[k])
    reps = segment_repetitions(t, q + rng.normal(0, 0.004, len(t)))  # noise: 0.5 % of range
    # The cycle starting at t = 0 is not one (never below the mean before); the last one is
    # not closed.
    assert [r.start for r in reps] == pytest.approx(bounds[1:5], abs=0.02)
    assert [r.end for r in reps] == pytest.approx(bounds[2:6], abs=0.02)


def test_segmentation_needs_the_dip_below_the_hysteresis_band():
    t = np.arange(0, 8, 0.01)
    q = np.sin(np.pi * t)  # range 2, mean 0: the band reaches 0.2 below the mean
    # A shallow wobble around the mean at 5 s (down to −0.1 only) would be a crossing without
    # the hysteresis; it is not a repetition boundary.
    wobble = (t > 4.9) & (t < 5.1)
    q_wobble = np.where(wobble, -0.1 * np.sin(2 * np.pi * (t - 5.0) / 0.1), q)
    assert [r.start for r in segment_repetitions(t, q)] == pytest.approx([2.0, 4.0], abs=1e-6)
    assert [r.start for r in segment_repetitions(t, q_wobble)] == pytest.approx([2.0, 4.0],
                                                                                 abs=0.02)
    assert segment_repetitions(t, np.radians(0.9) * np.sin(np.pi * t)) == ()  # < 2°: still
    # Starting below the band: the first upward crossing already counts.
    assert segment_repetitions(t, -np.cos(np.pi * t))[0].start == pytest.approx(0.5, abs=1e-6)


def test_without_velocity_or_motor_torque_the_shares_are_not_invented():
    ns = np.arange(1000, dtype=np.int64) * 5_000_000
    t = ns * 1e-9
    nan = np.full(len(t), math.nan)
    q = 0.5 + 0.3 * np.sin(np.pi * t)
    session = SessionData(source="memory", start_ns=0, end_ns=int(ns[-1]), series={
        "/master/joint_states": {"knee": JointSeries(ns, ns, q, nan, nan)},
        "/slave/joint_states": {"knee": JointSeries(ns, ns, q, nan, nan)},  # position only
        "/slave/patient_effort": {"knee": JointSeries(ns, np.zeros_like(ns), nan, nan,
                                                      np.ones(len(t)))},
    })
    m = compute_metrics(session)
    knee = m.participation.joints["knee"]
    assert knee.samples == 0
    assert math.isnan(knee.session.share) and knee.session.patient_work == 0.0
    assert len(knee.repetitions) == len(m.repetitions) == 1
    json.dumps(m.to_dict())  # NaN → null: still valid JSON


def test_receive_time_alignment_when_the_estimate_is_unstamped():
    ns = np.arange(2000, dtype=np.int64) * 5_000_000
    t = ns * 1e-9
    nan = np.full(len(t), math.nan)
    q, qd = 0.5 + 0.3 * np.sin(np.pi * t), 0.3 * np.pi * np.cos(np.pi * t)
    tau = 3.0 * qd
    session = SessionData(source="memory", start_ns=0, end_ns=int(ns[-1]), series={
        "/master/joint_states": {"knee": JointSeries(ns, ns, q, nan, nan)},
        "/slave/joint_states": {"knee": JointSeries(ns, ns, q, qd, 0.75 * tau)},
        "/slave/patient_effort": {"knee": JointSeries(ns + 1000, np.zeros_like(ns), nan, nan,
                                                      0.25 * tau)},
    })
    knee = compute_metrics(session).participation.joints["knee"]
    assert knee.all_repetitions.share == pytest.approx(0.25, abs=1e-4)


def test_exo_report_writes_the_participation_table_and_plots(tmp_path, capsys):
    entries = exercise_session(T0, duration=8.0, rate=100.0, share=[0.5, 0.35, 0.65],
                               assist_kp={"knee": 18.0, "ankle": 4.0})
    bag = write_bag(tmp_path / "bag", entries)
    out = tmp_path / "report"
    assert exo_report.main([str(bag), "--out", str(out)]) == 0
    assert "participation (patient's share of the work, 2 repetitions): knee 50.0 %, " \
           "ankle 50.0 %" in capsys.readouterr().out
    for name in ("participation.png", "assistance.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "report.md").read_text()
    rows = re.findall(r"^\| (\d) \| [\d.]+ \| 2\.00 \| [\d.]+ \| [\d.]+ \| ([\d.]+) "
                      r"\| [\d.]+ \| [\d.]+ \| ([\d.]+) \|$", report, re.MULTILINE)
    assert rows == [("1", "35.0", "35.0"), ("2", "65.0", "65.0")]
    assert "![Participation: patient vs device](participation.png)" in report
    assert "| knee | 15 | 18.00 | 18.00 | 18.00 |" in report
    m = json.loads((out / "metrics.json").read_text())
    shares = [w["share"] for w in m["participation"]["joints"]["knee"]["repetitions"]]
    assert shares == pytest.approx([0.35, 0.65], abs=1e-9)


def test_one_disturbed_repetition_does_not_move_the_typical_range_or_error():
    # Four repetitions (crossings at 2, 4, 6, 8, 10 s); in the first, the slave falls 0.8 rad
    # away for 0.3 s (the engagement from rest, or a fault's fall, looks like this).
    ns = np.arange(0, 12_000, 5, dtype=np.int64) * 1_000_000
    t = ns * 1e-9
    nan = np.full(len(t), math.nan)
    q = 0.6 + 0.3 * np.sin(np.pi * t)
    fall = (t > 2.5) & (t < 2.8)
    slave = q + 0.01 + np.where(fall, 0.8, 0.0)
    session = SessionData(source="memory", start_ns=0, end_ns=int(ns[-1]), series={
        "/master/joint_states": {"knee": JointSeries(ns, ns, q, nan, nan)},
        "/slave/joint_states": {"knee": JointSeries(ns, ns, slave, nan, nan)},
    })
    m = compute_metrics(session)
    assert len(m.repetitions) == 4
    knee = m.joints["knee"]
    assert knee.range_of_motion == pytest.approx(0.6, rel=1e-4)
    assert knee.repetition_rms_error == pytest.approx(0.01, abs=1e-12)
    assert knee.rms_error > 0.1  # the whole-session figure does see the fall
