"""Progress across sessions of one patient: a table (Markdown + CSV) and plots over time.

Each session (an `exo_sim` output folder holding ``bag/``, or a bag) is read with
`load_session` and summarised from `compute_metrics` (nothing is recomputed here):

- range of motion per joint: the typical repetition's (median over the repetitions) max − min
  of the measured slave position (`JointMetrics.range_of_motion`);
- tracking RMS per joint: the typical repetition's tracking-error RMS (median; any mode;
  `JointMetrics.repetition_rms_error`);
- participation per joint: the patient's share of the positive work over all repetitions
  (n/a when the bag has no /slave/patient_effort);
- assistance level per joint: the mean `assist_kp.<joint>` (n/a when never in assist mode);
- warnings (events entering WARN) and faults (entering ERROR or STALE, and e-stops).

Sessions are ordered by recording time (the first message's receive time). All must be of one
patient: the ``patient.id`` of the patient file stored with each bag; a session without one, a
mix of patients, or the same recording twice is refused (`ProgressError`). No ROS here.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from exo_ros.errors import ExoError
from exo_ros.recording.metrics import SessionMetrics, compute_metrics
from exo_ros.recording.plots import LEGEND, empty_panel, plt, save_figure
from exo_ros.recording.session import JOINTS, SessionData, load_session

SESSION_BAG = "bag"  # exo_sim's layout: DIR/bag/ beside DIR/report.md
FAULT_LEVELS = ("ERROR", "STALE", "ESTOP")


class ProgressError(ExoError, ValueError):
    """The sessions cannot be compared (no patient stored, several patients, duplicates)."""


@dataclass(frozen=True)
class SessionSummary:
    """One session's line of the progress table (angles in rad, kp in N·m/rad)."""

    source: str  # the path given
    patient_id: str
    start_ns: int  # recording time: the first message's receive time, ns since 1970 (UTC)
    duration: float
    repetitions: int
    range_of_motion: dict[str, float]
    rms_error: dict[str, float]
    participation: dict[str, float] | None  # patient share over all repetitions; None: absent
    assistance: dict[str, float] | None  # mean assist_kp; None: never in assist mode
    warnings: int
    faults: int

    @property
    def start(self) -> datetime:
        """Recording time, UTC."""
        return datetime.fromtimestamp(self.start_ns * 1e-9, tz=timezone.utc)


@dataclass(frozen=True)
class ProgressReport:
    """What `make_progress` wrote."""

    sessions: tuple[SessionSummary, ...]
    markdown: Path
    csv: Path
    plot: Path


def session_bag(path: str | Path) -> Path:
    """The bag of a session folder (``DIR/bag``), else `path` itself."""
    path = Path(path)
    return path / SESSION_BAG if (path / SESSION_BAG).is_dir() else path


def summarise(source: str, session: SessionData, metrics: SessionMetrics) -> SessionSummary:
    """A session's progress figures, taken from its metrics."""
    part = metrics.participation
    counts = metrics.event_counts()
    return SessionSummary(
        source=source, patient_id=session.patient_id or "", start_ns=session.start_ns,
        duration=metrics.duration, repetitions=len(metrics.repetitions),
        range_of_motion={j: m.range_of_motion for j, m in metrics.joints.items()},
        rms_error={j: m.repetition_rms_error for j, m in metrics.joints.items()},
        participation=None if part is None else {
            j: jp.all_repetitions.share for j, jp in part.joints.items()},
        assistance={j: a.mean_kp for j, a in metrics.assistance.items()} or None,
        warnings=counts.get("WARN", 0),
        faults=sum(counts.get(level, 0) for level in FAULT_LEVELS))


