"""The report's simulations and the measurements on them (no plotting, no Markdown)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from exo_ros.model.dynamics import Coefficients, LegDynamics, LegModel
from exo_ros.model.feasibility import JointFeasibility, torque_feasibility
from exo_ros.model.joint_space import JointSpaceLeg
from exo_ros.model.linear import (
    LinearModel,
    Mode,
    linearize,
    linearize_paper_style,
    modes,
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
from exo_ros.paper_report.paper_values import (
    PAPER_EQ28,
    PAPER_LINEAR_X0,
    PAPER_ROW2_M11,
    SMALL_X0,
    TAU1_SWEEP,
    TAU2_SWEEP,
)

#: Runs long enough for the sweeps to settle to the analytic equilibria (the knee mode decays
#: with σ ≈ 0.15 s⁻¹, so 20 s leaves several degrees of oscillation).
SETTLE_DURATION = 60.0

RECORD_EVERY = 10  # 10 ms samples for plots (integration stays at 1 kHz)

DEG = 180.0 / math.pi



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
    q1, q2, w1, w2 = initial
    state: State = (float(q1), float(q2), float(w1), float(w2))
    for i in range(steps + 1):
        if i % record_every == 0:
            rows.append((i * dt, *state))
        if i == steps or not (abs(state[0]) < bound and abs(state[1]) < bound):
            break
        state = rk4_step(dyn, state, torque, dt)
    out = np.array(rows)
    tau = np.tile(np.asarray(torque, dtype=float), (len(out), 1))
    return Trajectory(out[:, 0], out[:, 1:3], out[:, 3:5], tau)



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



def _knee_mode(a: np.ndarray) -> Mode:
    """The slowest oscillatory mode (the knee pendulum), upper-half-plane eigenvalue."""
    return next(m for m in modes(a) if m.eigenvalue.imag > 0.0)



def _nonlinear_x(traj: Trajectory) -> np.ndarray:
    """Trajectory as the linear models' state order [θ1, θ̇1, θ2, θ̇2]."""
    return np.column_stack([traj.q[:, 0], traj.qd[:, 0], traj.q[:, 1], traj.qd[:, 1]])



def _thin(traj: Trajectory, every: int) -> Trajectory:
    return Trajectory(traj.t[::every], traj.q[::every], traj.qd[::every], traj.tau[::every])



# --------------------------------------------------------------------------------------------
# Everything the report shows, computed once (the figures and the Markdown only read it).

#: One initial condition of the linear-vs-nonlinear comparison: label, model → (t, x[N×4]).
Case = tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]
#: A τ1 sweep and a τ2 sweep.
SweepPair = tuple[list[SweepRun], list[SweepRun]]


@dataclass(frozen=True)
class ReportRuns:
    """The simulations, linear models and feasibility results of one report."""

    mass_kg: float
    height_m: float
    subjects: Sequence[tuple[float, float]]
    motor_torque: float
    duration: float  # plotted span (s)
    settle: float  # span of the runs that measure settling and equilibria (s)
    model: LegModel
    subject_label: str
    is_paper_subject: bool
    free: Trajectory
    facts: SwingFacts
    facts_printed: SwingFacts
    tau1: list[tuple[float, float]]
    tau2: list[tuple[float, float]]
    sweeps: SweepPair
    printed_sweeps: SweepPair
    exact: LinearModel
    paper: LinearModel
    paper_own: LinearModel
    cases: list[Case]
    models: list[LegModel]
    subject_sweeps: list[SweepPair]
    subject_names: list[str]
    feasibility: list[tuple[str, JointFeasibility, JointFeasibility]]


def _linear_cases(model: LegModel, exact: LinearModel, paper: LinearModel,
                  duration: float) -> list[Case]:
    """Nonlinear, exact-linear and paper-linear runs from three initial conditions."""
    ics = (
        ("small: θ1(0) = 10° from hanging", SMALL_X0),
        ("horizontal start (Fig. 5): x(0) = (90°, 0°)", (0.5 * math.pi, 0.0, 0.0, 0.0)),
        ("paper's IC: θ1(0) = θ2(0) = 90°", PAPER_LINEAR_X0),
    )
    cases: list[Case] = []
    for label, x0 in ics:
        initial = (x0[0] + exact.x0[0], x0[2] + exact.x0[2], x0[1], x0[3])
        nl = simulate_rk4(model, duration, initial=initial, record_every=RECORD_EVERY)
        cases.append((label, {
            "nonlinear": (nl.t, _nonlinear_x(nl)),
            "linear, exact": linear_response(exact, duration, x0),
            "linear, paper Eq. (33)": linear_response(paper, duration, x0),
        }))
    return cases


def _feasibility_runs(labelled: Sequence[tuple[str, LegModel]], motor_torque: float
                      ) -> list[tuple[str, JointFeasibility, JointFeasibility]]:
    """Holding torque over the ROM, seated: thigh horizontal (the JointFrame default)."""
    feas = []
    for label, mod in labelled:
        knee, ankle = torque_feasibility(
            JointSpaceLeg(mod), (0.0, math.radians(120.0)),
            (math.radians(-40.0), math.radians(20.0)), (motor_torque, motor_torque), samples=241,
        )
        feas.append((label, knee, ankle))
    return feas


def compute_runs(mass_kg: float, height_m: float, subjects: Sequence[tuple[float, float]],
                 motor_torque: float, duration: float) -> ReportRuns:
    """Every simulation of the report, in the order the report has always run them."""
    model = LegModel.from_anthropometrics(mass_kg, height_m)
    dyn = LegDynamics(model)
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
    cases = _linear_cases(model, exact, paper, duration)

    # Other subjects.
    models = [LegModel.from_anthropometrics(m, h) for m, h in subjects]
    subj_sweeps = [
        (torque_sweep(mod, tau1, duration), torque_sweep(mod, tau2, duration)) for mod in models
    ]
    subj_names = [f"subject {i + 2} ({m:g} kg, {h:.2f} m)" for i, (m, h) in enumerate(subjects)]

    labelled = [(subj_label, model)]
    labelled += [
        (f"{m:g} kg, {h:.2f} m", mod) for (m, h), mod in zip(subjects, models, strict=True)
    ]
    return ReportRuns(
        mass_kg=mass_kg, height_m=height_m, subjects=subjects, motor_torque=motor_torque,
        duration=duration, settle=settle, model=model, subject_label=subj_label,
        is_paper_subject=is_paper_subject, free=free, facts=facts, facts_printed=facts_printed,
        tau1=tau1, tau2=tau2, sweeps=sweeps, printed_sweeps=printed_sweeps, exact=exact,
        paper=paper, paper_own=paper_own, cases=cases, models=models,
        subject_sweeps=subj_sweeps, subject_names=subj_names,
        feasibility=_feasibility_runs(labelled, motor_torque),
    )
