"""Linearisation: the exact Jacobian, the paper's decoupled Eq. (33), ranks and modes."""

import math
import random

import numpy as np
import pytest

from exo_ros.model import LegDynamics
from exo_ros.model.linear import (
    analyze,
    controllability_matrix,
    linearize,
    linearize_paper_style,
    observability_matrix,
)

#: The paper's printed Eq. (33), with A44 = −5.3049 (the printed −5.3099 is a typo: erratum 27).
PAPER_A = np.array(
    [
        [0, 1, 0, 0],
        [-20.2072, -0.2768, -2.6176, 0],
        [0, 0, 0, 1],
        [-50.1722, 0, -50.1722, -5.3049],
    ]
)
PAPER_B = np.array([[0, 0], [0.9225, 0], [0, 0], [0, 17.6830]])
PAPER_M11_AT_REST = 1.08396  # what the paper's row 2 implies (notes §1.3)


def numeric_jacobian(leg, x, u, eps=1e-6):
    def f(xx, uu):
        a1, a2 = leg.forward(xx[0], xx[2], xx[1], xx[3], uu[0], uu[1])
        return np.array([xx[1], a1, xx[3], a2])

    A = np.zeros((4, 4))
    B = np.zeros((4, 2))
    for i in range(4):
        d = np.zeros(4)
        d[i] = eps
        A[:, i] = (f(x + d, u) - f(x - d, u)) / (2 * eps)
    for i in range(2):
        d = np.zeros(2)
        d[i] = eps
        B[:, i] = (f(x, u + d) - f(x, u - d)) / (2 * eps)
    return A, B


def test_exact_linearisation_values(paper_leg):
    lin = linearize(paper_leg)
    assert lin.A[1, 2] == pytest.approx(15.867, abs=1e-3)  # paper (decoupled): −2.6176
    assert lin.A[3, 0] == pytest.approx(47.175, abs=1e-3)  # paper: −50.1722
    assert lin.B[1, 1] == pytest.approx(-7.9293, abs=1e-4)
    assert lin.B[3, 0] == pytest.approx(-7.9293, abs=1e-4)
    eig = sorted(np.linalg.eigvals(lin.A), key=lambda z: (abs(z), z.imag))
    assert eig[1] == pytest.approx(complex(-0.14600, 4.4549), abs=1e-4)
    assert eig[3] == pytest.approx(complex(-6.8925, 8.0634), abs=1e-4)


@pytest.mark.parametrize("seed", range(8))
def test_exact_jacobian_matches_finite_differences(paper_leg, seed):
    """Away from equilibrium too: nonzero velocity and arbitrary torque."""
    rng = random.Random(seed)
    q = (rng.uniform(-3, 3), rng.uniform(-3, 3))
    qd = (rng.uniform(-4, 4), rng.uniform(-4, 4))
    u = (rng.uniform(-15, 15), rng.uniform(-3, 3))
    lin = linearize(paper_leg, q, qd, u)
    A, B = numeric_jacobian(LegDynamics(paper_leg), np.array([q[0], qd[0], q[1], qd[1]]),
                            np.array(u))
    np.testing.assert_allclose(lin.A, A, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lin.B, B, rtol=1e-6, atol=1e-6)


def test_default_input_holds_the_pose(paper_leg):
    lin = linearize(paper_leg, (-0.3, 0.4))
    leg = LegDynamics(paper_leg)
    assert leg.forward(-0.3, 0.4, 0, 0, *lin.u0) == pytest.approx((0, 0), abs=1e-9)


def test_paper_style_reproduces_m22_entries(paper_leg):
    """Eq. (33) entries that involve M22 come out to the printed digits from Eq. (9)'s I2."""
    lin = linearize_paper_style(paper_leg)
    assert round(lin.A[3, 0], 4) == -50.1722
    assert round(lin.A[3, 2], 4) == -50.1722
    assert round(lin.B[3, 1], 3) == 17.683
    assert round(lin.A[3, 3], 4) == -5.3049  # the paper prints −5.3099: a typo


def test_paper_style_row2_needs_the_papers_inconsistent_m11(paper_leg):
    ours = linearize_paper_style(paper_leg)
    assert ours.A[1, 0] == pytest.approx(-20.3018, abs=1e-4)  # consistent inertias
    theirs = linearize_paper_style(paper_leg, m11=PAPER_M11_AT_REST)
    np.testing.assert_allclose(theirs.A, PAPER_A, atol=6e-5)
    np.testing.assert_allclose(theirs.B, PAPER_B, atol=6e-5)


def test_paper_style_is_the_decoupled_inverse(paper_leg):
    """Decoupled = diag(1/M11, 1/M22) in place of M⁻¹: the approximation, named as such."""
    exact = linearize(paper_leg)
    paper = linearize_paper_style(paper_leg)
    assert paper.B[1, 1] == 0.0 and exact.B[1, 1] != 0.0
    assert np.sign(paper.A[1, 2]) != np.sign(exact.A[1, 2])


def test_ranks_full(paper_leg):
    for lin in (linearize(paper_leg), linearize_paper_style(paper_leg)):
        an = analyze(lin)
        assert an.controllability_rank == 4
        assert an.observability_rank == 4
        assert an.controllability_rank_per_input == (4, 4)
        assert an.observability_rank_per_output == (4, 4)


def test_papers_channel_matrices_reproduced():
    """Co1, Co2, O1, O2 of Section 4 from the paper's own A, B (with A44 = −5.3049)."""
    C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    co = controllability_matrix(PAPER_A, PAPER_B)
    co1 = co[:, 0::2]
    co2 = co[:, 1::2]
    assert co1[1] == pytest.approx([0.9225, -0.2553, -18.5714, 10.2993], abs=2e-3)
    assert co1[3, 2:] == pytest.approx([-46.2861, 258.3534], rel=2e-4)
    assert co2[3] == pytest.approx([17.683, -93.8, -389.6, 6773.1], rel=2e-3)
    o2 = observability_matrix(PAPER_A, C[[1], :])
    assert o2[2] == pytest.approx([-50.1722, 0, -50.1722, -5.3049], abs=1e-4)
    # Erratum: the paper prints −266.1583 for O2(4,1); it is +266.1583.
    assert o2[3, 0] == pytest.approx(266.1583, abs=2e-3)
    assert o2[3, 2] == pytest.approx(266.1583, abs=2e-3)
    o1 = observability_matrix(PAPER_A, C[[0], :])
    assert o1[3] == pytest.approx([5.5926, -20.1306, 0.7244, -2.6176], abs=2e-3)


def test_modes(paper_leg):
    an = analyze(linearize(paper_leg))
    knee = an.modes[0]
    assert knee.damping_ratio == pytest.approx(0.0328, abs=1e-4)
    assert knee.period == pytest.approx(1.410, abs=1e-3)
    ankle = an.modes[-1]
    assert ankle.damping_ratio == pytest.approx(0.650, abs=1e-3)


def test_paper_knee_mode_decays_faster(paper_leg):
    """The paper's 'loses energy faster' is the decoupled approximation (erratum 29)."""
    exact = analyze(linearize(paper_leg)).modes[0]
    paper = analyze(linearize_paper_style(paper_leg, m11=PAPER_M11_AT_REST)).modes[0]
    ratio = (-paper.eigenvalue.real) / (-exact.eigenvalue.real)
    assert ratio == pytest.approx(2.5, abs=0.1)


def test_inverted_pose_is_unstable(paper_leg):
    lin = linearize(paper_leg, (math.pi / 2, 0.0))
    assert max(np.linalg.eigvals(lin.A).real) > 0
