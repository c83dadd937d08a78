"""Dynamics of the two-link pendulum: the paper's Eq. (28) where it is right, the correct
values where it is not, and the physics (inverse, energy, equilibria) from first principles."""

import dataclasses
import math
import random

import pytest

from exo_ros.model import LegDynamics, LegModel


def test_eq28_printed_digits_reproduced(paper_leg):
    c = paper_leg.coefficients
    assert round(c.M11_cos, 4) == 0.2706
    assert round(c.M12_cos, 4) == 0.1353
    assert round(c.V2_sin_th1d2, 4) == 0.1353
    assert round(c.G1_cos_th1, 4) == 19.0664
    assert round(c.G1_cos_th12, 4) == 2.8373
    assert round(c.G2_cos_th12, 4) == 2.8373
    assert (c.b1, c.b2) == (0.3, 0.3)


def test_eq28_errata_corrected(paper_leg):
    """Where the paper is wrong, the Lagrangian's value (notes, errata 20 and 21)."""
    c = paper_leg.coefficients
    assert c.M11_const == pytest.approx(0.80826, abs=1e-5)  # paper: 0.8133
    assert c.M12_const == pytest.approx(0.056552, abs=1e-6)  # paper: 0.0616
    assert pytest.approx(0.056552, abs=1e-6) == c.M22  # paper: 0.0616
    assert c.V1_sin_th1d_th2d == pytest.approx(-0.27065, abs=1e-5)  # paper: -0.1231
    assert c.V1_sin_th2d2 == pytest.approx(-0.13532, abs=1e-5)  # paper: +0.1353


def random_states(n, seed=1):
    rng = random.Random(seed)
    for _ in range(n):
        yield (
            rng.uniform(-math.pi, math.pi),
            rng.uniform(-math.pi, math.pi),
            rng.uniform(-6, 6),
            rng.uniform(-6, 6),
            rng.uniform(-20, 20),
            rng.uniform(-5, 5),
        )


def test_forward_uses_true_inverse(paper_leg):
    leg = LegDynamics(paper_leg)
    for q1, q2, w1, w2, t1, t2 in random_states(200):
        a1, a2 = leg.forward(q1, q2, w1, w2, t1, t2)
        (m11, m12), (m21, m22) = leg.mass_matrix(q2)
        v = leg.coriolis_friction(q2, w1, w2)
        g = leg.gravity(q1, q2)
        assert m11 * a1 + m12 * a2 == pytest.approx(t1 - v[0] - g[0], abs=1e-9)
        assert m21 * a1 + m22 * a2 == pytest.approx(t2 - v[1] - g[1], abs=1e-9)


def test_inverse_is_inverse_of_forward(paper_leg):
    leg = LegDynamics(paper_leg)
    for q1, q2, w1, w2, t1, t2 in random_states(200, seed=2):
        a = leg.forward(q1, q2, w1, w2, t1, t2)
        assert leg.inverse(q1, q2, w1, w2, *a) == pytest.approx((t1, t2), abs=1e-9)


def test_mass_matrix_symmetric_positive_definite(paper_leg):
    leg = LegDynamics(paper_leg)
    for k in range(73):
        (m11, m12), (m21, m22) = leg.mass_matrix(k * 2 * math.pi / 72)
        assert m12 == m21
        assert m11 > 0 and m11 * m22 - m12 * m12 > 0


def test_gravity_is_gradient_of_potential(paper_leg):
    leg = LegDynamics(paper_leg)
    eps = 1e-6
    for q1, q2, *_ in random_states(50, seed=3):
        g = leg.gravity(q1, q2)
        d1 = (leg.potential_energy(q1 + eps, q2) - leg.potential_energy(q1 - eps, q2)) / (2 * eps)
        d2 = (leg.potential_energy(q1, q2 + eps) - leg.potential_energy(q1, q2 - eps)) / (2 * eps)
        assert g == pytest.approx((d1, d2), abs=1e-6)


def test_energy_rate_equals_power_minus_friction(paper_leg):
    """dE/dt = τ·q̇ − b q̇²: the Coriolis terms do no work (the paper's V would inject energy)."""
    leg = LegDynamics(paper_leg)
    dt = 1e-7
    for q1, q2, w1, w2, t1, t2 in random_states(30, seed=4):
        a1, a2 = leg.forward(q1, q2, w1, w2, t1, t2)
        e0 = leg.energy(q1, q2, w1, w2)
        e1 = leg.energy(q1 + w1 * dt, q2 + w2 * dt, w1 + a1 * dt, w2 + a2 * dt)
        power = t1 * w1 + t2 * w2 - paper_leg.friction1 * w1**2 - paper_leg.friction2 * w2**2
        assert (e1 - e0) / dt == pytest.approx(power, rel=1e-4, abs=1e-4)


def test_hanging_is_rest(paper_leg):
    leg = LegDynamics(paper_leg)
    assert leg.gravity(-math.pi / 2, 0.0) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert leg.forward(-math.pi / 2, 0.0, 0, 0, 0, 0) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_equilibrium_balances_gravity(paper_leg):
    leg = LegDynamics(paper_leg)
    for tau in [(0.0, 0.0), (6.0, 0.0), (18.0, 0.0), (0.0, 1.2), (0.0, 2.5), (10.0, 2.0)]:
        q = leg.equilibrium(*tau)
        assert leg.gravity(*q) == pytest.approx(tau, abs=1e-9)


def test_no_equilibrium_beyond_gravity(paper_leg):
    leg = LegDynamics(paper_leg)
    limit = paper_leg.coefficients.G2_cos_th12  # g m2 L2 / 2 = 2.8373 N·m
    with pytest.raises(ValueError, match="no static equilibrium"):
        leg.equilibrium(0.0, limit * 1.01)


def test_com_offset_generalises_midpoint(paper_leg):
    """With lc = L/2 the general formulas reduce to the paper's; moving the COM changes G."""
    shifted = dataclasses.replace(paper_leg, lc1=0.4 * paper_leg.length1)
    assert shifted.coefficients.G1_cos_th1 < paper_leg.coefficients.G1_cos_th1
    assert paper_leg.coefficients.M11_cos == pytest.approx(
        paper_leg.mass2 * paper_leg.length1 * paper_leg.length2
    )


def test_scaled_model(paper_leg):
    heavy = paper_leg.scaled(1.2)
    assert heavy.coefficients.G1_cos_th1 == pytest.approx(1.2 * paper_leg.coefficients.G1_cos_th1)
    with pytest.raises(ValueError):
        paper_leg.scaled(0.0)


def test_invalid_model_rejected(paper_leg):
    with pytest.raises(ValueError, match="mass2"):
        dataclasses.replace(paper_leg, mass2=-1.0)
    with pytest.raises(ValueError, match="friction1"):
        LegModel(0.4, 0.3, 4, 2, 0.2, 0.15, 0.07, 0.01, friction1=math.nan)
