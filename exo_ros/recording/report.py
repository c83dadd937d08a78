"""`exo_report`'s work: a bag → PNG plots, ``report.md`` and ``metrics.json`` in a folder."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo_ros.recording.host_stop import stop_markdown
from exo_ros.recording.metrics import JointMetrics, SessionMetrics, compute_metrics
from exo_ros.recording.plots import (
    fmt,
    plot_angles,
    plot_assistance,
    plot_diagnostics,
    plot_frequency_response,
    plot_participation,
    plot_torques,
    plot_tracking_error,
)
from exo_ros.recording.session import SessionData, load_session

MAX_EVENT_ROWS = 100
MAX_REPETITION_ROWS = 100


@dataclass(frozen=True)
class Report:
    """What `make_report` wrote."""

    metrics: SessionMetrics
    markdown: Path
    json: Path
    plots: tuple[Path, ...]


def _following_seconds(j: JointMetrics, m: SessionMetrics) -> float:
    """Time following, from the share of samples (the slave rate is uniform enough)."""
    return m.duration * j.following_samples / j.samples if j.samples else math.nan


def _markdown(session: SessionData, m: SessionMetrics, plots: dict[str, Path]) -> str:
    lines = [
        "# Session report",
        "",
        f"- bag: `{session.source}`",
        f"- duration: {m.duration:.2f} s; patient: {session.patient_id or 'not stored'}",
        f"- time alignment: {m.time_base} (master interpolated at the slave's samples)",
        f"- torque limits: {m.limits_source}; saturation = |τ| ≥ "
        f"{100 * (1 - m.saturation_margin):g} % of the limit",
        "- messages: " + (", ".join(f"`{t}` {n}" for t, n in sorted(m.topic_counts.items()))
                          or "none"),
        "",
        "## Metrics per joint",
        "",
        "RMS while following: only where exo_controller reported it was following the master "
        "at full torque with the engagement complete (no fault, no dropout); in mirror_gait "
        "against what it replays, the master half a gait period earlier. The other error "
        "columns cover the whole session against the master itself, engagement from rest "
        "included.",
        "",
        "| joint | samples | RMS while following (deg) | following (s) | RMS error (deg) "
        "| max error (deg) | at (s) | mean error (deg) "
        "| peak torque (N·m) | RMS torque (N·m) | limit (N·m) | time in saturation (s) "
        "| saturation (% of time) | events (joint) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    deg = 180.0 / math.pi
    for j in m.joints.values():
        lines.append(
            f"| {j.joint} | {j.samples} | {fmt(j.following_rms_error, 3, deg)} "
            f"| {fmt(_following_seconds(j, m), 1)} | {fmt(j.rms_error, 3, deg)} "
            f"| {fmt(j.max_error, 3, deg)}"
            f" | {fmt(j.max_error_time, 2)} | {fmt(j.mean_error, 3, deg)} | {fmt(j.peak_torque)}"
            f" | {fmt(j.rms_torque)} | {fmt(j.torque_limit, 2)} | {fmt(j.saturation_time, 3)}"
            f" | {fmt(j.saturation_fraction, 2, 100.0)} | {len(j.events)} |")
    counts = m.event_counts()
    lines += [
        "",
        "## Watchdog and fault events",
        "",
        f"{len(m.events)} events ("
        + (", ".join(f"{n} {lvl}" for lvl, n in sorted(counts.items())) or "none")
        + f"); {len(m.system_events())} of them not tied to a joint. An event is a diagnostic "
        "status entering WARN, ERROR or STALE, or /estop becoming true.",
        "",
    ]
    if m.events:
        lines += ["| time (s) | level | source | joint | message |", "|---:|---|---|---|---|"]
        for e in m.events[:MAX_EVENT_ROWS]:
            message = e.message.replace("|", "\\|")
            lines.append(f"| {e.time:.3f} | {e.level} | {e.source} | {e.joint or '—'} "
                         f"| {message} |")
        if len(m.events) > MAX_EVENT_ROWS:
            lines.append(f"\n… {len(m.events) - MAX_EVENT_ROWS} more in metrics.json")
    lines += _actions_markdown(m)
    lines += stop_markdown(m.stop)
    lines += _master_link_markdown(m)
    lines += _repetitions_markdown(m) + _participation_markdown(m) + _assistance_markdown(m)
    lines += _frequency_markdown(m)
    lines += ["", "## Plots", ""]
    titles = {"angles": "Master vs slave angles", "tracking_error": "Tracking error",
              "torques": "Commanded torques and limits", "diagnostics": "Diagnostics timeline",
              "participation": "Participation: patient vs device",
              "assistance": "Assistance level",
              "frequency_response": "Frequency response (slave / master)"}
    for key, path in plots.items():
        lines += [f"### {titles[key]}", "", f"![{titles[key]}]({path.name})", ""]
    return "\n".join(lines)


def _pct(share: float) -> str:
    return fmt(share, 1, 100.0)


def _actions_markdown(m: SessionMetrics) -> list[str]:
    """Who started, stopped or pressed STOP (the console's actions), when any were recorded."""
    if not m.actions:
        return []
    lines = ["", "## Operator actions (console)", "", "| time (s) | action | by | what |",
             "|---:|---|---|---|"]
    for a in m.actions:
        lines.append(f"| {a.time:.3f} | {a.action} | {a.source} | "
                     f"{a.message.replace('|', chr(92) + '|')} |")
    return lines


def _master_link_markdown(m: SessionMetrics) -> list[str]:
    lines = ["", "## Master link", ""]
    link = m.master_link
    if link is None:
        return [*lines, "Not recorded: no `master_age_at_use_*` in the `exo_controller: control` "
                "diagnostics (no stamped master sample reached the controller)."]
    return [*lines,
            "The age of the master sample at the control tick that used it (its header stamp "
            "to the tick: transport, link, waiting for the tick; with the master on another host "
            "this needs synchronised clocks), over the controller's 1-s windows: the median p50, "
            "the worst p99 and the maximum. Fallbacks: times the master went stale and the "
            "controller fell back (hold or gravity) after the master had been there once.", "",
            "| statuses | age p50 (ms) | worst p99 (ms) | max (ms) | fallbacks |",
            "|---:|---:|---:|---:|---:|",
            f"| {link.statuses} | {fmt(link.p50_ms, 2)} | {fmt(link.p99_ms, 2)} "
            f"| {fmt(link.max_ms, 2)} | {link.fallbacks} |"]


def _repetitions_markdown(m: SessionMetrics) -> list[str]:
    deg = 180.0 / math.pi
    reps = m.repetitions
    lines = [
        "",
        "## Repetitions",
        "",
        f"{len(reps)} repetitions: the cycles between successive upward crossings of the master "
        "knee's mean (a crossing counts once the knee has been 10 % of its range below the mean "
        "since the last one). Per joint, the typical repetition (the median over the "
        "repetitions, so that the one holding the engagement from rest, or a fault, does not "
        "count): its range of motion (max − min of the measured angle) and its tracking-error "
        "RMS; n/a without repetitions.",
        "",
        "| joint | range of motion (deg) | RMS error per repetition (deg) |",
        "|---|---:|---:|",
    ]
    for j in m.joints.values():
        lines.append(f"| {j.joint} | {fmt(j.range_of_motion, 1, deg)} "
                     f"| {fmt(j.repetition_rms_error, 3, deg)} |")
    return lines


def _participation_markdown(m: SessionMetrics) -> list[str]:
    lines = ["", "## Participation", ""]
    part = m.participation
    if part is None:
        return [*lines, "Not recorded: the bag has no `/slave/patient_effort` (the controller's "
                "estimate of the patient's own torque)."]
    truth = bool(part.truth)
    lines += [
        "The patient's share of the positive mechanical work done on each joint: "
        "W_patient = ∫ max(τ_patient·q̇, 0) dt (τ_patient: `/slave/patient_effort`), "
        "W_device = ∫ max(τ_motor·q̇, 0) dt (τ_motor, q̇: `/slave/joint_states`), "
        "share = W_patient / (W_patient + W_device). Braking = the patient's negative work "
        "(resisting the motion), not in the share."
        + (" \"truth\": the same from `/sim/patient_effort` (the simulated patient)." if truth
           else ""),
        "",
        "| joint | samples | patient work (J) | device work (J) | patient share (%) "
        "| share, all repetitions (%) | patient braking (J) "
        + ("| truth share (%) | truth share, all repetitions (%) | estimate RMS error (N·m) "
           if truth else "") + "|",
        "|---|---:|---:|---:|---:|---:|---:|" + ("---:|---:|---:|" if truth else ""),
    ]
    for joint, jp in part.joints.items():
        row = (f"| {joint} | {jp.samples} | {fmt(jp.session.patient_work, 2)} "
               f"| {fmt(jp.session.device_work, 2)} | {_pct(jp.session.share)} "
               f"| {_pct(jp.all_repetitions.share)} "
               f"| {fmt(jp.session.patient_braking_work, 2)} |")
        if truth:
            tj = part.truth.get(joint)
            row += (f" {_pct(tj.session.share if tj else math.nan)} "
                    f"| {_pct(tj.all_repetitions.share if tj else math.nan)} "
                    f"| {fmt(part.estimate_rms_error.get(joint, math.nan), 3)} |")
        lines.append(row)
    if not m.repetitions:
        return lines
    joints = list(part.joints)
    lines += ["", "Per repetition (patient work / device work in J, patient share):", "",
              "| repetition | start (s) | duration (s) | "
              + " | ".join(f"{j} patient (J) | {j} device (J) | {j} share (%)" for j in joints)
              + " |",
              "|---:|---:|---:|" + "---:|---:|---:|" * len(joints)]
    for i, rep in enumerate(m.repetitions[:MAX_REPETITION_ROWS]):
        cells = []
        for j in joints:
            w = part.joints[j].repetitions[i]
            cells.append(f"{fmt(w.patient_work, 2)} | {fmt(w.device_work, 2)} "
                         f"| {_pct(w.share)}")
        lines.append(f"| {rep.index} | {rep.start:.2f} | {rep.end - rep.start:.2f} | "
                     + " | ".join(cells) + " |")
    if len(m.repetitions) > MAX_REPETITION_ROWS:
        lines.append(f"\n… {len(m.repetitions) - MAX_REPETITION_ROWS} more in metrics.json")
    return lines


def _assistance_markdown(m: SessionMetrics) -> list[str]:
    lines = ["", "## Assistance level", ""]
    if not m.assistance:
        return [*lines, "Not recorded: no `assist_kp.*` in the `exo_controller: control` "
                "diagnostics (the controller was not in assist mode)."]
    lines += ["The assist mode's stiffness (`assist_kp.<joint>`, N·m/rad) over the controller "
              "statuses that carry it (only while in assist mode).", "",
              "| joint | statuses | mean (N·m/rad) | min | max |", "|---|---:|---:|---:|---:|"]
    for a in m.assistance.values():
        lines.append(f"| {a.joint} | {a.samples} | {fmt(a.mean_kp, 2)} | {fmt(a.min_kp, 2)} "
                     f"| {fmt(a.max_kp, 2)} |")
    return lines


#: Frequencies (Hz) at which the report's table reads the response, where in the band.
FREQUENCY_TABLE_HZ = (0.2, 0.5, 1.0, 1.5)


def _frequency_markdown(m: SessionMetrics) -> list[str]:
    lines = ["", "## Frequency response", ""]
    if not m.frequency_response:
        return [*lines, "Not measured: the master did not sweep a band of frequencies (at "
                "least two octaves) in this session; run the `chirp` exercise (`exo_sim "
                "--exercise chirp --duration 66`)."]
    lines += [
        "The slave's measured position against the master's, per joint, over the longest "
        "stretch of following: gain = 20·log10 |Q_slave(f) / Q_master(f)| (0 dB: the slave "
        "moves as much as the master; above: it overshoots), phase (negative: the slave "
        "lags), where the master has energy. Bandwidth: the lowest frequency at which the "
        "gain falls below −3 dB (n/a: not within the band); peak: the largest gain.",
        "",
        "| joint | band (Hz) | record (s) | bandwidth −3 dB (Hz) | peak (dB) | at (Hz) | "
        + " | ".join(f"gain / phase at {f:g} Hz" for f in FREQUENCY_TABLE_HZ) + " |",
        "|---|---|---:|---:|---:|---:|" + "---:|" * len(FREQUENCY_TABLE_HZ),
    ]
    for joint, r in m.frequency_response.items():
        cells = []
        for f in FREQUENCY_TABLE_HZ:
            if r.frequency_hz[0] <= f <= r.frequency_hz[-1]:
                g = float(np.interp(math.log(f), np.log(r.frequency_hz), r.gain_db))
                p = float(np.interp(math.log(f), np.log(r.frequency_hz), r.phase_deg))
                cells.append(f"{g:+.2f} dB / {p:.1f}°")
            else:
                cells.append("n/a")
        lines.append(f"| {joint} | {r.frequency_hz[0]:.3g}–{r.frequency_hz[-1]:.3g} "
                     f"| {r.seconds:.1f} | {fmt(r.bandwidth_hz, 2)} | {r.peak_db:+.2f} "
                     f"| {r.peak_hz:.2f} | " + " | ".join(cells) + " |")
    return lines


def make_report(bag: str | Path, out_dir: str | Path, *,
                saturation_margin: float = 0.01) -> Report:
    """Read `bag`, compute the metrics, write the plots, report.md and metrics.json."""
    session = load_session(bag)
    metrics = compute_metrics(session, saturation_margin=saturation_margin)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plots = {
        "angles": plot_angles(session, out / "angles.png"),
        "tracking_error": plot_tracking_error(session, metrics, out / "tracking_error.png"),
        "torques": plot_torques(session, metrics, out / "torques.png"),
        "diagnostics": plot_diagnostics(session, metrics, out / "diagnostics.png"),
    }
    if metrics.participation is not None:
        plots["participation"] = plot_participation(session, metrics, out / "participation.png")
    if metrics.assistance:
        plots["assistance"] = plot_assistance(session, metrics, out / "assistance.png")
    if metrics.frequency_response:
        plots["frequency_response"] = plot_frequency_response(metrics,
                                                              out / "frequency_response.png")
    md = out / "report.md"
    md.write_text(_markdown(session, metrics, plots) + "\n", encoding="utf-8")
    js = out / "metrics.json"
    js.write_text(json.dumps(metrics.to_dict(), indent=2) + "\n", encoding="utf-8")
    return Report(metrics, md, js, tuple(plots.values()))
