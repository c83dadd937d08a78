"""Model report: reproduce Section 3 (and the Section 4 ranks) of the paper as PNGs + Markdown.

Why: the paper's figures cannot be checked by eye against our model unless we regenerate them
from the same inputs; this report does so, and says which printed numbers we match, which we do
not, and why (see shared/reference/paper-model-notes.md for the errata). Every number written to
the report is computed here from the model; the only hard-coded numbers are the paper's printed
values that we compare against.

Frame (the model's = the paper's nonlinear frame): θ1 = shank from the horizontal (hanging =
−90°), θ2 = foot relative to the shank (in line = 0°). Linear models work in deviations from the
hanging pose; their plots are shifted back to this frame so that all curves are comparable.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from exo_ros.model.anthropometry import compute_anthropometry
from exo_ros.model.dynamics import Coefficients, LegDynamics, LegModel
from exo_ros.model.feasibility import JointFeasibility, torque_feasibility
from exo_ros.model.joint_space import JointSpaceLeg
from exo_ros.model.linear import (
    OUTPUT_MATRIX,
    LinearAnalysis,
    LinearModel,
    Mode,
    analyze,
    controllability_matrix,
    linearize,
    linearize_paper_style,
    modes,
    observability_matrix,
)
from exo_ros.model.simulate import (
    HORIZONTAL_REST,
    State,
    Trajectory,
    rk4_step,
    settling_time,
    simulate_linear,
    simulate_rk4,
)

# --------------------------------------------------------------------------------------------
# The paper's printed values (the only hard-coded numbers in the report).

#: Eq. (28) as printed, for 90 kg / 1.90 m (V signs and values as printed, errors included).
PAPER_EQ28 = Coefficients(
    M11_const=0.8133,
    M11_cos=0.2706,
    M12_const=0.0616,
    M12_cos=0.1353,
    M22=0.0616,
    V1_sin_th1d_th2d=-0.1231,
    V1_sin_th2d2=+0.1353,
    V2_sin_th1d2=0.1353,
    b1=0.3,
    b2=0.3,
    G1_cos_th1=19.0664,
    G1_cos_th12=2.8373,
    G2_cos_th12=2.8373,
)
#: Eq. (33) as printed (A44 = −5.3099 is a typo for −5.3049, see PAPER_O2).
PAPER_EQ33_A = np.array(
    [
        [0.0, 1.0, 0.0, 0.0],
        [-20.2072, -0.2768, -2.6176, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [-50.1722, 0.0, -50.1722, -5.3099],
    ]
)
PAPER_EQ33_B = np.array([[0.0, 0.0], [0.9225, 0.0], [0.0, 0.0], [0.0, 17.6830]])
#: M11(0) that reproduces the printed row 2 of Eq. (33) (it contains the larger I2 of Eq. (28)).
PAPER_ROW2_M11 = 1.08396
#: Section 4 matrices as printed, with the number of decimals they are printed to.
PAPER_CO1 = (
    np.array(
        [
            [0, 0.9225, -0.2553, -18.5714],
            [0.9225, -0.2553, -18.5714, 10.2993],
            [0, 0, 0, -46.2861],
            [0, 0, -46.2861, 258.3534],
        ]
    ),
    4,
)
PAPER_CO2 = (
    np.array(
        [
            [0, 0, 0, -46.3],
            [0, 0, -46.3, 258.4],
            [0, 17.7, -93.8, -389.6],
            [17.7, -93.8, -389.6, 6773.1],
        ]
    ),
    1,
)
PAPER_O1 = (
    np.array(
        [
            [1, 0, 0, 0],
            [0, 1, 0, 0],
            [-20.2072, -0.2768, -2.6176, 0],
            [5.5926, -20.1306, 0.7244, -2.6176],
        ]
    ),
    4,
)
PAPER_O2 = (
    np.array(
        [
            [0, 0, 1, 0],
            [0, 0, 0, 1],
            [-50.1722, 0, -50.1722, -5.3049],
            [-266.1583, -50.1722, 266.1583, -22.0303],
        ]
    ),
    4,
)
#: Torque vectors of Eqs. (31) and (32) (the latter is empty in the paper; the text says 0–2.5;
#: 1.2 N·m is added because the paper claims instability beyond it).
TAU1_SWEEP = tuple(float(v) for v in range(0, 19, 2))
TAU2_SWEEP = (0.0, 0.25, 0.5, 0.75, 1.0, 1.2, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5)
#: The paper's linear-model initial condition: θ1(0) = θ2(0) = 90° (deviations from hanging).
PAPER_LINEAR_X0 = (math.radians(90.0), 0.0, math.radians(90.0), 0.0)
#: A small initial deflection where linear and nonlinear models should agree.
SMALL_X0 = (math.radians(10.0), 0.0, 0.0, 0.0)

#: Runs long enough for the sweeps to settle to the analytic equilibria (the knee mode decays
#: with σ ≈ 0.15 s⁻¹, so 20 s leaves several degrees of oscillation).
SETTLE_DURATION = 60.0
RECORD_EVERY = 10  # 10 ms samples for plots (integration stays at 1 kHz)
DPI = 110
DEG = 180.0 / math.pi


# --------------------------------------------------------------------------------------------
# Dynamics from a set of Eq. (28) coefficients (so the printed, erroneous ones can be simulated).


class CoefficientDynamics:
    """q̈ = M⁻¹(τ − V − G) with M, V, G built from `Coefficients` (true 2×2 inverse).

    Why: simulating the paper's printed Eq. (28) shows where its "unstable after 1.2 N·m" comes
    from. Duck-types `LegDynamics.forward` so `rk4_step` can integrate it.
    """

    __slots__ = ("c",)

    def __init__(self, coefficients: Coefficients) -> None:
        self.c = coefficients

    def forward(
        self, q1: float, q2: float, qd1: float, qd2: float, tau1: float, tau2: float
    ) -> tuple[float, float]:
        """Joint accelerations (rad/s²) in the model frame."""
        c = self.c
        s2, c2 = math.sin(q2), math.cos(q2)
        m11 = c.M11_const + c.M11_cos * c2
        m12 = c.M12_const + c.M12_cos * c2
        m22 = c.M22
        v1 = (c.V1_sin_th1d_th2d * qd1 * qd2 + c.V1_sin_th2d2 * qd2 * qd2) * s2 + c.b1 * qd1
        v2 = c.V2_sin_th1d2 * s2 * qd1 * qd1 + c.b2 * qd2
        c12 = math.cos(q1 + q2)
        r1 = tau1 - v1 - c.G1_cos_th1 * math.cos(q1) - c.G1_cos_th12 * c12
        r2 = tau2 - v2 - c.G2_cos_th12 * c12
        det = m11 * m22 - m12 * m12
        return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


def simulate_coefficients(
    coefficients: Coefficients,
    duration: float,
    torque: tuple[float, float],
    initial: State = HORIZONTAL_REST,
    dt: float = 1e-3,
    record_every: int = RECORD_EVERY,
    bound: float = 3.0 * math.pi,
) -> Trajectory:
    """RK4 of `CoefficientDynamics`, stopping early once an angle exceeds `bound` rad.

    A run past ±1.5 turns has run away (`_ran_away`); the rest of it would only be off-plot.
    """
    dyn = CoefficientDynamics(coefficients)
    steps = int(round(duration / dt))
    rows: list[tuple[float, ...]] = []
    state = tuple(float(v) for v in initial)
    for i in range(steps + 1):
        if i % record_every == 0:
            rows.append((i * dt, *state))
        if i == steps or not (abs(state[0]) < bound and abs(state[1]) < bound):
            break
        state = rk4_step(dyn, state, torque, dt)  # type: ignore[arg-type]
    out = np.array(rows)
    tau = np.tile(np.asarray(torque, dtype=float), (len(out), 1))
    return Trajectory(out[:, 0], out[:, 1:3], out[:, 3:5], tau)


# --------------------------------------------------------------------------------------------
# Measurements on trajectories.


@dataclass(frozen=True)
class SwingFacts:
    """Free-swing measurements of θ1 (times in s, angles in degrees, σ in 1/s)."""

    first_return: float
    first_period: float
    small_period: float
    decay_rate: float
    log_decrement: float
    at_time: float
    theta_at: tuple[float, float]
    amplitude_at: float
    settle_1deg: float
    settle_01deg: float
    final_time: float
    final: tuple[float, float]


def _maxima(t: np.ndarray, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times (interpolated on θ̇ = 0) and values of the local maxima of q."""
    idx = np.nonzero((qd[:-1] > 0.0) & (qd[1:] <= 0.0))[0]
    frac = qd[idx] / (qd[idx] - qd[idx + 1])
    times = t[idx] + frac * (t[idx + 1] - t[idx])
    values = np.maximum(q[idx], q[idx + 1])
    return times, values


