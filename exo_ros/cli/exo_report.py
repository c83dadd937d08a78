"""`exo_report`: plots and a Markdown report of a recorded session bag, or of the progress
across several sessions of one patient.

    exo_report BAG --out DIR [--saturation-margin 0.01] [--recover]
    exo_report --progress SESSION... --out DIR

Reads any rosbag2 bag (``exo_record``'s, ``ros2 bag record``'s, MCAP or sqlite3) with rosbags
and writes into DIR: ``angles.png``, ``tracking_error.png``, ``torques.png``,
``diagnostics.png`` (with ``participation.png`` and ``assistance.png`` when recorded),
``report.md`` and ``metrics.json``. ``--recover`` first finishes a bag whose recorder was killed
(same as ``exo_record --recover BAG``). ``--progress`` reads several sessions (exo_sim output
folders or bags) of one patient and writes ``progress.md``, ``progress.csv`` and
``progress.png``, the sessions in recording order. Errors exit with status 2 and one line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from exo_ros.recording.plots import fmt


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="exo_report",
                                description="Plots and metrics of a recorded session bag.")
    p.add_argument("bag", type=Path, nargs="+",
                   help="bag directory (or a single .mcap/.db3 file); with --progress, several "
                        "session folders (exo_sim --out) or bags")
    p.add_argument("--out", type=Path, required=True, help="folder for the PNGs and report.md")
    p.add_argument("--progress", action="store_true",
                   help="progress across the sessions of one patient: table and plots over time")
    p.add_argument("--saturation-margin", type=float, default=0.01,
                   help="|τ| within this fraction of the limit counts as saturated")
    p.add_argument("--recover", action="store_true",
                   help="first rebuild the index of a bag whose recorder was killed")
    return p


def main(argv: list[str] | None = None) -> int:
    """`exo_report` / `ros2 run exo_ros exo_report`."""
    args = _parser().parse_args(argv)
    from exo_ros.recording.recover import RecoveryError, recover_bag
    from exo_ros.recording.report import make_report
    from exo_ros.recording.session import BagReadError

    if not 0.0 <= args.saturation_margin < 1.0:
        print("exo_report: --saturation-margin must be in [0, 1)", file=sys.stderr)
        return 2
    if args.progress:
        if args.recover:
            print("exo_report: --recover works on one bag: recover it first, then --progress",
                  file=sys.stderr)
            return 2
        return _progress(args)
    if len(args.bag) != 1:
        print(f"exo_report: one bag at a time ({len(args.bag)} given); several sessions of one "
              "patient: exo_report --progress", file=sys.stderr)
        return 2
    bag = args.bag[0]
    try:
        if args.recover:
            print(recover_bag(bag).summary())
        report = make_report(bag, args.out, saturation_margin=args.saturation_margin)
    except (BagReadError, RecoveryError, OSError) as exc:
        print(f"exo_report: {exc}", file=sys.stderr)
        return 2
    m = report.metrics
    print(f"{bag}: {m.duration:.1f} s, {len(m.events)} events, limits: {m.limits_source}")
    for j in m.joints.values():
        print(f"  {j.joint}: RMS error {fmt(j.following_rms_error_deg, 2)} deg while "
              f"following ({fmt(j.rms_error_deg, 2)} deg over the session), max "
              f"{fmt(j.max_error_deg, 2)} deg, peak torque {fmt(j.peak_torque, 2)} N·m, "
              f"saturated {fmt(j.saturation_time, 2)} s")
    if m.participation is not None:
        shares = ", ".join(f"{j} {fmt(jp.all_repetitions.share, 1, 100.0)} %"
                           for j, jp in m.participation.joints.items())
        print(f"  participation (patient's share of the work, {len(m.repetitions)} "
              f"repetitions): {shares}")
    print(f"wrote {report.markdown}")
    return 0


def _progress(args: argparse.Namespace) -> int:
    """`exo_report --progress`: the sessions' table and plots over time."""
    from exo_ros.recording.progress import ProgressError, make_progress
    from exo_ros.recording.session import BagReadError

    try:
        report = make_progress(args.bag, args.out, saturation_margin=args.saturation_margin)
    except (BagReadError, ProgressError, OSError) as exc:
        print(f"exo_report: {exc}", file=sys.stderr)
        return 2
    first, last = report.sessions[0], report.sessions[-1]
    print(f"patient {first.patient_id}: {len(report.sessions)} sessions, "
          f"{first.start:%Y-%m-%d %H:%M} to {last.start:%Y-%m-%d %H:%M} UTC")
    print(f"wrote {report.markdown}, {report.csv.name}, {report.plot.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
