"""`exo_report`: plots and a Markdown report of a recorded session bag.

    exo_report BAG --out DIR [--saturation-margin 0.01] [--recover]

Reads any rosbag2 bag (``exo_record``'s, ``ros2 bag record``'s, MCAP or sqlite3) with rosbags
and writes into DIR: ``angles.png``, ``tracking_error.png``, ``torques.png``,
``diagnostics.png`` (with ``participation.png`` and ``assistance.png`` when recorded),
``report.md`` and ``metrics.json``. ``--recover`` first finishes a bag whose
recorder was killed (same as ``exo_record --recover BAG``). Errors exit with status 2 and one
line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from exo_ros.recording.plots import fmt


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="exo_report",
                                description="Plots and metrics of a recorded session bag.")
    p.add_argument("bag", type=Path, help="bag directory (or a single .mcap/.db3 file)")
    p.add_argument("--out", type=Path, required=True, help="folder for the PNGs and report.md")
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
    try:
        if args.recover:
            print(recover_bag(args.bag).summary())
        report = make_report(args.bag, args.out, saturation_margin=args.saturation_margin)
    except (BagReadError, RecoveryError, OSError) as exc:
        print(f"exo_report: {exc}", file=sys.stderr)
        return 2
    m = report.metrics
    print(f"{args.bag}: {m.duration:.1f} s, {len(m.events)} events, limits: {m.limits_source}")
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


if __name__ == "__main__":
    raise SystemExit(main())