def swing_facts(traj: Trajectory, at_time: float, q_eq: tuple[float, float]) -> SwingFacts:
    """Periods, decay and settling of the knee swing from a start at rest at a turning point.

    `first_return` runs from t = 0 (the start is a maximum of θ1) to the first return to a
    maximum; `first_period` is the first maximum-to-maximum interval after that.
    """
    t, q1, qd1 = traj.t, traj.q[:, 0], traj.qd[:, 0]
    times, values = _maxima(t, q1, qd1)
    amp = (values - q_eq[0]) * DEG
    first_return = float(times[0]) if times.size else math.nan
    first = float(times[1] - times[0]) if times.size >= 2 else math.nan
    small = amp < 2.0
    if np.count_nonzero(small) >= 2:
        small_period = float(np.mean(np.diff(times[small])))
    elif times.size >= 2:
        small_period = float(np.mean(np.diff(times[-3:])))
    else:
        small_period = math.nan
    fit = (amp < 30.0) & (amp > 1e-4)
    if np.count_nonzero(fit) >= 2:
        sigma = float(-np.polyfit(times[fit], np.log(amp[fit]), 1)[0])
    else:
        sigma = math.nan
    k = int(np.searchsorted(t, at_time))
    k = min(k, len(t) - 1)
    window = (t > at_time - small_period) & (t <= at_time) if math.isfinite(small_period) else (
        t <= at_time
    )
    amp_at = float(np.max(np.abs(q1[window] - q_eq[0]))) * DEG

    def settle(band_deg: float) -> float:
        band = math.radians(band_deg)
        return max(
            settling_time(t, traj.q[:, 0], q_eq[0], band),
            settling_time(t, traj.q[:, 1], q_eq[1], band),
        )

    return SwingFacts(
        first_return=first_return,
        first_period=first,
        small_period=small_period,
        decay_rate=sigma,
        log_decrement=sigma * small_period,
        at_time=float(t[k]),
        theta_at=(float(q1[k] * DEG), float(traj.q[k, 1] * DEG)),
        amplitude_at=amp_at,
        settle_1deg=settle(1.0),
        settle_01deg=settle(0.1),
        final_time=float(t[-1]),
        final=(float(q1[-1] * DEG), float(traj.q[-1, 1] * DEG)),
    )


@dataclass(frozen=True)
class SweepRun:
    """One constant-torque run from the horizontal start."""

    tau: tuple[float, float]
    traj: Trajectory  # the plotted part, integrated at 1 kHz
    equilibrium: tuple[float, float] | None  # analytic (rad); None if none exists
    ran_away: bool  # an angle went beyond ±360°
    final: tuple[float, float]  # (θ1, θ2) rad at final_time
    final_time: float

    @property
    def error_deg(self) -> tuple[float, float]:
        """Final state minus the analytic equilibrium (degrees)."""
        if self.equilibrium is None:
            return (math.nan, math.nan)
        end = self.final
        return (
            float((end[0] - self.equilibrium[0]) * DEG),
            float((end[1] - self.equilibrium[1]) * DEG),
        )


def _equilibrium(dyn: LegDynamics, tau: tuple[float, float]) -> tuple[float, float] | None:
    try:
        return dyn.equilibrium(*tau)
    except ValueError:
        return None


def _ran_away(traj: Trajectory) -> bool:
    return bool(np.max(np.abs(traj.q)) > 2.0 * math.pi)


