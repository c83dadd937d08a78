"""The report's plots. Every helper saves one PNG and closes its figure."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from exo_ros.model.feasibility import JointFeasibility
from exo_ros.model.linear import linearize
from exo_ros.model.simulate import Trajectory
from exo_ros.paper_report.paper_values import TAU1_SWEEP, TAU2_SWEEP
from exo_ros.paper_report.runs import (
    DEG,
    RECORD_EVERY,
    LinearSweep,
    ReportRuns,
    SweepRun,
    _thin,
    linear_sweep,
)

DPI = 110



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



def _bounded_ylim(runs: Sequence[SweepRun | LinearSweep], joint: int, keep: np.ndarray
                  ) -> tuple[float, float]:
    bounded = [r.traj.q[keep[: len(r.traj.t)], joint] * DEG for r in runs if not r.ran_away]
    if not bounded:
        return (-360.0, 360.0)
    lo = min(float(np.min(b)) for b in bounded)
    hi = max(float(np.max(b)) for b in bounded)
    pad = 0.08 * (hi - lo + 1.0)
    return lo - pad, hi + pad



def _sweep_axes(
    ax: Any, runs: Sequence[SweepRun | LinearSweep], joint: int, channel: int, duration: float,
    title: str,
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
    _sweep_axes(axes[0], left, joint, channel, duration, titles[0])
    _sweep_axes(axes[1], right, joint, channel, duration, titles[1])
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
        main = results[0][1:][j]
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



def _plot_sweep_single(
    path: Path, runs: Sequence[SweepRun], joint: int, channel: int, duration: float, title: str
) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9.5, 5.2))
    _sweep_axes(ax, runs, joint, channel, duration, title)
    _save(fig, path)



# --------------------------------------------------------------------------------------------
# The report's figures, in the order they have always been written.


def write_figures(out: Path, r: ReportRuns) -> None:
    """Every PNG of the report into `out`."""
    _nonlinear_figures(out, r)
    _linear_figures(out, r)
    _subject_figures(out, r)


def _nonlinear_figures(out: Path, r: ReportRuns) -> None:
    """Figs. 5–9: the free swing and the torque sweeps."""
    duration, subj_label, sweeps = r.duration, r.subject_label, r.sweeps
    free_plot = _thin(r.free, RECORD_EVERY)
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
        f"τ2 ≤ g·m2·L2/2 = {r.model.coefficients.G2_cos_th12:.2f} N·m."
    )
    _plot_sweep_pair(
        out / "fig09_tau2_sweep.png", sweeps[1], r.printed_sweeps[1], 1, 1, duration,
        ("corrected model (ours)", "paper's printed Eq. (28) coefficients (wrong V)"),
        f"Fig. 9 — link 2 position, τ2 = 0…{max(TAU2_SWEEP):g} N·m, τ1 = 0 (nonlinear); "
        "dashed = analytic equilibria",
        note,
    )


def _linear_figures(out: Path, r: ReportRuns) -> None:
    """Figs. 14–18: the linear models against the nonlinear one."""
    duration, cases, model, tau1, tau2 = r.duration, r.cases, r.model, r.tau1, r.tau2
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
        for name, lin in (("exact", r.exact), ("paper", r.paper))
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


def _subject_figures(out: Path, r: ReportRuns) -> None:
    """Figs. 10–13 and 19–22 (the other subjects) and the feasibility plot."""
    duration, tau1, tau2 = r.duration, r.tau1, r.tau2
    _plot_subjects(
        out / "fig10_13_subjects.png",
        [(name, s1, s2) for name, (s1, s2) in zip(r.subject_names, r.subject_sweeps,
                                                  strict=True)],
        duration,
        "Figs. 10–13 — other subjects, nonlinear; dotted = no equilibrium (link spins)",
    )
    _plot_subjects(
        out / "fig19_22_subjects_linear.png",
        [(name, linear_sweep(linearize(mod), mod, tau1, duration),
          linear_sweep(linearize(mod), mod, tau2, duration))
         for name, mod in zip(r.subject_names, r.models, strict=True)],
        duration,
        "Figs. 19–22 — other subjects, exact linear model; dashed = nonlinear equilibria",
    )
    _plot_feasibility(
        out / "fig_feasibility.png", r.feasibility,
        f"Torque feasibility, seated (thigh horizontal), {r.motor_torque:g} N·m motors",
    )
