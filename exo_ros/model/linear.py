"""Linearisation, controllability, observability and modal analysis of the leg model.

State x = [θ1, θ̇1, θ2, θ̇2] (the paper's order and frame), input u = [τ1, τ2], output
y = [θ1, θ2]. `linearize` is the exact Jacobian of q̈ = M⁻¹(τ − V − G); `linearize_paper_style`
reproduces the paper's Eq. (25)/(33), which differentiates each equation of motion with the
other joint's acceleration held fixed, i.e. replaces M⁻¹ by diag(1/M11, 1/M22).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exo_ros.model.dynamics import LegDynamics, LegModel

#: The paper's operating point (Eq. (24) with its frame fixed): leg hanging, foot in line.
HANGING = (-0.5 * math.pi, 0.0)

OUTPUT_MATRIX = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class LinearModel:
    """ẋ = A x̃ + B ũ, ỹ = C x̃ about an operating point (x0, u0)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x0: tuple[float, float, float, float]
    u0: tuple[float, float]
    style: str


def _operating_point(
    leg: LegDynamics, q: tuple[float, float], qd: tuple[float, float], u: tuple[float, float] | None
) -> tuple[float, float]:
    if u is None:
        # Hold the pose: the torque that makes q̈ = 0 at this state.
        return leg.inverse(q[0], q[1], qd[0], qd[1], 0.0, 0.0)
    return u


def linearize(
    model: LegModel,
    q: tuple[float, float] = HANGING,
    qd: tuple[float, float] = (0.0, 0.0),
    u: tuple[float, float] | None = None,
) -> LinearModel:
    """Exact analytic A, B of q̈ = M⁻¹(τ − V − G) at (q, q̇, u).

    With u = None the input is the torque that holds the state (an equilibrium when q̇ = 0).
    ∂q̈/∂x = M⁻¹(∂r/∂x − ∂M/∂x q̈) with r = τ − V − G; M depends on θ2 only.
    """
    leg = LegDynamics(model)
    c = model.coefficients
    q1, q2 = q
    w1, w2 = qd
    tau = _operating_point(leg, q, qd, u)
    qdd = np.array(leg.forward(q1, q2, w1, w2, tau[0], tau[1]))
    h = c.M12_cos
    a, b = c.G1_cos_th1, c.G2_cos_th12
    s2, c2 = math.sin(q2), math.cos(q2)
    s12 = math.sin(q1 + q2)
    m = np.array(leg.mass_matrix(q2))
    minv = np.linalg.inv(m)
    # ∂r/∂(θ1, θ̇1, θ2, θ̇2), r = τ − V − G.
    dr = np.array(
        [
            [
                a * math.sin(q1) + b * s12,
                -(-2.0 * h * s2 * w2 + c.b1),
                h * c2 * w2 * (2.0 * w1 + w2) + b * s12,
                2.0 * h * s2 * (w1 + w2),
            ],
            [b * s12, -2.0 * h * s2 * w1, -h * c2 * w1 * w1 + b * s12, -c.b2],
        ]
    )
    dm_dq2 = -s2 * np.array([[2.0 * h, h], [h, 0.0]])
    dr[:, 2] -= dm_dq2 @ qdd
    jac = minv @ dr
    A = np.zeros((4, 4))
    A[0, 1] = 1.0
    A[2, 3] = 1.0
    A[1, :] = jac[0]
    A[3, :] = jac[1]
    B = np.zeros((4, 2))
    B[1, :] = minv[0]
    B[3, :] = minv[1]
    return LinearModel(A, B, OUTPUT_MATRIX.copy(), (q1, w1, q2, w2), (tau[0], tau[1]), "exact")