def torque_sweep(
    model: LegModel,
    torques: Sequence[tuple[float, float]],
    duration: float,
    settle: float | None = None,
    tail_dt: float = 5e-3,
) -> list[SweepRun]:
    """Nonlinear runs from the horizontal start, one per constant torque pair.

    The plotted `duration` is integrated with the plant's RK4 at 1 kHz; the optional tail up to
    `settle` (only its final state is kept, to compare with the analytic equilibrium) uses a
    coarser `tail_dt`, still ≪ the fastest mode's time constant, to keep the report quick.
    """
    dyn = LegDynamics(model)
    runs = []
    for tau in torques:
        eq = _equilibrium(dyn, tau)
        if eq is None:
            # No equilibrium: the link spins. Same RK4 and equations, but stop once it has.
            traj = simulate_coefficients(model.coefficients, duration, tau)
        else:
            traj = simulate_rk4(model, duration, torque=tau, record_every=RECORD_EVERY)
        away = _ran_away(traj)
        final, final_time = (float(traj.q[-1, 0]), float(traj.q[-1, 1])), float(traj.t[-1])
        if settle is not None and settle > duration and not away:
            start = (final[0], final[1], float(traj.qd[-1, 0]), float(traj.qd[-1, 1]))
            steps = int(round((settle - duration) / tail_dt))
            tail = simulate_rk4(
                model, steps * tail_dt, dt=tail_dt, initial=start, torque=tau,
                record_every=max(steps // 50, 1),
            )
            away = _ran_away(tail)
            final = (float(tail.q[-1, 0]), float(tail.q[-1, 1]))
            final_time += float(tail.t[-1])
        runs.append(SweepRun(tau, traj, eq, away, final, final_time))
    return runs


def printed_sweep(
    model: LegModel, torques: Sequence[tuple[float, float]], duration: float
) -> list[SweepRun]:
    """The same runs with the paper's printed Eq. (28) coefficients (equilibria share G)."""
    dyn = LegDynamics(model)
    runs = []
    for tau in torques:
        traj = simulate_coefficients(PAPER_EQ28, duration, tau)
        final = (float(traj.q[-1, 0]), float(traj.q[-1, 1]))
        runs.append(
            SweepRun(tau, traj, _equilibrium(dyn, tau), _ran_away(traj), final, float(traj.t[-1]))
        )
    return runs


def linear_response(
    lin: LinearModel, duration: float, x0: Sequence[float], u: tuple[float, float] = (0.0, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """Linear response shifted to the model frame: (t, x[N×4]) with x = [θ1, θ̇1, θ2, θ̇2]."""
    t, x = simulate_linear(lin.A, lin.B, duration, np.asarray(x0, dtype=float), u)
    return t, x + np.asarray(lin.x0)


def linear_steady_state(lin: LinearModel, u: tuple[float, float]) -> tuple[float, float]:
    """Steady (θ1, θ2) of the linear model under constant u, in the model frame (rad)."""
    x = -np.linalg.solve(lin.A, lin.B @ np.asarray(u, dtype=float))
    return float(x[0] + lin.x0[0]), float(x[2] + lin.x0[2])


# --------------------------------------------------------------------------------------------
# Formatting helpers.


def _fmt(value: float, digits: int = 4) -> str:
    if value is None or not math.isfinite(value):
        return "—" if value is None or math.isnan(value) else ("∞" if value > 0 else "−∞")
    return f"{value:.{digits}f}"


def _matches(ours: float, printed: float, decimals: int) -> bool:
    """True when `ours` agrees with a printed value to ±1 in its last printed digit.

    A relative 1e-5 is also allowed: entries such as A²B are computed from inputs that are
    themselves rounded (M11 = 1.08396), which moves the last printed digit of large entries.
    """
    tol = max(10.0 ** (-decimals), 1e-5 * abs(printed))
    return abs(ours - printed) <= tol * (1.0 + 1e-9)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _matrix_block(name: str, matrix: np.ndarray, digits: int = 4) -> list[str]:
    width = max(len(f"{v:.{digits}f}") for v in matrix.ravel()) + 1
    lines = [f"{name} ="]
    for row in matrix:
        lines.append("  [" + " ".join(f"{v:>{width}.{digits}f}" for v in row) + " ]")
    return lines


def _figure(lines: list[str], name: str, caption: str) -> None:
    lines += ["", f"![{caption}]({name})", "", f"*{caption}*", ""]


# --------------------------------------------------------------------------------------------
# Plots. Every helper saves one PNG and closes its figure.


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _colors(n: int) -> list[Any]:
    import matplotlib.pyplot as plt

    cmap = plt.get_cmap("viridis")
    return [cmap(0.9 * i / max(n - 1, 1)) for i in range(n)]


def _plot_free_position(path: Path, traj: Trajectory, duration: float, title: str) -> None:
    import matplotlib.pyplot as plt

    keep = traj.t <= duration + 1e-9
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    names = ("θ1 (shank)", "θ2 (foot)")
    for j, (ax, name, eq) in enumerate(zip(axes, names, (-90.0, 0.0), strict=True)):
        ax.plot(traj.t[keep], traj.q[keep, j] * DEG, label=f"{name}, nonlinear RK4")
        ax.axhline(eq, ls="--", color="k", lw=0.8, label=f"equilibrium {eq:.0f}°")
        ax.set_ylabel(f"{name} [deg]")
        ax.grid(True, alpha=0.4)
        ax.legend(loc="upper right")
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    _save(fig, path)


def _plot_free_speed(path: Path, traj: Trajectory, duration: float, title: str) -> None:
    import matplotlib.pyplot as plt

    keep = traj.t <= duration + 1e-9
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for j, (ax, name) in enumerate(zip(axes, ("θ̇1 (shank)", "θ̇2 (foot)"), strict=True)):
        ax.plot(traj.t[keep], traj.qd[keep, j] * DEG, color=f"C{j}", label=f"{name}, nonlinear")
        ax.set_ylabel(f"{name} [deg/s]")
        ax.grid(True, alpha=0.4)
        ax.legend(loc="upper right")
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    _save(fig, path)


def _plot_phase(
    path: Path,
    curves: Sequence[tuple[str, np.ndarray, np.ndarray, dict[str, Any]]],
    title: str,
    equilibrium: tuple[float, float] = (-90.0, 0.0),
) -> None:
    """curves: (label, q[N×2] rad, qd[N×2] rad/s, plot kwargs)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    for j, ax in enumerate(axes):
        for label, q, qd, kw in curves:
            ax.plot(q[:, j] * DEG, qd[:, j] * DEG, label=label, **kw)
            ax.plot(q[0, j] * DEG, qd[0, j] * DEG, "o", color=kw.get("color", "k"), ms=5)
        ax.plot(equilibrium[j], 0.0, "kx", ms=9, mew=2, label="equilibrium")
        ax.set_xlabel(f"θ{j + 1} [deg]")
        ax.set_ylabel(f"θ̇{j + 1} [deg/s]")
        ax.set_title(f"link {j + 1} phase plane (o = start)")
        ax.grid(True, alpha=0.4)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    _save(fig, path)


def _bounded_ylim(runs: Sequence[SweepRun], joint: int, keep: np.ndarray) -> tuple[float, float]:
    bounded = [r.traj.q[keep[: len(r.traj.t)], joint] * DEG for r in runs if not r.ran_away]
    if not bounded:
        return (-360.0, 360.0)
    lo = min(float(np.min(b)) for b in bounded)
    hi = max(float(np.max(b)) for b in bounded)
    pad = 0.08 * (hi - lo + 1.0)
    return lo - pad, hi + pad


def _sweep_axes(
    ax: Any, runs: Sequence[SweepRun], joint: int, channel: int, duration: float, title: str
) -> None:
    """Plot one joint's angle for each run of a sweep, with analytic equilibria dashed."""
    colors = _colors(len(runs))
    longest = max(runs, key=lambda r: len(r.traj.t)).traj.t
    keep = longest <= duration + 1e-9
    for run, color in zip(runs, colors, strict=True):
        n = min(len(run.traj.t), int(np.count_nonzero(keep)))
        tau = run.tau[channel]
        if run.equilibrium is None:
            label = f"τ{channel + 1} = {tau:g} N·m (no equilibrium)"
        elif run.ran_away:
            label = f"τ{channel + 1} = {tau:g} N·m (runs away)"
        else:
            label = f"τ{channel + 1} = {tau:g} N·m"
        style = ":" if (run.ran_away or run.equilibrium is None) else "-"
        ax.plot(run.traj.t[:n], run.traj.q[:n, joint] * DEG, style, color=color, lw=1.1,
                label=label)
        if run.equilibrium is not None:
            ax.axhline(run.equilibrium[joint] * DEG, ls="--", color=color, lw=0.8)
    ax.set_ylim(*_bounded_ylim(runs, joint, keep))
    ax.set_xlim(0.0, duration)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"θ{joint + 1} [deg]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.4)
    ax.legend(loc="upper right", fontsize=6.5, ncol=2)


def _plot_linear_comparison(
    path: Path,
    cases: Sequence[tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]],
    index: int,
    unit: str,
    title: str,
) -> None:
    """Rows = initial conditions, columns = joints; index 0 = angles, 1 = rates (state order)."""
    import matplotlib.pyplot as plt

    styles = {
        "nonlinear": {"color": "k", "lw": 1.4},
        "linear, exact": {"color": "C0", "lw": 1.2, "ls": "--"},
        "linear, paper Eq. (33)": {"color": "C3", "lw": 1.2, "ls": "-."},
    }
    fig, axes = plt.subplots(len(cases), 2, figsize=(12, 3.2 * len(cases)), squeeze=False)
    for row, (case, series) in enumerate(cases):
        for j in range(2):
            ax = axes[row, j]
            for label, (t, x) in series.items():
                ax.plot(t, x[:, 2 * j + index] * DEG, label=label, **styles[label])
            dot = "" if index == 0 else "̇"
            ax.set_ylabel(f"θ{dot}{j + 1} [{unit}]")
            ax.set_title(f"{case}: link {j + 1}", fontsize=10)
            ax.grid(True, alpha=0.4)
            ax.legend(loc="upper right", fontsize=7)
        for ax in axes[row]:
            ax.set_xlabel("time [s]")
    fig.suptitle(title)
    _save(fig, path)


@dataclass(frozen=True)
class LinearSweep:
    """Linear responses of one sweep, in the same shape as SweepRun for plotting."""

    tau: tuple[float, float]
    traj: Trajectory
    equilibrium: tuple[float, float] | None
    ran_away: bool = False


def linear_sweep(
    lin: LinearModel,
    model: LegModel,
    torques: Sequence[tuple[float, float]],
    duration: float,
) -> list[LinearSweep]:
    """Linear responses from the horizontal start (x1 = 90°), with the nonlinear equilibria."""
    dyn = LegDynamics(model)
    x0 = (HORIZONTAL_REST[0] - lin.x0[0], 0.0, HORIZONTAL_REST[1] - lin.x0[2], 0.0)
    runs = []
    for tau in torques:
        u = (tau[0] - lin.u0[0], tau[1] - lin.u0[1])
        t, x = linear_response(lin, duration, x0, u)
        traj = Trajectory(t, x[:, [0, 2]], x[:, [1, 3]], np.tile(tau, (len(t), 1)))
        runs.append(LinearSweep(tau, traj, _equilibrium(dyn, tau)))
    return runs


def _plot_sweep_pair(
    path: Path,
    left: Sequence[SweepRun | LinearSweep],
    right: Sequence[SweepRun | LinearSweep],
    joint: int,
    channel: int,
    duration: float,
    titles: tuple[str, str],
    suptitle: str,
    note: str | None = None,
) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    _sweep_axes(axes[0], left, joint, channel, duration, titles[0])  # type: ignore[arg-type]
    _sweep_axes(axes[1], right, joint, channel, duration, titles[1])  # type: ignore[arg-type]
    if note:
        axes[0].text(
            0.02, 0.03, note, transform=axes[0].transAxes, fontsize=8, va="bottom",
            bbox={"boxstyle": "round", "fc": "lightyellow", "ec": "0.6"},
        )
    fig.suptitle(suptitle)
    _save(fig, path)


def _plot_subjects(
    path: Path,
    subjects: Sequence[tuple[str, Sequence[Any], Sequence[Any]]],
    duration: float,
    suptitle: str,
) -> None:
    """subjects: (label, τ1-sweep runs, τ2-sweep runs); rows = subjects, cols = link 1 / 2."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(subjects), 2, figsize=(13, 4.6 * len(subjects)), squeeze=False)
    for row, (label, sweep1, sweep2) in enumerate(subjects):
        _sweep_axes(axes[row, 0], sweep1, 0, 0, duration, f"{label}: link 1, τ1 sweep (τ2 = 0)")
        _sweep_axes(axes[row, 1], sweep2, 1, 1, duration, f"{label}: link 2, τ2 sweep (τ1 = 0)")
    fig.suptitle(suptitle)
    _save(fig, path)


def _plot_feasibility(
    path: Path,
    results: Sequence[tuple[str, JointFeasibility, JointFeasibility]],
    title: str,
) -> None:
    """Required holding torque vs angle; the first entry's infeasible ranges are shaded."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    for j, (ax, name) in enumerate(zip(axes, ("knee flexion", "ankle dorsiflexion"), strict=True)):
        for k, (label, *joints) in enumerate(results):
            res = joints[j]
            ax.plot(
                np.degrees(res.angles), res.required, lw=2.0 if k == 0 else 1.1,
                ls="-" if k == 0 else "--", color=f"C{k}", label=f"required, {label}",
            )
        main = results[0][1 + j]
        ax.axhline(
            main.torque_limit, color="r", lw=1.5, label=f"motor limit {main.torque_limit:g} N·m"
        )
        for lo, hi in main.infeasible_ranges:
            ax.axvspan(math.degrees(lo), math.degrees(hi), color="r", alpha=0.18,
                       label=f"infeasible, {results[0][0]}")
        ax.annotate(
            f"peak {main.peak_torque:.1f} N·m at {math.degrees(main.peak_angle):.0f}°",
            (math.degrees(main.peak_angle), main.peak_torque), textcoords="offset points",
            xytext=(15, -25), arrowprops={"arrowstyle": "->"}, fontsize=9,
        )
        ax.set_xlabel(f"{name} [deg]")
        ax.set_ylabel(f"{name.split()[0]} holding torque [N·m]")
        ax.set_title(f"{name.split()[0]}: worst case over the other joint's range", fontsize=10)
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.4)
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    _save(fig, path)


# --------------------------------------------------------------------------------------------
# Report sections.

_PARAM_ROWS: tuple[tuple[str, str, str, float], ...] = (
    ("ponderal index c = H/W^(1/3)", "ponderal_index", "m/kg^(1/3)", 1.0),
    ("body density ρ (Eq. 4 ×1000)", "density", "kg/m³", 1.0),
    ("shank length L1 = 0.246 H", "shank_length", "m", 1.0),
    ("foot length L2 = 0.152 H", "foot_length", "m", 1.0),
    ("shank segment mass", "shank_segment_mass", "kg", 1.0),
    ("foot segment mass", "foot_segment_mass", "kg", 1.0),
    ("link 1 mass m1 (+ exo)", "shank_mass", "kg", 1.0),
    ("link 2 mass m2 (+ exo)", "foot_mass", "kg", 1.0),
    ("link 1 CoM from knee", "shank_com", "m", 1.0),
    ("link 2 CoM from ankle", "foot_com", "m", 1.0),
    ("I_CM1 (Eq. 8)", "shank_inertia", "kg·m²", 1.0),
    ("I_CM2 (Eq. 9)", "foot_inertia", "kg·m²", 1.0),
)


def _parameters_section(subjects: Sequence[tuple[float, float]]) -> list[str]:
    anth = [compute_anthropometry(m, h) for m, h in subjects]
    header = ["quantity", "unit"] + [f"{m:g} kg, {h:.2f} m" for m, h in subjects]
    rows = []
    for label, attr, unit, scale in _PARAM_ROWS:
        digits = 1 if attr == "density" else 6
        rows.append([label, unit] + [_fmt(getattr(a, attr) * scale, digits) for a in anth])
    rows.append(
        ["shank radii (small, large)", "m"]
        + [f"{a.shank_radii[0]:.5f}, {a.shank_radii[1]:.5f}" for a in anth]
    )
    rows.append(
        ["foot radii (Table 1, from H)", "m"]
        + [f"{a.foot_radii[0]:.5f}, {a.foot_radii[1]:.5f}" for a in anth]
    )
    models = [LegModel.from_anthropometrics(m, h) for m, h in subjects]
    rows.append(
        ["knee gravity limit a = g(m1·lc1 + m2·L1)", "N·m"]
        + [_fmt(mod.coefficients.G1_cos_th1, 4) for mod in models]
    )
    rows.append(
        ["ankle gravity limit b = g·m2·lc2", "N·m"]
        + [_fmt(mod.coefficients.G2_cos_th12, 4) for mod in models]
    )
    return [
        "## 1. Derived parameters (Table 1, Eqs. 3–9)",
        "",
        "Segment table \"paper\" (Dempster 0.0465 / 0.0145, CoM at mid-length); exoskeleton "
        "0.13 kg on the shank, 0.57 + 0.13 kg on the foot; b1 = b2 = 0.3 N·m·s/rad, g = 9.8 m/s².",
        "",
        *_table(header, rows),
        "",
    ]


def _eq28_section(model: LegModel) -> tuple[list[str], dict[str, bool]]:
    c = model.coefficients
    p = PAPER_EQ28
    lump = model.mass2 * model.lc2**2
    implied_i2 = p.M22 - lump
    d_i2 = implied_i2 - model.inertia2
    implied_i1 = p.M11_const - p.M22 - model.mass1 * model.lc1**2 - model.mass2 * model.length1**2
    inertia_reason = (
        f"the printed constants imply I_CM2 = {implied_i2:.6f} kg·m² (0.0616 − m2·lc2²) vs Eq. (9)"
        f" {model.inertia2:.6f}: an unexplained extra ΔI2 = {d_i2:+.5f} kg·m² on link 2. It is "
        f"not in the paper's own Eq. (33) row 4 (B42 = 17.6830 → M22 = {1 / 17.6830:.6f}); "
        f"I_CM1 is consistent (implied {implied_i1:.5f}, ours {model.inertia1:.5f})"
    )
    reasons = {
        "M11_const": inertia_reason + f"; M11_const − M22: paper {p.M11_const - p.M22:.4f}, ours "
        f"{c.M11_const - c.M22:.4f}",
        "M12_const": inertia_reason,
        "M22": inertia_reason,
        "V1_sin_th1d_th2d": f"Lagrangian gives −m2·L1·L2 = {c.V1_sin_th1d_th2d:.4f} (= −M11_cos); "
        "the printed value is wrong",
        "V1_sin_th2d2": f"sign error (Eq. (21) V11 typo): −m2·L1·L2/2 = {c.V1_sin_th2d2:.4f}; the "
        "wrong V injects energy (see Section 4)",
    }
    names = {
        "M11_const": "M11 constant",
        "M11_cos": "M11 · cos θ2",
        "M12_const": "M12 constant",
        "M12_cos": "M12 · cos θ2",
        "M22": "M22",
        "V1_sin_th1d_th2d": "V1 · sin θ2 θ̇1θ̇2",
        "V1_sin_th2d2": "V1 · sin θ2 θ̇2²",
        "V2_sin_th1d2": "V2 · sin θ2 θ̇1²",
        "b1": "b1",
        "b2": "b2",
        "G1_cos_th1": "G1 · cos θ1",
        "G1_cos_th12": "G1 · cos(θ1+θ2)",
        "G2_cos_th12": "G2 · cos(θ1+θ2)",
    }
    rows = []
    matched: dict[str, bool] = {}
    for f in fields(Coefficients):
        ours, printed = getattr(c, f.name), getattr(p, f.name)
        decimals = 1 if f.name in ("b1", "b2") else 4
        ok = _matches(ours, printed, decimals)
        matched[f.name] = ok
        if ok:
            reason = "rounds to the printed value"
        else:
            reason = reasons.get(f.name, "unexpected difference: not explained by the errata")
        rel = (ours - printed) / abs(printed) * 100.0 if printed else math.nan
        rows.append([
            names[f.name], f"{printed:+.4f}", f"{ours:+.4f}", f"{ours:.6f}", f"{rel:+.2f} %",
            "match" if ok else "**differs**", reason,
        ])
    lines = [
        "## 2. Eq. (28) coefficients: ours vs printed (90 kg, 1.90 m)",
        "",
        *_table(
            ["coefficient", "paper", "ours (4 dp)", "ours (6 dp)", "Δ", "match", "why"], rows
        ),
        "",
        f"{sum(matched.values())} of {len(matched)} coefficients match the printed digits.",
        "",
    ]
    return lines, matched


_EQ33_ENTRIES: tuple[tuple[str, str, int, int], ...] = (
    ("A21", "A", 1, 0),
    ("A22", "A", 1, 1),
    ("A23", "A", 1, 2),
    ("A41", "A", 3, 0),
    ("A43", "A", 3, 2),
    ("A44", "A", 3, 3),
    ("B21", "B", 1, 0),
    ("B42", "B", 3, 1),
)


def _knee_mode(a: np.ndarray) -> Mode:
    """The slowest oscillatory mode (the knee pendulum), upper-half-plane eigenvalue."""
    return next(m for m in modes(a) if m.eigenvalue.imag > 0.0)


def _mode_rows(label: str, lin_a: np.ndarray) -> list[list[str]]:
    rows = []
    pairs = [m for m in modes(lin_a) if m.eigenvalue.imag >= 0.0]
    for name, mode in zip(("knee", "ankle"), pairs, strict=True):
        lam = mode.eigenvalue
        rows.append([
            label, name, f"{lam.real:.4f} ± {abs(lam.imag):.4f}j", f"{mode.natural_frequency:.4f}",
            f"{mode.damping_ratio:.4f}", _fmt(mode.period, 4), f"{-lam.real:.4f}",
        ])
    return rows


def _compare_printed(ours: np.ndarray, printed: tuple[np.ndarray, int]) -> list[str]:
    """Entries of a printed matrix that ours does not reproduce to the printed decimals."""
    values, decimals = printed
    bad = []
    for (i, j), p in np.ndenumerate(values):
        if not _matches(float(ours[i, j]), float(p), decimals):
            bad.append(
                f"({i + 1},{j + 1}): printed {p:.{decimals}f}, ours {ours[i, j]:.{decimals}f}"
            )
    return bad


def _linear_section(
    model: LegModel, exact: LinearModel, paper: LinearModel, paper_own: LinearModel
) -> list[str]:
    c = model.coefficients
    printed_lin = LinearModel(
        PAPER_EQ33_A, PAPER_EQ33_B, OUTPUT_MATRIX.copy(), exact.x0, (0.0, 0.0), "printed"
    )
    o2_a44 = float(PAPER_O2[0][2, 3])
    flipped = [
        name for name, mat, i, j in _EQ33_ENTRIES
        if np.sign(getattr(exact, mat)[i, j]) != np.sign(getattr(paper, mat)[i, j])
    ]
    same_statics = bool(np.allclose(
        np.linalg.solve(exact.A, exact.B), np.linalg.solve(paper.A, paper.B), rtol=1e-6,
        atol=1e-9,
    ))
    rows = []
    for name, mat, i, j in _EQ33_ENTRIES:
        printed = float((PAPER_EQ33_A if mat == "A" else PAPER_EQ33_B)[i, j])
        ours = float(getattr(paper, mat)[i, j])
        own = float(getattr(paper_own, mat)[i, j])
        ex = float(getattr(exact, mat)[i, j])
        ok = _matches(ours, printed, 4)
        if ok and i == 1:
            why = (f"reproduced only with M11(0) = {PAPER_ROW2_M11} (larger I2); our M11(0) = "
                   f"{c.M11_const + c.M11_cos:.5f} gives {own:.4f}")
        elif ok:
            why = "reproduced with our M22 = I_CM2(Eq. 9) + m2·lc2²"
        elif name == "A44" and _matches(ours, o2_a44, 4):
            why = (f"printed typo: −b2/M22 = {ours:.4f}, the value the paper's own O2 uses "
                   f"({o2_a44})")
        else:
            why = "unexpected difference"
        rows.append([
            name, f"{printed:+.4f}", f"{ours:+.4f}", "match" if ok else "**differs**",
            f"{own:+.4f}", f"{ex:+.4f}", why,
        ])
    lines = [
        "## 3. Linearisation at the hanging pose (Eq. 33) and Section 4",
        "",
        "The paper's Eq. (25)/(33) differentiates each equation of motion with the other joint's "
        "acceleration held fixed, i.e. it replaces M⁻¹ by diag(1/M11, 1/M22) (\"decoupled\"). "
        "`linearize_paper_style(m11=1.08396)` reproduces the printed matrix; `linearize` is the "
        "exact Jacobian of q̈ = M⁻¹(τ − V − G).",
        "",
        *_table(
            ["entry", "paper", f"paper-style, M11 = {PAPER_ROW2_M11}", "match",
             "paper-style, our M11(0)", "exact", "why"],
            rows,
        ),
        "",
        f"Exact entries with the opposite sign: {', '.join(flipped) or 'none'}; B gains "
        f"off-diagonal terms (B22 = {exact.B[1, 1]:.4f}, B41 = {exact.B[3, 0]:.4f}) because the "
        "decoupled form drops the off-diagonal of M⁻¹. Static gains −A⁻¹B are "
        f"{'identical' if same_statics else 'different'} in both, so steady states "
        f"{'agree' if same_statics else 'differ'}; the dynamics do not.",
        "",
        "```",
        *_matrix_block("A_exact", exact.A),
        *_matrix_block("B_exact", exact.B),
        "",
        *_matrix_block(f"A_paper_style (M11 = {PAPER_ROW2_M11})", paper.A),
        *_matrix_block("B_paper_style", paper.B),
        "```",
        "",
        "### Modes",
        "",
        *_table(
            ["model", "mode", "eigenvalues", "ωn [rad/s]", "ζ", "period [s]", "σ [1/s]"],
            _mode_rows("exact", exact.A)
            + _mode_rows("paper-style (ours)", paper.A)
            + _mode_rows("paper Eq. (33) printed", PAPER_EQ33_A),
        ),
        "",
    ]
    analyses: list[tuple[str, LinearAnalysis]] = [
        ("exact", analyze(exact)),
        ("paper-style (ours)", analyze(paper)),
        ("paper Eq. (33) printed", analyze(printed_lin)),
    ]
    rank_rows = [
        [name, str(an.controllability_rank), str(an.observability_rank),
         str(an.controllability_rank_per_input[0]), str(an.controllability_rank_per_input[1]),
         str(an.observability_rank_per_output[0]), str(an.observability_rank_per_output[1])]
        for name, an in analyses
    ]
    full = all(
        r == 4
        for _, an in analyses
        for r in (an.controllability_rank, an.observability_rank,
                  *an.controllability_rank_per_input, *an.observability_rank_per_output)
    )
    lines += [
        "### Controllability and observability ranks (n = 4)",
        "",
        *_table(["model", "Co (4×8)", "O (8×4)", "Co1", "Co2", "O1", "O2"], rank_rows),
        "",
        "All ranks are full: the paper's conclusion (controllable and observable, also per "
        "channel) holds for the exact model too." if full else
        "**Not all ranks are full** — the paper's conclusion does not hold for every model.",
        "",
    ]
    an_paper = analyses[1][1]
    checks = (
        ("Co1", an_paper.controllability_per_input[0], PAPER_CO1),
        ("Co2", an_paper.controllability_per_input[1], PAPER_CO2),
        ("O1", an_paper.observability_per_output[0], PAPER_O1),
        ("O2", an_paper.observability_per_output[1], PAPER_O2),
    )
    check_rows = []
    for name, ours, printed in checks:
        bad = _compare_printed(ours, printed)
        check_rows.append([
            name, f"{printed[1]} dp", f"{16 - len(bad)}/16",
            "; ".join(bad) if bad else "all entries reproduced",
        ])
    o2_typo = observability_matrix(PAPER_EQ33_A, OUTPUT_MATRIX[[1], :])
    o2_ours = an_paper.observability_per_output[1]
    co2_typo = controllability_matrix(PAPER_EQ33_A, PAPER_EQ33_B[:, [1]])
    lines += [
        "Printed Section 4 matrices vs ours (paper-style A, B with M11 = "
        f"{PAPER_ROW2_M11}, A44 = {paper.A[3, 3]:.4f}):",
        "",
        *_table(["matrix", "printed to", "entries reproduced", "mismatches"], check_rows),
        "",
        f"A44 typo: the printed O2 entries (3,4) = {PAPER_O2[0][2, 3]:.4f} and (4,4) = "
        f"{PAPER_O2[0][3, 3]:.4f} follow from A44 = {paper.A[3, 3]:.4f} (ours: "
        f"{o2_ours[2, 3]:.4f}, {o2_ours[3, 3]:.4f}); the printed A44 = {PAPER_EQ33_A[3, 3]:.4f} "
        f"would give {o2_typo[2, 3]:.4f}, {o2_typo[3, 3]:.4f} (and Co2(4,4) = "
        f"{co2_typo[3, 3]:.1f} instead of {PAPER_CO2[0][3, 3]:.1f}). The printed O2(4,1) has "
        "the wrong sign. Co (Eq. 34) must start with B, not A.",
        "",
    ]
    return lines


def _sweep_rows(
    ours: Sequence[SweepRun], printed: Sequence[SweepRun], channel: int
) -> list[list[str]]:
    rows = []
    for run, prun in zip(ours, printed, strict=True):
        eq = run.equilibrium
        if eq is None:
            eq_s = "none"
            err_s = "—"
        else:
            eq_s = f"{eq[0] * DEG:.3f}, {eq[1] * DEG:.3f}"
            e1, e2 = run.error_deg
            err_s = f"{max(abs(e1), abs(e2)):.2e}"
        end = np.asarray(run.final) * DEG
        pend = np.asarray(prun.final) * DEG
        p_s = "runs away" if prun.ran_away else f"{pend[0]:.2f}, {pend[1]:.2f}"
        rows.append([
            f"{run.tau[channel]:g}", eq_s, "runs away" if run.ran_away else
            f"{end[0]:.3f}, {end[1]:.3f}", err_s, p_s,
        ])
    return rows


def _first_runaway(runs: Sequence[SweepRun], channel: int) -> str:
    away = [r.tau[channel] for r in runs if r.ran_away]
    return f"{min(away):g} N·m" if away else "none"


def _nonlinear_section(
    model: LegModel,
    ours: SwingFacts,
    printed: SwingFacts,
    exact: LinearModel,
    sweeps: tuple[list[SweepRun], list[SweepRun]],
    printed_sweeps: tuple[list[SweepRun], list[SweepRun]],
    settle: float,
) -> list[str]:
    c = model.coefficients
    knee = _knee_mode(exact.A)
    at = ours.at_time
    settles = max(abs(ours.final[0] + 90.0), abs(ours.final[1])) < 0.1
    same_period = abs(ours.small_period - knee.period) < 0.005 * knee.period
    rows = [
        ["start → first return to a maximum", f"{ours.first_return:.3f} s",
         f"{printed.first_return:.3f} s", "—"],
        ["first maximum-to-maximum period", f"{ours.first_period:.3f} s",
         f"{printed.first_period:.3f} s", "—"],
        ["small-amplitude period", f"{ours.small_period:.3f} s", f"{printed.small_period:.3f} s",
         f"{knee.period:.3f} s"],
        ["envelope decay rate σ", f"{ours.decay_rate:.4f} 1/s", f"{printed.decay_rate:.4f} 1/s",
         f"{-knee.eigenvalue.real:.4f} 1/s"],
        ["log decrement σ·T", f"{ours.log_decrement:.3f}", f"{printed.log_decrement:.3f}",
         f"{-knee.eigenvalue.real * knee.period:.3f}"],
        [f"θ1, θ2 at t = {at:g} s", f"{ours.theta_at[0]:.2f}°, {ours.theta_at[1]:.2f}°",
         f"{printed.theta_at[0]:.2f}°, {printed.theta_at[1]:.2f}°", "—"],
        [f"θ1 oscillation left at t = {at:g} s (±)", f"{ours.amplitude_at:.2f}°",
         f"{printed.amplitude_at:.2f}°", "—"],
        ["within 1° of (−90°, 0°) after", f"{ours.settle_1deg:.2f} s",
         f"{printed.settle_1deg:.2f} s", "—"],
        ["within 0.1° of (−90°, 0°) after", f"{ours.settle_01deg:.2f} s",
         f"{printed.settle_01deg:.2f} s", "—"],
        [f"state at t = {ours.final_time:g} s", f"{ours.final[0]:.4f}°, {ours.final[1]:.4f}°",
         f"{printed.final[0]:.4f}°, {printed.final[1]:.4f}°", "—"],
    ]
    tau1_runs, tau2_runs = sweeps
    errors = [max(abs(e) for e in r.error_deg) for r in tau1_runs + tau2_runs
              if r.equilibrium is not None and not r.ran_away]
    converged = sum(1 for r in tau1_runs + tau2_runs if r.equilibrium is not None
                    and not r.ran_away)
    limit = c.G2_cos_th12
    tau2_ok = sum(1 for r in tau2_runs if r.equilibrium is not None and not r.ran_away
                  and max(abs(e) for e in r.error_deg) < 1.0)
    tau2_verdict = (
        "No instability at τ2 = 1.2 N·m." if tau2_ok == len(tau2_runs)
        else "Some τ2 runs do not settle."
    )
    printed_t = max(r.traj.t[-1] for r in printed_sweeps[0])
    sweep_cols = ["analytic", "simulated", "largest error [deg]",
                  f"printed Eq. (28), t = {printed_t:g} s"]
    lines = [
        "## 4. Nonlinear model (Figs. 5–9)",
        "",
        f"RK4 at 1 kHz with the true M⁻¹ (not the element-wise inverse of Eq. (30)), from the "
        f"horizontal start at rest, run for {settle:g} s. The middle column runs the *printed* "
        "Eq. (28) coefficients (wrong V, larger I2) through the same integrator; the last column "
        "is the exact linear model's knee mode.",
        "",
        *_table(["quantity", "ours (corrected)", "printed Eq. (28)", "exact linear"], rows),
        "",
        f"The paper's Fig. 5 shows the leg settling at (−90°, 0°). Ours "
        f"{'does' if settles else 'does not'} (state at {ours.final_time:g} s above), but "
        f"after {at:g} s θ1 still swings ±{ours.amplitude_at:.1f}°: it is within 1° only after "
        f"{ours.settle_1deg:.1f} s. The small-amplitude period "
        f"{'equals' if same_period else 'differs from'} the exact linear knee mode's "
        f"({ours.small_period:.3f} vs {knee.period:.3f} s).",
        "",
        "### Torque sweeps (Eqs. 31–32) vs the analytic equilibria",
        "",
        "Equilibria from G(q) = τ: a·cos θ1 = τ1 − τ2, b·cos(θ1+θ2) = τ2 with "
        f"a = {c.G1_cos_th1:.4f} N·m and b = {limit:.4f} N·m (stable branch). Final states at "
        f"t = {settle:g} s (RK4 at 1 kHz for the plotted {sweeps[0][0].traj.t[-1]:g} s, 5 ms "
        "steps after); angles in degrees (θ1, θ2).",
        "",
        *_table(["τ1 [N·m] (τ2 = 0)", *sweep_cols], _sweep_rows(tau1_runs, printed_sweeps[0], 0)),
        "",
        *_table(["τ2 [N·m] (τ1 = 0)", *sweep_cols], _sweep_rows(tau2_runs, printed_sweeps[1], 1)),
        "",
        f"{converged} of {len(tau1_runs) + len(tau2_runs)} runs converge to the analytic "
        f"equilibrium (largest error {max(errors) if errors else math.nan:.2e}° at "
        f"{settle:g} s, i.e. the remaining decay of the knee mode).",
        "",
        f"**{tau2_verdict}** The paper says the model is \"completely unstable "
        f"after 1.2 N·m\". With the correct equations {tau2_ok} of {len(tau2_runs)} τ2 runs up "
        f"to {max(TAU2_SWEEP):g} N·m settle; an equilibrium exists as long as τ2 ≤ g·m2·lc2 = "
        f"{limit:.4f} N·m "
        f"(g·m2·L2/2). First runaway with the printed Eq. (28) coefficients: "
        f"τ2 = {_first_runaway(printed_sweeps[1], 1)} (τ1 sweep: "
        f"{_first_runaway(printed_sweeps[0], 0)}). So the paper's instability most likely "
        "comes from its wrong V coefficients, which inject energy.",
        "",
    ]
    return lines


def _linear_vs_nonlinear_section(
    cases: Sequence[tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]],
    model: LegModel,
    exact: LinearModel,
    paper: LinearModel,
) -> list[str]:
    rows = []
    for case, series in cases:
        _, xn = series["nonlinear"]
        for label in ("linear, exact", "linear, paper Eq. (33)"):
            _, xl = series[label]
            n = min(len(xn), len(xl))
            d1 = np.max(np.abs(xl[:n, 0] - xn[:n, 0])) * DEG
            d2 = np.max(np.abs(xl[:n, 2] - xn[:n, 2])) * DEG
            rows.append([case, label, f"{d1:.2f}", f"{d2:.2f}"])
    ss_rows = []
    dyn = LegDynamics(model)
    for tau in [(t, 0.0) for t in TAU1_SWEEP[1::2]] + [(0.0, t) for t in (1.0, 2.0, 2.5)]:
        eq = _equilibrium(dyn, tau)
        ss_e = linear_steady_state(exact, tau)
        ss_p = linear_steady_state(paper, tau)
        eq_s = "none" if eq is None else f"{eq[0] * DEG:.2f}, {eq[1] * DEG:.2f}"
        ss_rows.append([
            f"{tau[0]:g}, {tau[1]:g}", eq_s, f"{ss_e[0] * DEG:.2f}, {ss_e[1] * DEG:.2f}",
            f"{ss_p[0] * DEG:.2f}, {ss_p[1] * DEG:.2f}",
        ])
    knee_e = _knee_mode(exact.A)
    knee_p = _knee_mode(paper.A)
    ratio = knee_p.eigenvalue.real / knee_e.eigenvalue.real
    return [
        "## 5. Linear vs nonlinear model (Figs. 14–18)",
        "",
        "The paper starts its linear model at θ1(0) = θ2(0) = 90° (deviations from hanging). "
        "θ1 + 90° is the horizontal shank of the nonlinear run, but θ2 is *relative* and is not "
        "shifted by the change of reference: θ2(0) = 90° is a foot at right angles to the shank, "
        "while the nonlinear Fig. 5 starts with θ2 = 0. So Figs. 14 and 5 do not start from the "
        "same state; the consistent linear initial condition is (90°, 0°), shown here too. "
        "Maximum deviation from the nonlinear model over the run (degrees):",
        "",
        *_table(["initial condition", "linear model", "largest Δθ1", "largest Δθ2"], rows),
        "",
        f"The paper-style knee mode decays {ratio:.1f}× faster than the exact one "
        f"(σ = {-knee_p.eigenvalue.real:.3f} vs {-knee_e.eigenvalue.real:.3f} 1/s): that is the "
        "paper's remark that the linear model \"loses energy faster\" — an artefact of the "
        "decoupled approximation, not of linearisation.",
        "",
        "Steady states under constant torque (θ1, θ2 in degrees): the linear models are "
        "identical statically, and drift from the nonlinear equilibria as torques grow "
        "(they linearise cos θ about hanging):",
        "",
        *_table(["τ1, τ2 [N·m]", "nonlinear (analytic)", "linear exact", "linear paper-style"],
                ss_rows),
        "",
    ]


