"""`exo_ros.model.identify` and `exo_model identify`: gravity scales and friction from slow
motion or holds, with confidence intervals, and the patient-file override they write.

The synthetic tests generate the motors' torque from a model with known θ and white noise (the
CIs must cover the truth about 95 % of the time); the closed-loop test is the issue's check: the
core controller (test/leg_sim.py ClosedLoop, simulated time) on a plant whose masses are 20 %
heavier than the patient file says, with doubled viscous friction and a Coulomb friction the
file does not have, identified from its own recording, then re-run with the override: the
gravity check at rest that flagged the 20 % is within a few per cent.
"""

import dataclasses
import json
import math

import numpy as np
import pytest
from leg_sim import PASSIVE_RANGE, ClosedLoop, LegWithStops
from paths import PATIENTS

from exo_ros.cli import exo_model
from exo_ros.control import ControlGains, Controller, GravityCheck, Mode
from exo_ros.control.tick import ControlCore, ControlSettings
from exo_ros.model.identify import (
    IdentificationError,
    Selection,
    SlaveRecord,
    identify,
    override_values,
    patient_override_text,
)
from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
from exo_ros.patient import load_patient_file, patient_schema
from exo_ros.safety import SafetyConfig, SafetyLayer
from exo_ros.schema import read_yaml

PATIENT_FILE = PATIENTS / "subject2_65kg_170cm.yaml"
SUBJECT2 = load_patient_file(PATIENT_FILE)
FRAME = SUBJECT2.joint_space_leg().frame
BODY = JointSpaceLeg(SUBJECT2.body_model(), FRAME)
LIMITS = [(SUBJECT2.limits[j].min_position, SUBJECT2.limits[j].max_position)
          for j in JOINT_NAMES]
RANGES = {field.name: field.range for field in patient_schema() if field.range}
MOTORS = (25.0, 15.0)  # config/exoskeleton.yaml: AK70-10 knee, AK60-6 ankle
DEG = math.radians(1.0)


# ----- synthetic data: the model itself with known θ ----------------------------------------

TRUE = {"gravity_scale.knee": 1.2, "gravity_scale.ankle": 1.1, "friction.knee": 0.6,
        "coulomb.knee": 0.3, "friction.ankle": 0.4, "coulomb.ankle": 0.1}


def sines(duration=30.0, rate=500.0, hold_s=0.0):
    """Slow knee and ankle sines (0.1 / 0.13 Hz), optionally after a hold: t, q, q̇, q̈."""
    t = np.arange(0.0, duration, 1.0 / rate)
    tm = np.maximum(t - hold_s, 0.0)
    moving = t >= hold_s
    out = []
    for centre, amp, f in ((60 * DEG, 25 * DEG, 0.1), (0.0, 12 * DEG, 0.13)):
        w = 2 * math.pi * f
        out.append((centre + amp * np.sin(w * tm), amp * w * np.cos(w * tm) * moving,
                    -amp * w * w * np.sin(w * tm) * moving))
    q, qd, qdd = (np.column_stack([out[0][k], out[1][k]]) for k in range(3))
    return t, q, qd, qdd


def true_torque(q, qd, qdd, truth=TRUE):
    """τ = M q̈ + C + s·G + b q̇ + c sgn(q̇) of the body with θ = `truth`."""
    model = dataclasses.replace(
        BODY.model, gravity_scale1=truth["gravity_scale.knee"],
        gravity_scale2=truth["gravity_scale.ankle"], friction1=truth["friction.knee"],
        friction2=truth["friction.ankle"])
    leg = JointSpaceLeg(model, FRAME)
    tau = np.array([leg.inverse(tuple(a), tuple(b), tuple(c)) for a, b, c in zip(q, qd, qdd,
                                                                                 strict=True)])
    tau[:, 0] += truth["coulomb.knee"] * np.sign(qd[:, 0])
    tau[:, 1] += truth["coulomb.ankle"] * np.sign(qd[:, 1])
    return tau


@pytest.fixture(scope="module")
def synthetic():
    t, q, qd, qdd = sines()
    return t, q, qd, true_torque(q, qd, qdd)


