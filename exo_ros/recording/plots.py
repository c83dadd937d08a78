"""The report's figures (matplotlib, Agg): angles, tracking error, torques, diagnostics,
participation, assistance level and the frequency response (Bode plot).

Angles are plotted in degrees (the therapist's unit), torques in N·m, time in seconds since the
start of the bag (receive time, the one clock every topic shares).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from exo_ros.recording.frequency import FrequencyResponse
from exo_ros.recording.metrics import (
    JointMetrics,
    SessionMetrics,
    assist_series,
    following_mask,
    joint_power,
    reference_delay,
    time_base,
    tracking_error,
)
from exo_ros.recording.session import (
    COMMANDS,
    MASTER,
    PATIENT_EFFORT,
    SIM,
    SIM_PATIENT_EFFORT,
    SLAVE,
    SessionData,
)

#: Legends beside the axes, so they never hide data.
_LEGEND: dict[str, Any] = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8,
                           "frameon": False}
#: Frequency ticks of the Bode plot, Hz (1-2-5).
_BODE_TICKS = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
_LEVEL_COLOURS = {1: ("WARN", "#f0a202"), 2: ("ERROR", "#d62728"), 3: ("STALE", "#7f7f7f")}


def _t(session: SessionData, log_ns: np.ndarray) -> np.ndarray:
    return (log_ns.astype(np.int64) - session.start_ns) * 1e-9


def _axes(n: int, title: str) -> tuple[plt.Figure, list[plt.Axes]]:
    fig, axes = plt.subplots(max(n, 1), 1, figsize=(12, 2.8 * max(n, 1) + 0.6), sharex=True,
                             squeeze=False)
    fig.suptitle(title)
    return fig, list(axes[:, 0])


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _empty(ax: plt.Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="#555555")


def plot_angles(session: SessionData, path: Path) -> Path:
    """Master reference vs slave measured (and the simulated plant's truth) per joint."""
    joints = session.joints
    fig, axes = _axes(len(joints), "Joint angles: master (reference) vs slave (measured)")
    for ax, joint in zip(axes, joints, strict=False):
        drawn = False
        for topic, label, style in ((MASTER, "master (reference)", "-"),
                                    (SLAVE, "slave (measured)", "-"),
                                    (SIM, "simulated plant (truth)", ":")):
            s = session.joint(topic, joint)
            if s is not None and np.isfinite(s.position).any():
                ax.plot(_t(session, s.log_ns), np.degrees(s.position), style, lw=1.0,
                        label=label)
                drawn = True
        if not drawn:
            _empty(ax, "no joint positions recorded")
        ax.set_title(joint)
        ax.set_ylabel("angle (deg)")
        ax.grid(alpha=0.3)
        if drawn:
            ax.legend(**_LEGEND)
    axes[-1].set_xlabel("time since start of recording (s)")
    return _save(fig, path)


def tracking_band(m: JointMetrics) -> tuple[float, str]:
    """The ±band the tracking plot draws (deg) and its legend: the RMS while following when
    the session has any (the engagement from rest, faults and holds are not tracking), else
    the whole session's.
    """
    if m.following_samples:
        rms = m.following_rms_error_deg
        return rms, f"±RMS while following = {rms:.2f}°"
    rms = m.rms_error_deg
    return rms, f"±RMS (whole session: no following status) = {rms:.2f}°"


def plot_tracking_error(session: SessionData, metrics: SessionMetrics, path: Path) -> Path:
    """The error slave − master per joint: the samples while following (the controller
    following at full torque, engagement complete; in mirror_gait against the master it
    replays) with the ±RMS-while-following band, the rest (engagement, faults, holds) pale.
    Without controller statuses: the whole session and its RMS.
    """
    joints = session.joints
    fig, axes = _axes(len(joints), "Tracking error (slave measured − master reference)")
    for ax, joint in zip(axes, joints, strict=False):
        ref, meas = session.joint(MASTER, joint), session.joint(SLAVE, joint)
        m = metrics.joints.get(joint)
        if ref is None or meas is None or m is None or m.samples == 0:
            _empty(ax, "needs both /master/joint_states and /slave/joint_states")
        else:
            base = time_base(ref, meas)
            t, e = tracking_error(ref, meas, base=base)
            delay = reference_delay(session.statuses, meas.log_ns)
            tf, ef = tracking_error(ref, meas, base=base, delay_ns=delay) if delay.any() \
                else (t, e)
            follow = following_mask(session.statuses, tf)
            if follow.any():
                ax.plot(_t(session, t), np.degrees(e), lw=0.6, color="#bbbbbb",
                        label="error (not following)")
                shown = np.where(follow, np.degrees(ef), np.nan)
                ax.plot(_t(session, tf), shown, lw=0.8, color="#1f77b4",
                        label="error while following")
            else:
                ax.plot(_t(session, t), np.degrees(e), lw=0.8, label="error")
            rms, label = tracking_band(m)
            ax.axhline(rms, color="#d62728", ls="--", lw=0.8, label=label)
            ax.axhline(-rms, color="#d62728", ls="--", lw=0.8)
            ax.legend(**_LEGEND)
        ax.set_title(joint)
        ax.set_ylabel("error (deg)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since start of recording (s)")
    return _save(fig, path)


def plot_torques(session: SessionData, metrics: SessionMetrics, path: Path) -> Path:
    """Commanded torque per joint against ±limit, saturated samples marked."""
    joints = session.joints
    fig, axes = _axes(len(joints), "Commanded torque (/slave/joint_commands) and limits")
    for ax, joint in zip(axes, joints, strict=False):
        cmd = session.joint(COMMANDS, joint)
        m = metrics.joints.get(joint)
        limit = m.torque_limit if m is not None else None
        if cmd is None or not np.isfinite(cmd.effort).any():
            _empty(ax, "no commanded torque recorded")
        else:
            t = _t(session, cmd.log_ns)
            ax.plot(t, cmd.effort, lw=0.8, label="commanded")
            if m is not None and limit:  # (no limit without the joint's metrics)
                ax.axhline(limit, color="#d62728", ls="--", lw=1.0,
                           label=f"±limit {limit:g} N·m ({metrics.limits_source})")
                ax.axhline(-limit, color="#d62728", ls="--", lw=1.0)
                sat = np.abs(cmd.effort) >= (1 - metrics.saturation_margin) * limit
                if sat.any():
                    ax.plot(t[sat], cmd.effort[sat], ".", ms=2, color="#d62728",
                            label=f"saturated ({m.saturation_time:.2f} s)")
            ax.legend(**_LEGEND)
        ax.set_title(joint + ("" if limit else " (no torque limit known)"))
        ax.set_ylabel("torque (N·m)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since start of recording (s)")
    return _save(fig, path)


def plot_diagnostics(session: SessionData, metrics: SessionMetrics, path: Path) -> Path:
    """WARN/ERROR/STALE intervals per status name (a row each), and /estop engaged."""
    names = sorted({s.name for s in session.statuses})
    rows = [*names, "/estop"] if session.estop else names
    end = max(metrics.duration, 1e-3)
    fig, ax = plt.subplots(figsize=(12, 1.4 + 0.45 * max(len(rows), 1)))
    ax.set_title("Diagnostics: WARN / ERROR / STALE over time (OK not drawn)")
    by_name: dict[str, list[tuple[float, int]]] = {n: [] for n in names}
    for s in sorted(session.statuses, key=lambda s: s.log_ns):
        by_name[s.name].append(((s.log_ns - session.start_ns) * 1e-9, s.level))
    used: set[int] = set()
    for row, name in enumerate(names):
        samples = by_name[name]
        for i, (t0, level) in enumerate(samples):
            t1 = samples[i + 1][0] if i + 1 < len(samples) else end
            if level in _LEVEL_COLOURS:
                ax.barh(row, max(t1 - t0, end * 2e-3), left=t0, height=0.6,
                        color=_LEVEL_COLOURS[level][1])
                used.add(level)
    if session.estop:
        row = len(names)
        samples = [((t - session.start_ns) * 1e-9, v) for t, v in sorted(session.estop)]
        for i, (t0, engaged) in enumerate(samples):
            t1 = samples[i + 1][0] if i + 1 < len(samples) else end
            if engaged:
                ax.barh(row, max(t1 - t0, end * 2e-3), left=t0, height=0.6, color="#000000")
                used.add(99)
    for e in metrics.events:
        if e.source in rows:
            ax.plot(e.time, rows.index(e.source), marker="|", ms=14, color="#000000")
    ax.set_yticks(range(len(rows)), rows if rows else [])
    ax.set_ylim(-0.7, max(len(rows), 1) - 0.3)
    ax.set_xlim(0, end)
    ax.set_xlabel("time since start of recording (s)")
    ax.grid(alpha=0.3, axis="x")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for lvl, (_, c) in _LEVEL_COLOURS.items()
               if lvl in used]
    labels = [n for lvl, (n, _) in _LEVEL_COLOURS.items() if lvl in used]
    if 99 in used:
        handles.append(plt.Rectangle((0, 0), 1, 1, color="#000000"))
        labels.append("e-stop engaged")
    if handles:
        ax.legend(handles, labels, **_LEGEND)
    if not rows:
        _empty(ax, "no /diagnostics or /estop messages recorded")
    return _save(fig, path)


