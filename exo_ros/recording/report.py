"""`exo_report`'s work: a bag → PNG plots, ``report.md`` and ``metrics.json`` in a folder."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from exo_ros.recording.metrics import JointMetrics, SessionMetrics, compute_metrics
from exo_ros.recording.plots import (
    fmt,
    plot_angles,
    plot_diagnostics,
    plot_torques,
    plot_tracking_error,
)
from exo_ros.recording.session import SessionData, load_session

MAX_EVENT_ROWS = 100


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
        "at full torque with the engagement complete (no fault, no dropout); the other error "
        "columns cover the whole session, engagement from rest included.",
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
    lines += ["", "## Plots", ""]
    titles = {"angles": "Master vs slave angles", "tracking_error": "Tracking error",
              "torques": "Commanded torques and limits", "diagnostics": "Diagnostics timeline"}
    for key, path in plots.items():
        lines += [f"### {titles[key]}", "", f"![{titles[key]}]({path.name})", ""]
    return "\n".join(lines)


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
    md = out / "report.md"
    md.write_text(_markdown(session, metrics, plots) + "\n", encoding="utf-8")
    js = out / "metrics.json"
    js.write_text(json.dumps(metrics.to_dict(), indent=2) + "\n", encoding="utf-8")
    return Report(metrics, md, js, tuple(plots.values()))