def test_noise_free_data_give_the_parameters_exactly(synthetic):
    t, q, qd, tau = synthetic
    ident = identify(SlaveRecord(t, q, qd, tau), BODY, LIMITS, SUBJECT2.friction)
    for name, value in TRUE.items():
        assert ident[name].identified
        assert ident[name].value == pytest.approx(value, abs=1e-4), name


def test_confidence_intervals_cover_the_truth_at_their_level(synthetic):
    """16 noise draws × 6 parameters: about 95 % of the intervals hold the true value, and the
    errors scaled by their standard errors scatter like a standard normal."""
    t, q, qd, tau = synthetic
    covered, z = 0, []
    for seed in range(16):
        rng = np.random.default_rng(seed)
        noisy = tau + rng.normal(0.0, (0.1, 0.03), tau.shape)
        ident = identify(SlaveRecord(t, q, qd, noisy), BODY, LIMITS, SUBJECT2.friction)
        for name, value in TRUE.items():
            e = ident[name]
            covered += e.covers(value)
            z.append((e.value - value) / e.std_error)
            assert e.ci[1] - e.ci[0] < 0.2 * value  # informative: within ±10 %
    assert covered >= 84  # of 96; 95 % expected (91), 84 is 3.4 sd below
    assert 0.75 < np.std(z) < 1.3


def test_too_little_usable_motion_is_one_line_that_says_what_to_record(synthetic):
    t, q, qd, tau = synthetic
    short = slice(0, 1000)  # 2 s
    with pytest.raises(IdentificationError, match=r"only \d+ usable 0.2 s blocks.*record at "
                       r"least 6 s of slow motion"):
        identify(SlaveRecord(t[short], q[short], qd[short], tau[short]), BODY, LIMITS)
    fast = SlaveRecord(t, q, qd * 10.0, tau)  # nothing slow enough
    with pytest.raises(IdentificationError, match="only 0 usable"):
        identify(fast, BODY, LIMITS)
    # Outside the joint limits (an anatomical stop could carry the leg): not used.
    with pytest.raises(IdentificationError, match="only 0 usable"):
        identify(SlaveRecord(t, q, qd, tau), BODY, [(1.5, 2.0), LIMITS[1]])


def test_a_hanging_shank_loads_nothing_to_identify_its_gravity_scale_from():
    t = np.arange(0.0, 20.0, 0.002)
    q = np.tile((90 * DEG, 0.0), (len(t), 1))  # seated: the shank hangs, only the foot loads
    zeros = np.zeros_like(q)
    with pytest.raises(IdentificationError, match="hardly loaded the motors"):
        identify(SlaveRecord(t, q, zeros, true_torque(q, zeros, zeros)), BODY, LIMITS)


def test_a_joint_that_never_moved_keeps_the_file_friction_and_says_why():
    """Holds and knee motion only: the ankle's friction cannot be identified, the file's
    viscous friction stands in for it, and the gravity scales are still found."""
    t, q, qd, qdd = sines()
    q[:, 1], qd[:, 1], qdd[:, 1] = -10 * DEG, 0.0, 0.0
    truth = {**TRUE, "friction.ankle": SUBJECT2.friction[1]}
    ident = identify(SlaveRecord(t, q, qd, true_torque(q, qd, qdd, truth)), BODY, LIMITS,
                     SUBJECT2.friction)
    assert not ident["friction.ankle"].identified and not ident["coulomb.ankle"].identified
    assert "ankle moved faster than" in ident["friction.ankle"].note
    assert ident["gravity_scale.ankle"].value == pytest.approx(1.1, abs=1e-4)
    assert ident["friction.knee"].value == pytest.approx(0.6, abs=1e-3)
    values = override_values(ident, RANGES)
    assert "friction.ankle" not in values and values["friction.knee"] == pytest.approx(0.6)


