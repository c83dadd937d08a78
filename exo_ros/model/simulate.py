"""Time integration of the leg model: fixed-step RK4 (`rk4`, also the real-time plant's
integrator) and a scipy `solve_ivp` reference. State is the model frame's (θ1, θ2, θ̇1, θ̇2).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from exo_ros.model.dynamics import LegDynamics, LegModel

State = tuple[float, float, float, float]
#: Torque input: constant (τ1, τ2) or a function of (t, state).
TorqueInput = tuple[float, float] | Callable[[float, State], tuple[float, float]]

#: The paper's initial condition: both links horizontal/in line, at rest.
HORIZONTAL_REST: State = (0.0, 0.0, 0.0, 0.0)


Pair = tuple[float, float]
#: q̈ = accel(q, q̇) for two coordinates (inputs held over the step are bound inside).
Accel = Callable[[Pair, Pair], Pair]


def rk4(accel: Accel, q: Pair, qd: Pair, dt: float) -> tuple[Pair, Pair]:
    """One classical Runge–Kutta step of q̈ = accel(q, q̇): the new (q, q̇).

    The one RK4 of the project (the model's simulation, the simulated plant, the tests' leg).
    ``accel`` is called exactly four times, in the order of the stages k1..k4, so a caller can
    record what it evaluated per stage and weight it 1, 2, 2, 1 (the plant's mean motor torque).
    """
    q1, q2 = q
    w1, w2 = qd
    h = 0.5 * dt
    a1, a2 = accel(q, qd)
    v21 = w1 + h * a1
    v22 = w2 + h * a2
    b1, b2 = accel((q1 + h * w1, q2 + h * w2), (v21, v22))
    v31 = w1 + h * b1
    v32 = w2 + h * b2
    c1, c2 = accel((q1 + h * v21, q2 + h * v22), (v31, v32))
    v41 = w1 + dt * c1
    v42 = w2 + dt * c2
    d1, d2 = accel((q1 + dt * v31, q2 + dt * v32), (v41, v42))
    s = dt / 6.0
    return ((q1 + s * (w1 + 2.0 * v21 + 2.0 * v31 + v41),
             q2 + s * (w2 + 2.0 * v22 + 2.0 * v32 + v42)),
            (w1 + s * (a1 + 2.0 * b1 + 2.0 * c1 + d1),
             w2 + s * (a2 + 2.0 * b2 + 2.0 * c2 + d2)))


class ForwardDynamics(Protocol):
    """What `rk4_step` integrates: joint accelerations from the state and the torques
    (`LegDynamics`, and the paper report's coefficient model).
    """

    def forward(self, q1: float, q2: float, qd1: float, qd2: float, tau1: float, tau2: float
                ) -> tuple[float, float]:
        """q̈ (rad/s²) in the model frame."""
        ...


def rk4_step(leg: ForwardDynamics, state: State, tau: tuple[float, float], dt: float) -> State:
    """One `rk4` step of the model with the torque held over the step (zero-order hold)."""
    t1, t2 = tau
    f = leg.forward
    (q1, q2), (w1, w2) = rk4(lambda q, w: f(q[0], q[1], w[0], w[1], t1, t2),
                             (state[0], state[1]), (state[2], state[3]), dt)
    return (q1, q2, w1, w2)


@dataclass(frozen=True)
class Trajectory:
    """Sampled response: t (s), q (N×2, rad), qd (N×2, rad/s), tau (N×2, N·m), model frame."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray


def _torque_fn(torque: TorqueInput) -> Callable[[float, State], tuple[float, float]]:
    if callable(torque):
        return torque
    const = (float(torque[0]), float(torque[1]))
    return lambda _t, _x: const


def simulate_rk4(
    model: LegModel,
    duration: float,
    dt: float = 1e-3,
    initial: State = HORIZONTAL_REST,
    torque: TorqueInput = (0.0, 0.0),
    record_every: int = 1,
) -> Trajectory:
    """Fixed-step RK4 from `initial` for `duration` seconds; torque sampled once per step."""
    if not (dt > 0.0 and duration > 0.0):
        raise ValueError("dt and duration must be positive")
    leg = LegDynamics(model)
    u = _torque_fn(torque)
    steps = int(round(duration / dt))
    n_rec = steps // record_every + 1
    out = np.empty((n_rec, 7))
    q1, q2, w1, w2 = initial
    state: State = (float(q1), float(q2), float(w1), float(w2))
    k = 0
    for i in range(steps + 1):
        t = i * dt
        tau = u(t, state)
        if i % record_every == 0:
            out[k] = (t, state[0], state[1], state[2], state[3], tau[0], tau[1])
            k += 1
        if i < steps:
            state = rk4_step(leg, state, tau, dt)
    out = out[:k]
    return Trajectory(out[:, 0], out[:, 1:3], out[:, 3:5], out[:, 5:7])


def simulate_reference(
    model: LegModel,
    duration: float,
    initial: State = HORIZONTAL_REST,
    torque: TorqueInput = (0.0, 0.0),
    sample_dt: float = 1e-2,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> Trajectory:
    """Adaptive scipy `solve_ivp` (DOP853) reference for checking the fixed-step integrator."""
    from scipy.integrate import solve_ivp

    leg = LegDynamics(model)
    u = _torque_fn(torque)

    def rhs(t: float, x: np.ndarray) -> list[float]:
        state = (float(x[0]), float(x[1]), float(x[2]), float(x[3]))
        tau = u(t, state)
        a1, a2 = leg.forward(state[0], state[1], state[2], state[3], tau[0], tau[1])
        return [state[2], state[3], a1, a2]

    t_eval = np.arange(0.0, duration + 0.5 * sample_dt, sample_dt)
    sol = solve_ivp(
        rhs, (0.0, float(t_eval[-1])), list(initial), method="DOP853", t_eval=t_eval,
        rtol=rtol, atol=atol,
    )
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    taus = np.array([u(t, tuple(sol.y[:, i])) for i, t in enumerate(sol.t)])
    return Trajectory(sol.t, sol.y[0:2].T, sol.y[2:4].T, taus)


def simulate_linear(
    A: np.ndarray,
    B: np.ndarray,
    duration: float,
    x0: np.ndarray,
    u: tuple[float, float] = (0.0, 0.0),
    sample_dt: float = 1e-2,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact response of ẋ = Ax + Bu to a constant input (matrix exponential): (t, x[N×4])."""
    from scipy.linalg import expm

    n = A.shape[0]
    aug = np.zeros((n + 2, n + 2))
    aug[:n, :n] = A
    aug[:n, n:] = B
    phi = expm(aug * sample_dt)
    ad, bd = phi[:n, :n], phi[:n, n:]
    steps = int(round(duration / sample_dt))
    xs = np.empty((steps + 1, n))
    x = np.asarray(x0, dtype=float)
    uu = np.asarray(u, dtype=float)
    for i in range(steps + 1):
        xs[i] = x
        x = ad @ x + bd @ uu
    return np.arange(steps + 1) * sample_dt, xs


def settling_time(t: np.ndarray, signal: np.ndarray, final: float, band: float) -> float:
    """Last time the signal is outside ±band of `final` (s); 0 if it never leaves the band."""
    outside = np.nonzero(np.abs(signal - final) > band)[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    # Still outside at the final sample: it has not settled within the record.
    return float(t[last + 1]) if last + 1 < len(t) else math.inf