#: Public names for the progress figure (exo_ros.recording.progress): one look everywhere.
LEGEND, save_figure, empty_panel = _LEGEND, _save, _empty


def fmt(value: float | None, digits: int = 3, scale: float = 1.0) -> str:
    """A table cell: n/a for missing values."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value * scale:.{digits}f}"


def _repetition_lines(ax: plt.Axes, metrics: SessionMetrics) -> None:
    """Repetition boundaries as thin vertical lines."""
    bounds = sorted({r.start for r in metrics.repetitions} | {r.end for r in metrics.repetitions})
    for i, b in enumerate(bounds):
        ax.axvline(b, color="#999999", lw=0.6, ls="--",
                   label="repetition boundary" if i == 0 else None)


def plot_participation(session: SessionData, metrics: SessionMetrics, path: Path) -> Path:
    """Per joint: the patient's (estimated) and the device's torque, their powers on the joint,
    repetition boundaries; last panel: the patient's share of the positive work per repetition.
    """
    part = metrics.participation
    per_joint = part.joints if part is not None else {}
    joints = list(per_joint)
    n = 2 * len(joints) + 1
    fig, grid = plt.subplots(n, 1, figsize=(12, 2.3 * n + 0.6), squeeze=False)
    axes = list(grid[:, 0])
    fig.suptitle("Participation: the patient's own torque vs the device's (/slave/joint_states)")
    for ax in axes[1:-1]:  # the time panels share their axis; the last one is per repetition
        ax.sharex(axes[0])
    for i, joint in enumerate(joints):
        ax_tau, ax_pow = axes[2 * i], axes[2 * i + 1]
        for topic, label, style in ((PATIENT_EFFORT, "patient (estimate)", "-"),
                                    (SIM_PATIENT_EFFORT, "patient (simulated truth)", ":")):
            s = session.joint(topic, joint)
            if s is not None and np.isfinite(s.effort).any():
                ax_tau.plot(_t(session, s.log_ns), s.effort, style, lw=0.9, label=label)
        slave = session.joint(SLAVE, joint)
        if slave is not None and np.isfinite(slave.effort).any():
            ax_tau.plot(_t(session, slave.log_ns), slave.effort, lw=0.9, label="device (motor)")
        t, _, p_p, p_d = joint_power(session, joint)
        if len(t):
            ax_pow.plot(t, p_p, lw=0.9, label="patient τ_p·q̇")
            ax_pow.plot(t, p_d, lw=0.9, label="device τ_m·q̇")
        else:
            _empty(ax_pow, "no power: needs velocity and effort on /slave/joint_states")
        for ax, unit in ((ax_tau, "torque (N·m)"), (ax_pow, "power (W)")):
            _repetition_lines(ax, metrics)
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
            ax.legend(**_LEGEND)
        ax_tau.set_title(f"{joint}: torque")
        ax_pow.set_title(f"{joint}: power into the joint (positive work counts)")
    if joints:
        axes[-2].set_xlabel("time since start of recording (s)")
    ax = axes[-1]
    ax.set_title("Patient's share of the positive work, per repetition")
    width = 0.8 / max(len(joints), 1)
    drawn = False
    for i, joint in enumerate(joints):
        jp = per_joint[joint]
        if not jp.repetitions:
            continue
        idx = np.array([r.index for r in metrics.repetitions], dtype=float)
        share = np.array([w.share for w in jp.repetitions]) * 100.0
        bars = ax.bar(idx + (i - (len(joints) - 1) / 2) * width, share, width, label=joint)
        total = jp.all_repetitions.share * 100.0
        if math.isfinite(total):
            ax.axhline(total, ls="--", lw=0.9, color=bars.patches[0].get_facecolor(),
                       label=f"{joint}, all repetitions: {total:.1f} %")
        drawn = True
    if drawn:
        ax.set_xticks([r.index for r in metrics.repetitions])
        ax.legend(**_LEGEND)
    else:
        _empty(ax, "no repetitions (the master knee did not cycle)")
    ax.set_xlabel("repetition")
    ax.set_ylabel("patient share (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def plot_assistance(session: SessionData, metrics: SessionMetrics, path: Path) -> Path:
    """The assist mode's stiffness per joint over time, with its mean."""
    fig, ax = plt.subplots(figsize=(12, 3.2))
    ax.set_title("Assistance level: assist_kp per joint (exo_controller: control)")
    for joint, (t_ns, kp) in assist_series(session.statuses).items():
        line, = ax.step(_t(session, t_ns), kp, where="post", lw=1.0, label=joint)
        level = metrics.assistance.get(joint)
        if level is not None:
            ax.axhline(level.mean_kp, ls="--", lw=0.8, color=line.get_color(),
                       label=f"{joint} mean {level.mean_kp:.1f} N·m/rad")
    if metrics.assistance:
        ax.legend(**_LEGEND)
    else:
        _empty(ax, "no assist_kp in the diagnostics")
    ax.set_xlim(0, max(metrics.duration, 1e-3))
    ax.set_xlabel("time since start of recording (s)")
    ax.set_ylabel("kp (N·m/rad)")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_bode(curves: Mapping[str, Mapping[str, FrequencyResponse]], path: Path,
              title: str = "Frequency response: slave / master") -> Path:
    """Gain (dB) and phase (deg) against frequency per joint (one column each), one line per
    labelled set of responses (e.g. with and without feedforward), the −3 dB level and each
    bandwidth marked.
    """
    joints = sorted({j for c in curves.values() for j in c},
                    key=lambda j: (j != "knee", j != "ankle", j))
    fig, axes = plt.subplots(2, max(len(joints), 1), figsize=(6 * max(len(joints), 1), 6.4),
                             sharex="col", squeeze=False)
    fig.suptitle(title)
    for col, joint in enumerate(joints):
        gain_ax, phase_ax = axes[0][col], axes[1][col]
        for label, responses in curves.items():
            r = responses.get(joint)
            if r is None:
                continue
            bw = ("no −3 dB in band" if not math.isfinite(r.bandwidth_hz)
                  else f"−3 dB at {r.bandwidth_hz:.2f} Hz")
            line, = gain_ax.semilogx(r.frequency_hz, r.gain_db, lw=1.2,
                                     label=f"{label}: peak {r.peak_db:+.2f} dB at "
                                     f"{r.peak_hz:.2f} Hz, {bw}")
            phase_ax.semilogx(r.frequency_hz, r.phase_deg, lw=1.2, color=line.get_color(),
                              label=label)
            if math.isfinite(r.bandwidth_hz):
                gain_ax.axvline(r.bandwidth_hz, color=line.get_color(), ls=":", lw=0.8)
        gain_ax.axhline(0.0, color="#555555", lw=0.6)
        gain_ax.axhline(-3.0, color="#d62728", ls="--", lw=0.8)
        gain_ax.set_title(joint)
        gain_ax.set_ylabel("gain (dB)")
        phase_ax.set_ylabel("phase (deg)")
        phase_ax.set_xlabel("frequency (Hz)")
        for ax in (gain_ax, phase_ax):
            ax.grid(alpha=0.3, which="both")
            ax.xaxis.set_major_locator(matplotlib.ticker.FixedLocator(_BODE_TICKS))
            ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        gain_ax.legend(fontsize=7, loc="lower left", frameon=False)
    if not joints:
        _empty(axes[0][0], "no swept master motion (run the chirp exercise)")
    return _save(fig, path)


def plot_frequency_response(metrics: SessionMetrics, path: Path) -> Path:
    """The session's own frequency response (`SessionMetrics.frequency_response`)."""
    return plot_bode({"session": metrics.frequency_response}, path)