def test_a_vague_estimate_is_reported_but_not_written(synthetic):
    """Noisy knee torque (1 N·m per sample): the knee's friction CI is wider than ±25 %, so the
    file keeps its value; the precise gravity scales are written."""
    t, q, qd, tau = synthetic
    noisy = tau + np.random.default_rng(3).normal(0.0, (1.0, 0.03), tau.shape)
    ident = identify(SlaveRecord(t, q, qd, noisy), BODY, LIMITS, SUBJECT2.friction)
    knee = ident["friction.knee"]
    assert knee.identified and not knee.write and "too wide to write" in knee.note
    assert knee.covers(TRUE["friction.knee"])
    values = override_values(ident, RANGES)
    assert "friction.knee" not in values
    assert values["model.gravity_scale.knee"] == pytest.approx(1.2, rel=0.01)
    assert values["friction.ankle"] == pytest.approx(ident["friction.ankle"].value, abs=1e-4)
    ankle = ident["friction.ankle"]
    assert abs(ankle.value - TRUE["friction.ankle"]) < 4 * ankle.std_error


def test_the_override_refuses_a_value_outside_the_patient_file_range(synthetic):
    t, q, qd, qdd = sines()
    ident = identify(SlaveRecord(t, q, qd, true_torque(q, qd, qdd, {**TRUE,
                                                                 "gravity_scale.knee": 2.6})),
                     BODY, LIMITS)
    with pytest.raises(IdentificationError, match=r"gravity_scale.knee = 2.6.*outside the "
                       r"patient file's range \[0.5, 2\].*no file written"):
        override_values(ident, RANGES)


# ----- the closed loop ----------------------------------------------------------------

MASS_ERROR = 1.2
COULOMB = (0.3, 0.1)  # N·m, tanh-smoothed at 0.01 rad/s in the plant
HOME = (60 * DEG, 0.0)
ACCEL = 1.5  # rad/s², the master's trapezoidal moves


class FrictionPlant(LegWithStops):
    """The anatomical-stop leg plus Coulomb friction (which the patient file does not have)."""

    def accel(self, q, qd, tau):
        return super().accel(q, qd, [tau[j] - COULOMB[j] * math.tanh(qd[j] / 0.01)
                                     for j in range(2)])


class Recording:
    """Wraps the plant: keeps (q, q̇, τ applied) at every plant step, as the motors report."""

    def __init__(self, plant):
        self.plant, self.rows = plant, []

    def step(self, q, qd, tau, h):
        self.rows.append((*q, *qd, *tau))
        return self.plant.step(q, qd, tau, h)


def trapezoid(t, a, b, v):
    """(q, q̇) of a move a → b: ACCEL up to speed v, cruise, ACCEL down; and its duration."""
    d, sign = abs(b - a), 1.0 if b >= a else -1.0
    if d == 0.0:
        return b, 0.0, 0.0
    v = min(v, math.sqrt(d * ACCEL))
    ta = v / ACCEL
    tc = (d - v * ta) / v
    total = 2 * ta + tc
    if t < ta:
        return a + sign * 0.5 * ACCEL * t * t, sign * ACCEL * t, total
    if t < ta + tc:
        return a + sign * (0.5 * v * ta + v * (t - ta)), sign * v, total
    r = max(total - t, 0.0)
    return b - sign * 0.5 * ACCEL * r * r, sign * ACCEL * r, total


def sweeps(start, legs):
    """Moves out and back from each leg's first point, at each of its speeds, in turn."""
    moves, t0 = [], start
    for home, far, speeds in legs:
        for v in speeds:
            for a, b in ((home, far), (far, home)):
                total = trapezoid(0.0, a, b, v)[2]
                moves.append((t0, a, b, v, total))
                t0 += total
    return moves


#: Slow sweeps at several speeds for both joints, from t = 4 s: about 24 s of motion.
KNEE_MOVES = sweeps(4.0, [(HOME[0], 90 * DEG, (0.2, 0.35, 0.5, 0.65)),
                          (HOME[0], 35 * DEG, (0.3, 0.55))])
ANKLE_MOVES = sweeps(4.0, [(0.0, -20 * DEG, (0.1, 0.2, 0.3, 0.4)), (0.0, 12 * DEG, (0.15, 0.35))])


def along(t, moves, rest):
    for t0, a, b, v, total in moves:
        if t0 <= t < t0 + total:
            q, qd, _ = trapezoid(t - t0, a, b, v)
            return q, qd
    return rest, 0.0


def identification_master(t):
    knee, knee_rate = along(t, KNEE_MOVES, HOME[0])
    ankle, ankle_rate = along(t, ANKLE_MOVES, HOME[1])
    return (knee, ankle), (knee_rate, ankle_rate)