def _check_one_patient(summaries: Sequence[SessionSummary]) -> str:
    missing = [s.source for s in summaries if not s.patient_id]
    if missing:
        raise ProgressError(
            f"{missing[0]}: no patient file stored with the bag, so it cannot be checked to be "
            "the same patient's (record with exo_record --patient FILE, or copy the patient "
            "file to BAG/patient.yaml)")
    by_patient: dict[str, list[str]] = {}
    for s in summaries:
        by_patient.setdefault(s.patient_id, []).append(s.source)
    if len(by_patient) > 1:
        listing = "; ".join(f"{p}: {', '.join(srcs)}" for p, srcs in sorted(by_patient.items()))
        raise ProgressError(f"sessions of {len(by_patient)} different patients ({listing}): "
                            "give the sessions of one patient")
    return summaries[0].patient_id


def load_progress(paths: Iterable[str | Path], *,
                  saturation_margin: float = 0.01) -> tuple[SessionSummary, ...]:
    """Summarise every session, check they are one patient's, order them by recording time."""
    summaries: list[SessionSummary] = []
    seen: dict[Path, str] = {}
    for path in paths:
        bag = session_bag(path)
        key = bag.resolve()
        if key in seen:
            raise ProgressError(f"{path}: the same session as {seen[key]}, given twice")
        seen[key] = str(path)
        session = load_session(bag)
        if not session.topic_counts:
            raise ProgressError(f"{path}: the bag holds no messages")
        summaries.append(summarise(str(path), session,
                                   compute_metrics(session, saturation_margin=saturation_margin)))
    if not summaries:
        raise ProgressError("no sessions given")
    _check_one_patient(summaries)
    summaries.sort(key=lambda s: s.start_ns)
    for a, b in itertools.pairwise(summaries):
        if a.start_ns == b.start_ns:
            raise ProgressError(f"{a.source} and {b.source} start at the same instant: the same "
                                "recording twice?")
    return tuple(summaries)


def _joints(summaries: Sequence[SessionSummary]) -> list[str]:
    seen = {j for s in summaries for j in s.range_of_motion}
    return [j for j in JOINTS if j in seen] + sorted(seen - set(JOINTS))


def _value(mapping: dict[str, float] | None, joint: str, scale: float = 1.0) -> float:
    value = (mapping or {}).get(joint, math.nan)
    return value * scale if math.isfinite(value) else math.nan


#: Table columns per joint: (CSV name suffix, Markdown title, SessionSummary field, scale).
_COLUMNS = (
    ("rom_deg", "range of motion (deg)", "range_of_motion", 180.0 / math.pi),
    ("rms_error_deg", "tracking RMS (deg)", "rms_error", 180.0 / math.pi),
    ("patient_share_pct", "patient share (%)", "participation", 100.0),
    ("assist_kp", "assist kp (N·m/rad)", "assistance", 1.0),
)


def _rows(summaries: Sequence[SessionSummary], joints: Sequence[str]
          ) -> tuple[list[str], list[list[object]]]:
    header = ["session", "start_utc", "source", "patient", "duration_s", "repetitions"]
    header += [f"{j}_{suffix}" for suffix, *_ in _COLUMNS for j in joints]
    header += ["warnings", "faults"]
    rows = []
    for i, s in enumerate(summaries, 1):
        row: list[object] = [i, s.start.isoformat(timespec="seconds").replace("+00:00", "Z"),
                             s.source, s.patient_id, s.duration, s.repetitions]
        row += [_value(getattr(s, attr), j, scale) for _, _, attr, scale in _COLUMNS
                for j in joints]
        rows.append([*row, s.warnings, s.faults])
    return header, rows


def write_csv(summaries: Sequence[SessionSummary], path: Path) -> Path:
    """One row per session, in time order; empty cells where not recorded."""
    header, rows = _rows(summaries, _joints(summaries))
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for row in rows:
            writer.writerow(["" if isinstance(v, float) and not math.isfinite(v)
                             else f"{v:.6g}" if isinstance(v, float) else v for v in row])
    return path


def _cell(value: object, digits: int) -> str:
    if isinstance(value, float):
        return f"{value:.{digits}f}" if math.isfinite(value) else "n/a"
    return str(value)


