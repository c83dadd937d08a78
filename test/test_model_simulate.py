"""Simulation: energy conservation, the free response and the torque sweeps."""

import dataclasses
import math

import numpy as np
import pytest

from exo_ros.model import LegDynamics
from exo_ros.model.simulate import (
    rk4,
    rk4_step,
    settling_time,
    simulate_linear,
    simulate_reference,
    simulate_rk4,
)


def test_energy_conserved_without_friction(paper_leg):
    """RK4 at 1 kHz for 60 s: drift below 1e-5 J."""
    lossless = dataclasses.replace(paper_leg, friction1=0.0, friction2=0.0)
    tr = simulate_rk4(lossless, 60.0, 1e-3, initial=(0.0, 0.0, 0.0, 0.0), record_every=10)
    leg = LegDynamics(lossless)
    pairs = zip(tr.q, tr.qd, strict=True)
    energy = np.array([leg.energy(q[0], q[1], w[0], w[1]) for q, w in pairs])
    assert np.ptp(energy) < 1e-5
    assert np.ptp(tr.q[:, 0]) > 1.0  # it really swung


def test_free_response_matches_reference_facts(paper_leg):
    tr = simulate_rk4(paper_leg, 60.0, 1e-3)
    th1 = np.degrees(tr.q[:, 0])
    at20 = th1[np.searchsorted(tr.t, 20.0)]
    assert at20 == pytest.approx(-87.41, abs=0.02)  # not settled at 20 s, unlike the paper's plot
    assert settling_time(tr.t, th1, -90.0, 1.0) == pytest.approx(29.4, abs=0.1)
    assert settling_time(tr.t, th1, -90.0, 0.1) == pytest.approx(44.9, abs=0.1)
    assert np.degrees(tr.q[-1]) == pytest.approx([-90.0, 0.0], abs=0.05)


def test_rk4_matches_adaptive_reference(paper_leg):
    fixed = simulate_rk4(paper_leg, 5.0, 1e-3, record_every=10)
    ref = simulate_reference(paper_leg, 5.0, sample_dt=1e-2)
    np.testing.assert_allclose(fixed.q, ref.q, atol=1e-8)


@pytest.mark.parametrize("tau1", [0.0, 6.0, 12.0, 18.0])
def test_knee_torque_sweep_settles_at_analytic_equilibrium(paper_leg, tau1):
    tr = simulate_rk4(paper_leg, 120.0, 2e-3, torque=(tau1, 0.0), record_every=500)
    eq = LegDynamics(paper_leg).equilibrium(tau1, 0.0)
    assert tr.q[-1] == pytest.approx(eq, abs=1e-4)


@pytest.mark.parametrize("tau2", [0.5, 1.2, 2.0, 2.5])
def test_ankle_torque_sweep_is_stable(paper_leg, tau2):
    """No instability past 1.2 N·m (the paper's claim); the limit is g m2 L2/2 = 2.84 N·m."""
    tr = simulate_rk4(paper_leg, 120.0, 2e-3, torque=(0.0, tau2), record_every=500)
    eq = LegDynamics(paper_leg).equilibrium(0.0, tau2)
    assert tr.q[-1] == pytest.approx(eq, abs=1e-4)


def test_time_varying_torque_is_sampled_each_step(paper_leg):
    calls = []

    def torque(t, state):
        calls.append(t)
        return (0.0, 0.0)

    simulate_rk4(paper_leg, 0.01, 1e-3, torque=torque)
    assert len(calls) == 11


def test_rk4_step_fourth_order(paper_leg):
    """Halving dt shrinks the one-step error by about 2⁵ (local error O(dt⁵))."""
    leg = LegDynamics(paper_leg)
    x0 = (0.2, 0.3, 1.0, -1.0)
    ref = simulate_reference(paper_leg, 0.02, initial=x0, sample_dt=0.02)
    exact = np.array([*ref.q[-1], *ref.qd[-1]])
    err = []
    for dt in (0.02, 0.01):
        x = x0
        for _ in range(int(round(0.02 / dt))):
            x = rk4_step(leg, x, (0.0, 0.0), dt)
        err.append(np.abs(np.array(x) - exact).max())
    assert 12 < err[0] / err[1] < 40


def _textbook_rk4(f, x, dt):
    """Classical RK4 on the first-order state x = (q1, q2, q̇1, q̇2), written out as in a
    textbook: k1 = F(x), k2 = F(x + dt/2 k1), k3 = F(x + dt/2 k2), k4 = F(x + dt k3)."""
    def F(x):
        a1, a2 = f((x[0], x[1]), (x[2], x[3]))
        return np.array([x[2], x[3], a1, a2])

    x = np.asarray(x, dtype=float)
    k1 = F(x)
    k2 = F(x + dt / 2 * k1)
    k3 = F(x + dt / 2 * k2)
    k4 = F(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), [x, x + dt / 2 * k1, x + dt / 2 * k2,
                                                      x + dt * k3]


def test_shared_rk4_is_the_classical_step(paper_leg):
    """`rk4` (used by the model, the simulated plant and the tests' leg) is the textbook step
    for one nonlinear state, and evaluates the stages in order k1..k4 (the plant weights its
    per-stage motor torques 1, 2, 2, 1 on that)."""
    leg = LegDynamics(paper_leg)
    stages = []

    def accel(q, qd):
        stages.append((*q, *qd))
        # Nonlinear, velocity- and position-dependent, with a held torque.
        return leg.forward(q[0], q[1], qd[0], qd[1], 4.0 - 2.0 * qd[0], math.sin(q[0]))

    x0 = (0.4, -0.7, 1.5, -2.5)
    dt = 0.01
    q, qd = rk4(accel, x0[:2], x0[2:], dt)
    expected, expected_stages = _textbook_rk4(accel, x0, dt)
    assert [*q, *qd] == pytest.approx(expected, rel=1e-14, abs=1e-14)
    assert len(stages) == 8  # four by rk4, four by the reference
    assert np.array(stages[:4]) == pytest.approx(np.array(expected_stages), rel=1e-14, abs=1e-14)
    assert rk4_step(leg, x0, (4.0, 0.0), dt) == pytest.approx(_textbook_rk4(
        lambda q, w: leg.forward(*q, *w, 4.0, 0.0), x0, dt)[0], rel=1e-14, abs=1e-14)


def test_linear_response_decays_to_zero(paper_leg):
    from exo_ros.model.linear import linearize

    lin = linearize(paper_leg)
    t, x = simulate_linear(lin.A, lin.B, 60.0, np.array([math.radians(5), 0, 0, 0]))
    assert abs(x[-1, 0]) < 1e-3 * math.radians(5)
    assert t[-1] == pytest.approx(60.0)


def test_settling_time_helper():
    t = np.linspace(0, 10, 101)
    s = np.exp(-t)
    assert settling_time(t, s, 0.0, 0.05) == pytest.approx(3.1, abs=0.11)
    assert settling_time(t, np.zeros_like(t), 0.0, 0.1) == 0.0