def session(patient, plant_model, until, master):
    """FOLLOW on `patient`'s model against `plant_model`: the plant's record, the trace, and
    the gravity check fed as exo_controller feeds it (full torque, inside the soft limits)."""
    leg = patient.joint_space_leg()
    layer = SafetyLayer.for_patient(patient, MOTORS, SafetyConfig(), period=0.002)
    core = ControlCore(leg, Controller(leg, ControlGains(), patient.limits), layer,
                       ControlSettings(period=0.002))
    core.request_mode(Mode.FOLLOW)
    plant = Recording(FrictionPlant(patient, stops=PASSIVE_RANGE, stiffness=50.0,
                                    leg_model=plant_model))
    loop = ClosedLoop(core, plant, HOME, period=0.002, delay=1)
    loop.run(until, master)
    check = GravityCheck()
    soft = [(j.soft.soft_lower, j.soft.soft_upper) for j in layer.joints]
    trace = loop.trace
    for k in range(1, len(trace)):
        t, q, qd, _, result = trace[k]
        out = result.safety
        inside = all(lo < v < hi for v, (lo, hi) in zip(q, soft, strict=True))
        if out.torque_on and out.ramp >= 1.0 and inside:
            # the motors measure the torque applied now: the command of the tick before
            check.update(t - trace[k - 1][0], qd, trace[k - 1][3], leg.gravity_torque(*q))
        else:
            check.interrupt()
    return np.array(plant.rows), trace, check


def rest_verdict(patient, plant_model, pose, hold_s=4.0, start=1.0, speed=0.3):
    """Move from HOME to `pose`, hold it: the gravity check's verdict at the end of the hold."""
    moves = [[(start, HOME[j], pose[j], speed, trapezoid(0.0, HOME[j], pose[j], speed)[2])]
             for j in range(2)]

    def master(t):
        (knee, knee_rate), (ankle, ankle_rate) = (
            along(t, moves[j], pose[j] if t >= start else HOME[j]) for j in range(2))
        return (knee, ankle), (knee_rate, ankle_rate)

    moved = max(m[0][4] for m in moves)
    _, _, check = session(patient, plant_model, start + moved + hold_s, master)
    return check.verdict()


def test_identify_a_heavier_leg_with_doubled_friction_then_the_gravity_check_is_ok(tmp_path):
    body = SUBJECT2.body_model()
    plant = dataclasses.replace(body.scaled(MASS_ERROR), friction1=2 * body.friction1,
                                friction2=2 * body.friction2)
    rows, trace, check = session(SUBJECT2, plant, 31.0, identification_master)
    assert not any(r[4].safety.faults for r in trace)
    before = check.verdict()  # the final rest at HOME (from about 28.5 s)
    assert before is not None
    g = before.model[0]
    assert before.mismatch[0] == pytest.approx((MASS_ERROR - 1.0) * g, rel=0.1)
    # The motors' record at 500 Hz, with sensor noise.
    rng = np.random.default_rng(7)
    a = rows[::2]
    record = SlaveRecord(np.arange(len(a)) * 0.002,
                         a[:, 0:2] + rng.normal(0.0, 1e-4, (len(a), 2)),
                         a[:, 2:4] + rng.normal(0.0, 0.01, (len(a), 2)),
                         a[:, 4:6] + rng.normal(0.0, 0.02, (len(a), 2)))
    ident = identify(record, BODY, LIMITS, SUBJECT2.friction, selection=Selection())
    print("\n".join(ident.table()))
    truth = {"gravity_scale.knee": MASS_ERROR, "gravity_scale.ankle": MASS_ERROR,
             "friction.knee": 2 * body.friction1, "friction.ankle": 2 * body.friction2,
             "coulomb.knee": COULOMB[0], "coulomb.ankle": COULOMB[1]}
    for name, value in truth.items():
        assert ident[name].identified
        assert ident[name].value == pytest.approx(value, rel=0.05), name
    for name in ("gravity_scale.knee", "gravity_scale.ankle"):
        assert ident[name].value == pytest.approx(MASS_ERROR, rel=0.01), name
        assert ident[name].ci[1] - ident[name].ci[0] < 0.02
    # The override, written as a patient file and loaded as any node loads one.
    text = patient_override_text(read_yaml(PATIENT_FILE), override_values(ident, RANGES), ident,
                                 "test")
    out = tmp_path / "identified.yaml"
    out.write_text(text, encoding="utf-8")
    identified = load_patient_file(out)
    assert identified.gravity_scale == pytest.approx((MASS_ERROR, MASS_ERROR), rel=0.01)
    assert identified.friction == pytest.approx((0.6, 0.6), rel=0.05)
    # The scales correct the controller's model, not the body a simulated leg is built from.
    assert identified.body_model() == dataclasses.replace(
        SUBJECT2.body_model(), friction1=identified.friction[0],
        friction2=identified.friction[1])
    assert identified.leg_model().gravity_scale1 == identified.gravity_scale[0]
    # The re-run: same plant, the identified model; rests at two poses.
    for pose in (HOME, (40 * DEG, -15 * DEG)):
        verdict = rest_verdict(identified, plant, pose)
        print(pose, verdict.message())
        assert verdict.ok
        for j in range(2):
            assert abs(verdict.mismatch[j]) <= 0.05 * abs(verdict.model[j]) + 0.05


