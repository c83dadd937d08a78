"""exo_ros' closed-form leg dynamics vs two independent rigid-body engines.

Pinocchio (`pin`) and MuJoCo (`mujoco`) are test dependencies (requirements-dev.txt). The
module is marked `engines`: an engine missing skips its tests locally and fails them under CI
(test/required_layers.py). The models are built by
bench/bench_model.py so the benchmark measures exactly what is verified here.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from exo_ros.model import LegDynamics, LegModel

BENCH = Path(__file__).resolve().parent.parent / "bench" / "bench_model.py"
pytestmark = pytest.mark.engines

TOL = 1e-9  # |Δ| / max(1, |reference|∞): relative for large values, absolute near zero


def _load_bench() -> ModuleType:
    name = "exo_ros_bench_model"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses resolve their module through sys.modules
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    return _load_bench()


@pytest.fixture(scope="module")
def leg(bench: ModuleType) -> LegModel:
    return bench.bench_model()


def _assert_agree(agreements: list) -> None:
    assert agreements
    bad = [a for a in agreements if not a.max_rel <= TOL]
    assert not bad, bad


def test_numpy_peer_matches_scalar_forward(bench: ModuleType, leg: LegModel) -> None:
    """The benchmark's numpy 2×2 peer computes the same q̈ (no engine needed)."""
    dyn = LegDynamics(leg)
    forward = bench._numpy_forward(dyn)
    for s in bench.random_states(200, seed=3):
        ours = np.array(dyn.forward(*(float(v) for v in s)))
        theirs = forward(s[0:2], s[2:4], s[4:6])
        assert np.max(np.abs(ours - theirs)) <= TOL * max(1.0, float(np.max(np.abs(ours))))


def test_pinocchio_agrees(bench: ModuleType, leg: LegModel) -> None:
    """G, M, bias and aba agree with Pinocchio at random states, full turns included."""
    pytest.importorskip("pinocchio")
    _assert_agree(bench.crosscheck_pinocchio(leg, n=300, seed=1))


def test_pinocchio_q_zero_is_horizontal(bench: ModuleType, leg: LegModel) -> None:
    """Convention: q = 0 puts both links along +x, so the ankle sits at (L1, 0, 0)."""
    pin = pytest.importorskip("pinocchio")
    pm, pd = bench.build_pinocchio(leg)
    pin.forwardKinematics(pm, pd, np.zeros(2))
    assert np.allclose(pd.oMi[2].translation, [leg.length1, 0.0, 0.0], atol=1e-15)
    pin.forwardKinematics(pm, pd, np.array([-np.pi / 2, 0.0]))  # hanging
    assert np.allclose(pd.oMi[2].translation, [0.0, -leg.length1, 0.0], atol=1e-15)


def test_mujoco_agrees(bench: ModuleType, leg: LegModel) -> None:
    """G, M, bias and mj_forward q̈ (damping = friction) agree with MuJoCo."""
    pytest.importorskip("mujoco")
    _assert_agree(bench.crosscheck_mujoco(leg, n=300, seed=2))


def test_mujoco_rk4_trajectory_agrees(bench: ModuleType, leg: LegModel) -> None:
    """10 s at 1 kHz: exo_ros RK4 and MuJoCo's RK4 (same dt) give the same trajectory."""
    pytest.importorskip("mujoco")
    sim = bench.crosscheck_simulation(leg, duration=10.0, dt=1e-3)
    assert sim["range_q_rad"] > 1.0  # the leg really swings: the comparison is not vacuous
    assert sim["max_abs_q_rad"] <= TOL
    assert sim["max_abs_qd_rad_s"] <= TOL


def test_mujoco_detects_a_wrong_model(bench: ModuleType, leg: LegModel) -> None:
    """The cross-check has teeth: a 1 % COM error in the engine's model is reported."""
    mujoco = pytest.importorskip("mujoco")
    wrong = dataclasses.replace(leg, lc2=1.01 * leg.lc2)
    mm, md = bench.build_mujoco(wrong)
    md.qpos[:] = [-0.3, 0.2]
    mujoco.mj_forward(mm, md)
    g = np.array(LegDynamics(leg).gravity(-0.3, 0.2))
    assert np.max(np.abs(md.qfrc_bias - g)) > 1e-3
