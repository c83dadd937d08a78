"""Section 4: the nonlinear model, its free swing and torque sweeps (Figs. 5–9)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from exo_ros.model.dynamics import LegModel
from exo_ros.model.linear import LinearModel, Mode
from exo_ros.paper_report.markdown import _table
from exo_ros.paper_report.paper_values import TAU2_SWEEP
from exo_ros.paper_report.runs import DEG, SweepRun, SwingFacts, _knee_mode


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
    """Section 4: the free swing (ours, printed Eq. (28), linear) and the torque sweeps."""
    return (_free_swing_lines(ours, printed, _knee_mode(exact.A), settle)
            + _sweep_lines(model, sweeps, printed_sweeps, settle))


def _swing_rows(ours: SwingFacts, printed: SwingFacts, knee: Mode) -> list[list[str]]:
    """The free-swing measurements side by side with the exact linear knee mode."""
    at = ours.at_time
    return [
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


def _free_swing_lines(ours: SwingFacts, printed: SwingFacts, knee: Mode,
                      settle: float) -> list[str]:
    """The section's head: the free swing table and what it says about Fig. 5."""
    at = ours.at_time
    settles = max(abs(ours.final[0] + 90.0), abs(ours.final[1])) < 0.1
    same_period = abs(ours.small_period - knee.period) < 0.005 * knee.period
    rows = _swing_rows(ours, printed, knee)
    return [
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
    ]


def _sweep_lines(
    model: LegModel,
    sweeps: tuple[list[SweepRun], list[SweepRun]],
    printed_sweeps: tuple[list[SweepRun], list[SweepRun]],
    settle: float,
) -> list[str]:
    """The torque sweeps (Eqs. 31–32) against the analytic equilibria and the printed Eq. (28)."""
    c = model.coefficients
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
    return [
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