# ----- exo_model identify BAG ---------------------------------------------------------------

T0_NS = 1_700_000_000_000_000_000


def write_session_bag(path, t, q, qd, tau, patient_text=None):
    """/slave/joint_states as the driver publishes them (stamped), and the patient file beside
    the bag as exo_sim and exo_record store it."""
    from exo_ros.recording.synthetic import joint_state, write_bag

    entries = []
    for ti, qi, vi, ei in zip(t, q, qd, tau, strict=True):
        ns = T0_NS + round(ti * 1e9)
        entries.append(("/slave/joint_states", ns, joint_state(ns, JOINT_NAMES, qi, vi, ei)))
    write_bag(path, entries, writer="exo")
    if patient_text is not None:
        (path / "patient.yaml").write_text(patient_text, encoding="utf-8")
    return path


def test_cli_identifies_a_bag_prints_the_table_and_writes_a_loadable_patient_file(
        tmp_path, capsys):
    t, q, qd, qdd = sines(duration=24.0, rate=50.0)
    bag = write_session_bag(tmp_path / "bag", t, q, qd, true_torque(q, qd, qdd),
                            PATIENT_FILE.read_text(encoding="utf-8"))
    out = tmp_path / "subject2.identified.yaml"
    assert exo_model.main(["identify", str(bag), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "patient subject2" in text and "95 % CI" in text
    line = next(x for x in text.splitlines() if x.strip().startswith("gravity_scale.knee"))
    assert float(line.split()[1]) == pytest.approx(1.2, abs=1e-3)
    assert f"written to {out}" in text
    written = out.read_text(encoding="utf-8")
    assert written.startswith("# exo_model identify") and "coulomb.knee" in written
    identified = load_patient_file(out)
    assert identified.gravity_scale == pytest.approx((1.2, 1.1), abs=1e-3)
    assert identified.friction == pytest.approx((0.6, 0.4), abs=1e-3)
    assert identified.limits == SUBJECT2.limits and identified.id == SUBJECT2.id
    # --json: the same numbers for a machine.
    assert exo_model.main(["identify", str(bag), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["estimates"]["coulomb.ankle"]["value"] == pytest.approx(0.1, abs=1e-3)
    assert data["override"]["model.gravity_scale.ankle"] == pytest.approx(1.1, abs=1e-3)
    assert data["written"] is None


def test_cli_errors_are_one_line(tmp_path, capsys):
    t, q, qd, qdd = sines(duration=3.0, rate=50.0)
    tau = true_torque(q, qd, qdd)
    short = write_session_bag(tmp_path / "short", t, q, qd, tau,
                              PATIENT_FILE.read_text(encoding="utf-8"))
    assert exo_model.main(["identify", str(short), "--out", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "only" in err and "usable" in err
    assert not (tmp_path / "x.yaml").exists()
    bare = write_session_bag(tmp_path / "bare", t, q, qd, tau)
    assert exo_model.main(["identify", str(bare)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "give --patient FILE" in err
    assert exo_model.main(["identify", str(tmp_path / "missing")]) == 2
    assert "no such bag" in capsys.readouterr().err