def _subjects_section(
    subjects: Sequence[tuple[float, float]],
    models: Sequence[LegModel],
    sweeps: Sequence[tuple[list[SweepRun], list[SweepRun]]],
    duration: float,
) -> list[str]:
    rows = []
    for (m, h), model, (s1, s2) in zip(subjects, models, sweeps, strict=True):
        c = model.coefficients
        none1 = [f"{r.tau[0]:g}" for r in s1 if r.equilibrium is None]
        none2 = [f"{r.tau[1]:g}" for r in s2 if r.equilibrium is None]
        away = sum(r.ran_away for r in s1 + s2)
        knee = _knee_mode(linearize(model).A)
        free = swing_facts(s1[0].traj, duration, LegDynamics(model).equilibrium(0.0, 0.0))
        rows.append([
            f"{m:g} kg, {h:.2f} m", f"{c.G1_cos_th1:.3f}", f"{c.G2_cos_th12:.3f}",
            ", ".join(none1) or "none", ", ".join(none2) or "none", str(away),
            f"{free.first_period:.3f}", f"{knee.period:.3f}", f"{-knee.eigenvalue.real:.3f}",
        ])
    return [
        "## 6. Other subjects (Figs. 10–13 nonlinear, 19–22 linear)",
        "",
        "Same torque vectors as for the 90 kg subject. For lighter subjects the gravity torques a "
        "and b are smaller than the largest test torques, so some runs have no equilibrium and "
        "the link spins (dotted in the figures): this is likely the \"many more nonlinearities\" "
        "the paper reports. The linear models (Figs. 19–22) show a steady state for every "
        "torque, including those with no physical equilibrium.",
        "",
        *_table(
            ["subject", "a [N·m]", "b [N·m]", "τ1 without equilibrium", "τ2 without equilibrium",
             "runs that spin", "first swing period [s]", "linear knee period [s]",
             "linear knee σ [1/s]"],
            rows,
        ),
        "",
    ]