def linearize_paper_style(
    model: LegModel, q: tuple[float, float] = HANGING, m11: float | None = None
) -> LinearModel:
    """The paper's decoupled approximation (Eq. (25)), at rest at pose q.

    Each equation of motion is differentiated with the other acceleration held fixed, so M⁻¹
    becomes diag(1/M11(q), 1/M22). `m11` overrides M11 (the paper's row 2 uses 1.08396, which
    contains an inertia inconsistent with its row 4; see docs/model.md).
    """
    leg = LegDynamics(model)
    c = model.coefficients
    q1, q2 = q
    (m11_q, _), (_, m22) = leg.mass_matrix(q2)
    m11 = m11_q if m11 is None else m11
    a, b = c.G1_cos_th1, c.G2_cos_th12
    s12 = math.sin(q1 + q2)
    dg1_dq1 = -a * math.sin(q1) - b * s12
    dg_foot = -b * s12
    A = np.zeros((4, 4))
    A[0, 1] = 1.0
    A[2, 3] = 1.0
    A[1] = [-dg1_dq1 / m11, -c.b1 / m11, -dg_foot / m11, 0.0]
    A[3] = [-dg_foot / m22, 0.0, -dg_foot / m22, -c.b2 / m22]
    B = np.zeros((4, 2))
    B[1, 0] = 1.0 / m11
    B[3, 1] = 1.0 / m22
    tau = leg.gravity(q1, q2)
    return LinearModel(A, B, OUTPUT_MATRIX.copy(), (q1, 0.0, q2, 0.0), tau, "paper")


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Co = [B, AB, A²B, …, A^(n−1)B] (the paper's Eq. (34) starts with A by mistake)."""
    n = A.shape[0]
    blocks = [B]
    for _ in range(n - 1):
        blocks.append(A @ blocks[-1])
    return np.hstack(blocks)


def observability_matrix(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """O = [C; CA; CA²; …; CA^(n−1)]."""
    n = A.shape[0]
    blocks = [C]
    for _ in range(n - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


def matrix_rank(matrix: np.ndarray) -> int:
    """Numerical rank with a tolerance scaled to the matrix (entries span several decades)."""
    return int(np.linalg.matrix_rank(matrix))


@dataclass(frozen=True)
class Mode:
    """One eigenvalue with its natural frequency (rad/s), damping ratio and period (s)."""

    eigenvalue: complex
    natural_frequency: float
    damping_ratio: float
    period: float


@dataclass(frozen=True)
class LinearAnalysis:
    """Ranks of the full and per-channel controllability/observability matrices, and modes."""

    controllability_rank: int
    observability_rank: int
    controllability_rank_per_input: tuple[int, int]
    observability_rank_per_output: tuple[int, int]
    controllability: np.ndarray
    observability: np.ndarray
    controllability_per_input: tuple[np.ndarray, np.ndarray]
    observability_per_output: tuple[np.ndarray, np.ndarray]
    modes: tuple[Mode, ...]


def modes(A: np.ndarray) -> tuple[Mode, ...]:
    """Eigenvalues sorted by natural frequency, with ωn = |λ|, ζ = −Re λ / |λ|, T = 2π/|Im λ|."""
    result = []
    for lam in sorted(np.linalg.eigvals(A), key=lambda z: (abs(z), z.imag)):
        wn = abs(lam)
        zeta = -lam.real / wn if wn > 0.0 else 1.0
        period = 2.0 * math.pi / float(abs(lam.imag)) if abs(lam.imag) > 1e-12 else math.inf
        result.append(Mode(complex(lam), float(wn), float(zeta), period))
    return tuple(result)


def analyze(lin: LinearModel) -> LinearAnalysis:
    """Controllability and observability, MIMO and per channel (u_i → y_i), plus modes."""
    co = controllability_matrix(lin.A, lin.B)
    ob = observability_matrix(lin.A, lin.C)
    co_per = (controllability_matrix(lin.A, lin.B[:, [0]]),
              controllability_matrix(lin.A, lin.B[:, [1]]))
    ob_per = (observability_matrix(lin.A, lin.C[[0], :]),
              observability_matrix(lin.A, lin.C[[1], :]))
    return LinearAnalysis(
        controllability_rank=matrix_rank(co),
        observability_rank=matrix_rank(ob),
        controllability_rank_per_input=(matrix_rank(co_per[0]), matrix_rank(co_per[1])),
        observability_rank_per_output=(matrix_rank(ob_per[0]), matrix_rank(ob_per[1])),
        controllability=co,
        observability=ob,
        controllability_per_input=co_per,
        observability_per_output=ob_per,
        modes=modes(lin.A),
    )
