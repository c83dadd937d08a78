"""Homing across power cycles: the shutdown pose file and the lost-zero (whole revolution) check."""

from __future__ import annotations

import datetime
import math

import pytest

from exo_ros.canbus.homing import (
    PoseFileError,
    check_homing,
    joint_revolution,
    pose_path_for,
    read_shutdown_pose,
    write_shutdown_pose,
)

DEG = math.radians


@pytest.mark.parametrize(("gear", "degrees"), [(6, 60.0), (10, 36.0), (9, 40.0), (64, 5.625)])
def test_one_motor_revolution_at_the_joint(gear, degrees):
    assert math.degrees(joint_revolution(gear)) == pytest.approx(degrees)
    assert math.degrees(joint_revolution(gear, 2.0)) == pytest.approx(degrees / 2)


@pytest.mark.parametrize(("gear", "rev_deg"), [(6, 60.0), (10, 36.0), (9, 40.0)])
@pytest.mark.parametrize("k", [1, -1, 2, -3])
def test_a_jump_by_whole_revolutions_is_a_lost_zero(gear, rev_deg, k):
    stored = DEG(12.0)
    measured = stored + DEG(k * rev_deg + 1.5)  # a little settling on top
    problem = check_homing(stored, measured, gear, joint="knee")
    assert problem is not None
    assert problem.revolutions == k
    assert problem.joint == "knee"
    assert math.degrees(problem.jump) == pytest.approx(k * rev_deg + 1.5)
    assert f"{k:+d} × {rev_deg:.0f}°" in problem.message and "lost zero" in problem.message
    recovery = problem.recovery(1)
    assert "exo_can zero --id 1" in recovery and "re-home" in recovery


@pytest.mark.parametrize("moved_deg", [0.0, 3.0, -4.0, 20.0, -25.0, 90.0])
def test_no_problem_when_not_near_a_whole_revolution(moved_deg):
    """Unchanged, settled a little, or moved by hand while off by a non-revolution angle."""
    assert check_homing(DEG(30.0), DEG(30.0 + moved_deg), 6.0) is None


def test_tolerance_is_configurable_and_capped_at_a_quarter_revolution():
    assert check_homing(0.0, DEG(36.0 + 4.0), 10.0) is not None  # default 5°
    assert check_homing(0.0, DEG(36.0 + 4.0), 10.0, tolerance=DEG(2.0)) is None
    # a huge tolerance must not turn "did not move" into a lost zero or swallow everything
    assert check_homing(0.0, DEG(18.0), 10.0, tolerance=DEG(30.0)) is None
    assert check_homing(0.0, DEG(36.0 + 9.0), 10.0, tolerance=DEG(30.0)) is not None


def test_gear_includes_the_external_joint_gear():
    # AK80-9 through an extra 2:1 → 20° per motor revolution at the joint
    assert check_homing(0.0, DEG(20.0), 9.0 * 2.0).revolutions == 1
    assert check_homing(0.0, DEG(20.0), 9.0) is None


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_poses_raise(bad):
    with pytest.raises(ValueError):
        check_homing(bad, 0.0, 6.0)
    with pytest.raises(ValueError):
        check_homing(0.0, bad, 6.0)


def test_pose_file_round_trip(tmp_path, monkeypatch):
    monkeypatch.delenv("EXO_ROS_POSE_DIR", raising=False)
    path = pose_path_for(tmp_path / "exoskeleton.yaml")
    assert path == tmp_path / "exoskeleton.last_pose.yaml"  # beside the device file
    monkeypatch.setenv("EXO_ROS_POSE_DIR", str(tmp_path / "state"))
    elsewhere = pose_path_for(tmp_path / "lab2" / "exoskeleton.yaml")
    in_dir = pose_path_for(tmp_path / "exoskeleton.yaml")
    assert in_dir.parent == tmp_path / "state" and in_dir.name.startswith("exoskeleton-")
    assert in_dir.name.endswith(".last_pose.yaml")
    assert elsewhere != in_dir  # two device files of the same name never share a pose
    assert read_shutdown_pose(path) is None  # no file yet: nothing to compare
    when = datetime.datetime(2026, 12, 17, 12, 0, tzinfo=datetime.UTC)
    write_shutdown_pose(path, {"knee": 0.31, "ankle": -0.02}, when)
    assert read_shutdown_pose(path) == {"knee": 0.31, "ankle": -0.02}
    assert "2026-12-17T12:00:00+00:00" in path.read_text()
    write_shutdown_pose(path, {"knee": 0.5, "ankle": 0.0})  # replaced, no temporary left
    assert read_shutdown_pose(path) == {"knee": 0.5, "ankle": 0.0}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exoskeleton.last_pose.yaml"]


def test_non_finite_pose_is_not_written(tmp_path):
    path = tmp_path / "pose.yaml"
    with pytest.raises(ValueError):
        write_shutdown_pose(path, {"knee": math.nan})
    assert not path.exists()


@pytest.mark.parametrize("text", ["joints: [1, 2]\n", "joints:\n  knee: fast\n", "{{{\n", "",
                                  "joints:\n  knee: .nan\n"])
def test_corrupt_pose_file_raises_naming_it(tmp_path, text):
    path = tmp_path / "pose.yaml"
    path.write_text(text)
    with pytest.raises(PoseFileError, match=r"pose\.yaml"):
        read_shutdown_pose(path)


def test_homing_problems_over_joints():
    from exo_ros.canbus.homing import homing_problems

    stored = {"knee": 0.0, "ankle": 0.0}
    measured = {"knee": DEG(36.0), "ankle": DEG(3.0), "hip": DEG(60.0)}
    problems = homing_problems(stored, measured, {"knee": 10.0, "ankle": 6.0})
    assert [(p.joint, p.revolutions) for p in problems] == [("knee", 1)]
    assert homing_problems(stored, {"knee": math.nan}, {"knee": 10.0}) == []


def test_forget_joint_after_a_re_home(tmp_path):
    from exo_ros.canbus.homing import forget_joint

    path = tmp_path / "pose.yaml"
    assert not forget_joint(path, "knee")  # no file
    write_shutdown_pose(path, {"knee": 0.1, "ankle": 0.2})
    assert forget_joint(path, "knee")
    assert read_shutdown_pose(path) == {"ankle": 0.2}
    assert not forget_joint(path, "knee")
    assert forget_joint(path, "ankle")
    assert not path.exists()