def _fmt_ranges(res: JointFeasibility) -> str:
    if not res.infeasible_ranges:
        return "none"
    return ", ".join(
        f"{math.degrees(lo):.1f}°…{math.degrees(hi):.1f}°" for lo, hi in res.infeasible_ranges
    )


def _feasibility_section(
    results: Sequence[tuple[str, JointFeasibility, JointFeasibility]], motor_torque: float
) -> list[str]:
    rows = []
    for label, knee, ankle in results:
        for res in (knee, ankle):
            rows.append([
                label, res.joint, f"{res.peak_torque:.2f}", f"{math.degrees(res.peak_angle):.1f}",
                f"{res.torque_limit:g}", "yes" if res.feasible else "**no**", _fmt_ranges(res),
            ])
    label, knee, _ = results[0]
    verdict = (
        f"With {motor_torque:g} N·m motors the {label} subject's knee **cannot be held** over "
        f"knee flexion {_fmt_ranges(knee)} (peak {knee.peak_torque:.1f} N·m at "
        f"{math.degrees(knee.peak_angle):.0f}°, near the straight knee where the shank is "
        "horizontal); it can be held only with more flexion."
        if not knee.feasible
        else f"With {motor_torque:g} N·m motors the {label} subject's knee can be held everywhere."
    )
    return [
        "## 7. Torque feasibility (seated, thigh horizontal)",
        "",
        "Static holding torque = gravity torque, worst case over the other joint's range "
        "(knee 0…120° flexion, ankle −40…+20° dorsiflexion), against the motor limit.",
        "",
        *_table(["subject", "joint", "peak [N·m]", "at [deg]", "limit [N·m]", "feasible",
                 "infeasible range"], rows),
        "",
        verdict,
        "",
    ]