def markdown(summaries: Sequence[SessionSummary], plot: Path | None) -> str:
    """The progress table with its definitions."""
    joints = _joints(summaries)
    _, rows = _rows(summaries, joints)
    titles = ["#", "recorded (UTC)", "session", "duration (s)", "repetitions"]
    titles += [f"{j} {title}" for _, title, *_ in _COLUMNS for j in joints]
    titles += ["warnings", "faults"]
    digits = [0, 0, 0, 1, 0] + [d for d in (1, 2, 1, 1) for _ in joints] + [0, 0]
    lines = [
        "# Progress across sessions",
        "",
        f"- patient: {summaries[0].patient_id}; {len(summaries)} sessions, "
        f"{summaries[0].start:%Y-%m-%d %H:%M} to {summaries[-1].start:%Y-%m-%d %H:%M} UTC",
        "- range of motion: max − min of the measured slave angle in a repetition (a cycle "
        "between successive upward crossings of the master knee's mean); tracking RMS: the RMS "
        "of slave − master in a repetition; both the median over the session's repetitions",
        "- patient share: the patient's share of the positive work on the joint over all "
        "repetitions (from /slave/patient_effort; n/a: not recorded); assist kp: the mean "
        "assist_kp of the controller's diagnostics (n/a: never in assist mode)",
        "- warnings: statuses entering WARN; faults: entering ERROR or STALE, and e-stops",
        "",
        "| " + " | ".join(titles) + " |",
        "|---:|---|---|" + "---:|" * (len(titles) - 3),
    ]
    for row in rows:
        cells = [row[0], row[1], f"`{row[2]}`", *row[4:]]  # the patient is in the header
        lines.append("| " + " | ".join(_cell(v, d) for v, d in zip(cells, digits, strict=True))
                     + " |")
    if plot is not None:
        lines += ["", f"![Progress across sessions]({plot.name})"]
    return "\n".join(lines) + "\n"


def plot_progress(summaries: Sequence[SessionSummary], path: Path) -> Path:
    """Range of motion, tracking RMS, patient share, assistance and faults over time."""
    joints = _joints(summaries)
    times = [s.start.replace(tzinfo=None) for s in summaries]
    fig, axes = plt.subplots(5, 1, figsize=(10, 12.5), sharex=True)
    fig.suptitle(f"Progress of patient {summaries[0].patient_id} ({len(summaries)} sessions)")
    for ax, (_, title, attr, scale) in zip(axes, _COLUMNS, strict=False):
        drawn = False
        for joint in joints:
            values = [_value(getattr(s, attr), joint, scale) for s in summaries]
            if any(math.isfinite(v) for v in values):
                ax.plot(times, values, "o-", label=joint)
                drawn = True
        if drawn:
            ax.legend(**LEGEND)
        else:
            empty_panel(ax, "not recorded")
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
    axes[2].set_ylim(0, 100)
    ax = axes[4]
    ax.plot(times, [s.faults for s in summaries], "s-", color="#d62728", label="faults")
    ax.plot(times, [s.warnings for s in summaries], "^-", color="#f0a202", label="warnings")
    ax.set_ylabel("events per session")
    ax.set_ylim(bottom=0)
    ax.legend(**LEGEND)
    ax.grid(alpha=0.3)
    ax.set_xlabel("recording time (UTC)")
    fig.autofmt_xdate()
    return save_figure(fig, path)


def make_progress(paths: Iterable[str | Path], out_dir: str | Path, *,
                  saturation_margin: float = 0.01) -> ProgressReport:
    """Read the sessions, write progress.md, progress.csv and progress.png into `out_dir`."""
    summaries = load_progress(paths, saturation_margin=saturation_margin)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plot = plot_progress(summaries, out / "progress.png")
    table = write_csv(summaries, out / "progress.csv")
    md = out / "progress.md"
    md.write_text(markdown(summaries, plot), encoding="utf-8")
    return ProgressReport(summaries, md, table, plot)