def _plot_sweep_single(
    path: Path, runs: Sequence[SweepRun], joint: int, channel: int, duration: float, title: str
) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9.5, 5.2))
    _sweep_axes(ax, runs, joint, channel, duration, title)
    _save(fig, path)


def _nonlinear_x(traj: Trajectory) -> np.ndarray:
    """Trajectory as the linear models' state order [θ1, θ̇1, θ2, θ̇2]."""
    return np.column_stack([traj.q[:, 0], traj.qd[:, 0], traj.q[:, 1], traj.qd[:, 1]])


def _thin(traj: Trajectory, every: int) -> Trajectory:
    return Trajectory(traj.t[::every], traj.q[::every], traj.qd[::every], traj.tau[::every])


def write_report(
    out_dir: Path,
    mass_kg: float = 90.0,
    height_m: float = 1.90,
    *,
    subjects: Sequence[tuple[float, float]] = ((65.0, 1.70), (50.0, 1.50)),
    motor_torque: float = 15.0,
    duration: float = 20.0,
) -> Path:
    """Reproduce the paper's Section 3 (and Section 4 ranks) for one subject; return report.md.

    `duration` is the plotted time span (the paper's 20 s); runs that measure settling and
    equilibria last at least SETTLE_DURATION so the slow knee mode has decayed.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: F401  (imported after the backend is chosen)

    start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = LegModel.from_anthropometrics(mass_kg, height_m)
    dyn = LegDynamics(model)
    c = model.coefficients
    settle = max(duration, SETTLE_DURATION)
    hanging = dyn.equilibrium(0.0, 0.0)
    is_paper_subject = math.isclose(mass_kg, 90.0) and math.isclose(height_m, 1.90)
    subj_label = f"{mass_kg:g} kg, {height_m:.2f} m"

    # Nonlinear: free swing, sweeps, and the printed Eq. (28) for comparison.
    free = simulate_rk4(model, settle)
    free_printed = simulate_coefficients(PAPER_EQ28, settle, (0.0, 0.0), record_every=1)
    facts = swing_facts(free, duration, hanging)
    facts_printed = swing_facts(free_printed, duration, hanging)
    tau1 = [(t, 0.0) for t in TAU1_SWEEP]
    tau2 = [(0.0, t) for t in TAU2_SWEEP]
    sweeps = (
        torque_sweep(model, tau1, duration, settle),
        torque_sweep(model, tau2, duration, settle),
    )
    printed_sweeps = (printed_sweep(model, tau1, duration), printed_sweep(model, tau2, duration))

    # Linear models.
    exact = linearize(model)
    paper = linearize_paper_style(model, m11=PAPER_ROW2_M11 if is_paper_subject else None)
    paper_own = linearize_paper_style(model)
    ics = (
        ("small: θ1(0) = 10° from hanging", SMALL_X0),
        ("horizontal start (Fig. 5): x(0) = (90°, 0°)", (0.5 * math.pi, 0.0, 0.0, 0.0)),
        ("paper's IC: θ1(0) = θ2(0) = 90°", PAPER_LINEAR_X0),
    )
    cases: list[tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]] = []
    for label, x0 in ics:
        initial = (x0[0] + exact.x0[0], x0[2] + exact.x0[2], x0[1], x0[3])
        nl = simulate_rk4(model, duration, initial=initial, record_every=RECORD_EVERY)
        cases.append((label, {
            "nonlinear": (nl.t, _nonlinear_x(nl)),
            "linear, exact": linear_response(exact, duration, x0),
            "linear, paper Eq. (33)": linear_response(paper, duration, x0),
        }))

    # Other subjects.
    models = [LegModel.from_anthropometrics(m, h) for m, h in subjects]
    subj_sweeps = [
        (torque_sweep(mod, tau1, duration), torque_sweep(mod, tau2, duration)) for mod in models
    ]
    subj_names = [f"subject {i + 2} ({m:g} kg, {h:.2f} m)" for i, (m, h) in enumerate(subjects)]

    # Feasibility (seated: thigh horizontal, the JointFrame default).
    feas = []
    labelled = [(subj_label, model)]
    labelled += [
        (f"{m:g} kg, {h:.2f} m", mod) for (m, h), mod in zip(subjects, models, strict=True)
    ]
    for label, mod in labelled:
        knee, ankle = torque_feasibility(
            JointSpaceLeg(mod), (0.0, math.radians(120.0)),
            (math.radians(-40.0), math.radians(20.0)), (motor_torque, motor_torque), samples=241,
        )
        feas.append((label, knee, ankle))

    # Figures.
    free_plot = _thin(free, RECORD_EVERY)
    _plot_free_position(out / "fig05_position.png", free_plot, duration,
                        f"Fig. 5 — nonlinear position response from the horizontal start "
                        f"({subj_label})")
    _plot_free_speed(out / "fig06_speed.png", free_plot, duration,
                     f"Fig. 6 — nonlinear speed response ({subj_label})")
    keep = free_plot.t <= duration + 1e-9
    _plot_phase(
        out / "fig07_phase.png",
        [("nonlinear, horizontal start", free_plot.q[keep], free_plot.qd[keep],
          {"color": "C0", "lw": 1.0})],
        f"Fig. 7 — nonlinear phase planes, {duration:g} s ({subj_label})",
    )
    _plot_sweep_single(
        out / "fig08_tau1_sweep.png", sweeps[0], 0, 0, duration,
        f"Fig. 8 — link 1 position, τ1 = 0…{max(TAU1_SWEEP):g} N·m, τ2 = 0 (nonlinear); "
        "dashed = analytic equilibria",
    )
    note = (
        f"No instability at 1.2 N·m: every run settles.\nAn equilibrium exists while "
        f"τ2 ≤ g·m2·L2/2 = {c.G2_cos_th12:.2f} N·m."
    )
    _plot_sweep_pair(
        out / "fig09_tau2_sweep.png", sweeps[1], printed_sweeps[1], 1, 1, duration,
        ("corrected model (ours)", "paper's printed Eq. (28) coefficients (wrong V)"),
        f"Fig. 9 — link 2 position, τ2 = 0…{max(TAU2_SWEEP):g} N·m, τ1 = 0 (nonlinear); "
        "dashed = analytic equilibria",
        note,
    )
    _plot_linear_comparison(out / "fig14_linear_position.png", cases, 0, "deg",
                            "Fig. 14 — positions: nonlinear vs exact linear vs paper's "
                            "decoupled Eq. (33) (model frame)")
    _plot_linear_comparison(out / "fig15_linear_speed.png", cases, 1, "deg/s",
                            "Fig. 15 — speeds: nonlinear vs exact linear vs paper's Eq. (33)")
    _, paper_case = cases[2]
    _plot_phase(
        out / "fig16_linear_phase.png",
        [(label, x[:, [0, 2]], x[:, [1, 3]], {"color": col, "lw": 1.0, "ls": ls})
         for (label, (_, x)), col, ls in zip(paper_case.items(), ("k", "C0", "C3"),
                                             ("-", "--", "-."), strict=True)],
        "Fig. 16 — phase planes from the paper's IC θ1(0) = θ2(0) = 90° (model frame)",
    )
    lin_sw = {
        name: (linear_sweep(lin, model, tau1, duration), linear_sweep(lin, model, tau2, duration))
        for name, lin in (("exact", exact), ("paper", paper))
    }
    _plot_sweep_pair(
        out / "fig17_linear_tau1.png", lin_sw["exact"][0], lin_sw["paper"][0], 0, 0, duration,
        ("exact linear model", "paper's decoupled Eq. (33)"),
        "Fig. 17 — link 1 position, τ1 sweep (linear, from x1 = 90°); dashed = nonlinear "
        "equilibria",
    )
    _plot_sweep_pair(
        out / "fig18_linear_tau2.png", lin_sw["exact"][1], lin_sw["paper"][1], 1, 1, duration,
        ("exact linear model", "paper's decoupled Eq. (33)"),
        "Fig. 18 — link 2 position, τ2 sweep (linear, from x1 = 90°); dashed = nonlinear "
        "equilibria",
    )
    _plot_subjects(
        out / "fig10_13_subjects.png",
        [(name, s1, s2) for name, (s1, s2) in zip(subj_names, subj_sweeps, strict=True)],
        duration,
        "Figs. 10–13 — other subjects, nonlinear; dotted = no equilibrium (link spins)",
    )
    _plot_subjects(
        out / "fig19_22_subjects_linear.png",
        [(name, linear_sweep(linearize(mod), mod, tau1, duration),
          linear_sweep(linearize(mod), mod, tau2, duration))
         for name, mod in zip(subj_names, models, strict=True)],
        duration,
        "Figs. 19–22 — other subjects, exact linear model; dashed = nonlinear equilibria",
    )
    _plot_feasibility(
        out / "fig_feasibility.png", feas,
        f"Torque feasibility, seated (thigh horizontal), {motor_torque:g} N·m motors",
    )

    # Markdown.
    lines = [
        f"# Model report — {subj_label}",
        "",
        "Generated by `exo_ros.model.report.write_report`: reproduces Section 3 of the paper "
        "(and the Section 4 ranks) with our corrected model, and compares with the printed "
        "numbers. Frame: θ1 = shank from the horizontal (hanging = −90°), θ2 = foot relative to "
        "the shank (in line = 0°).",
        "",
    ]
    if not is_paper_subject:
        lines += ["> The paper's printed values are for 90 kg, 1.90 m; the comparisons below are "
                  "against them regardless.", ""]
    lines += _parameters_section([(mass_kg, height_m), *subjects])
    eq28_lines, _ = _eq28_section(model)
    lines += eq28_lines
    lines += _linear_section(model, exact, paper, paper_own)
    lines += _nonlinear_section(model, facts, facts_printed, exact, sweeps, printed_sweeps, settle)
    _figure(lines, "fig05_position.png",
            f"Fig. 5: θ1, θ2 from the horizontal start; θ1 still swings ±"
            f"{facts.amplitude_at:.1f}° at {duration:g} s.")
    _figure(lines, "fig06_speed.png", "Fig. 6: joint speeds of the same run.")
    _figure(lines, "fig07_phase.png",
            "Fig. 7: phase planes spiral into the single stable equilibrium (−90°, 0°).")
    _figure(lines, "fig08_tau1_sweep.png",
            "Fig. 8: τ1 sweep; every run oscillates about and decays to its analytic equilibrium.")
    _figure(lines, "fig09_tau2_sweep.png",
            f"Fig. 9: τ2 sweep; ours settles for all τ2 (limit {c.G2_cos_th12:.2f} N·m), the "
            f"printed Eq. (28) runs away from τ2 = {_first_runaway(printed_sweeps[1], 1)}.")
    lines += _linear_vs_nonlinear_section(cases, model, exact, paper)
    _figure(lines, "fig14_linear_position.png",
            "Fig. 14: positions for three initial conditions (rows), three models.")
    _figure(lines, "fig15_linear_speed.png", "Fig. 15: speeds for the same runs.")
    _figure(lines, "fig16_linear_phase.png",
            "Fig. 16: phase planes from the paper's linear initial condition.")
    _figure(lines, "fig17_linear_tau1.png",
            "Fig. 17: linear τ1 sweeps; steady states drift from the nonlinear equilibria.")
    _figure(lines, "fig18_linear_tau2.png", "Fig. 18: linear τ2 sweeps.")
    lines += _subjects_section(subjects, models, subj_sweeps, duration)
    _figure(lines, "fig10_13_subjects.png",
            "Figs. 10–13: nonlinear τ sweeps for the other subjects; dotted runs spin.")
    _figure(lines, "fig19_22_subjects_linear.png",
            "Figs. 19–22: the same sweeps with the exact linear model.")
    lines += _feasibility_section(feas, motor_torque)
    _figure(lines, "fig_feasibility.png",
            "Required holding torque vs knee and ankle angle; red band = beyond the motor limit.")
    lines += [f"Generated in {time.perf_counter() - start:.1f} s.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
