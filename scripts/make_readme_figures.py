"""Regenerate the README's pictures of the patient-in-the-loop features from real sessions.

Runs simulated sessions with `exo_sim` (every node, real CAN frames on a virtual bus), then
`exo_report --progress` over them and `exo_model identify` on a slow-sweep session against a
plant 20 % heavier than the model, and copies the report figures to docs/images/. DDS sends
multicast, so run it inside a network namespace:

    scripts/in-netns.sh python scripts/make_readme_figures.py        # ~5 min
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IMAGES = ROOT / "docs" / "images"

#: (name, exo_sim arguments, {report figure: README picture})
SESSIONS = (
    ("participation", ["--patient-effort", "sine:6,1.5:0.5", "--duration", "14"],
     {"participation.png": "participation.png"}),
    ("assist", ["--mode", "assist", "--duration", "40"],
     {"assistance.png": "assistance.png"}),
    ("mirror", ["--mode", "mirror_gait", "--exercise", "gait_like", "--duration", "40"],
     {"angles.png": "mirror_gait.png"}),
)


#: The synthetic weeks of the progress picture: (knee amplitude rad, tracking offset rad,
#: patient share, assist kp N·m/rad): range up, error down, participation up, assistance down.
PROGRESS_WEEKS = ((0.20, 0.05, 0.15, 34.0), (0.26, 0.035, 0.3, 26.0), (0.32, 0.025, 0.45, 18.0),
                  (0.38, 0.015, 0.6, 11.0))
PROGRESS_T0 = 1_796_000_000 * 10**9  # a Monday morning in 2026 (ns)


def run(argv: list[str], log: Path) -> None:
    """Run one command, its output in `log`; stop with that output if it fails."""
    with log.open("w") as out:
        rc = subprocess.run(argv, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT).returncode
    if rc != 0:
        sys.exit(f"{' '.join(argv)} failed ({rc}):\n{log.read_text()[-3000:]}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=Path, help="keep the sessions in this directory")
    parser.add_argument("--only", default="sessions,progress,identify",
                        help="comma-separated subset of sessions, progress, identify")
    args = parser.parse_args()
    only = set(args.only.split(","))
    work = args.keep or Path(tempfile.mkdtemp(prefix="exo_readme_"))
    work.mkdir(parents=True, exist_ok=True)
    IMAGES.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    for name, extra, figures in SESSIONS if "sessions" in only else ():
        out = work / name
        print(f"exo_sim {' '.join(extra)}", flush=True)
        run([py, "-m", "exo_ros.cli.exo_sim", *extra, "--quiet", "--out", str(out)],
            work / f"{name}.log")
        for figure, picture in figures.items():
            shutil.copyfile(out / figure, IMAGES / picture)
    if "progress" in only:
        progress(work)
    if "identify" in only:
        identify(work)
    print(f"pictures in {IMAGES}; sessions in {work}")
    return 0


def progress(work: Path) -> None:
    """The progress picture."""
    # Progress: four weekly sessions built with a known trend (exo_ros.recording.synthetic):
    # a real patient's weeks cannot be simulated honestly yet (the simulated patient does not
    # learn), and the picture is about what the table shows.
    from exo_ros.recording.synthetic import exercise_session, write_bag

    patient = (ROOT / "config" / "patients" / "subject2_65kg_170cm.yaml").read_text()
    weeks = []
    for week, (amplitude, offset, share, kp) in enumerate(PROGRESS_WEEKS):
        bag = work / f"week{week + 1}" / "bag"
        shutil.rmtree(bag, ignore_errors=True)
        write_bag(bag, exercise_session(
            PROGRESS_T0 + week * 7 * 86_400 * 10**9, duration=20.0, rate=100.0,
            amplitude={"knee": amplitude, "ankle": amplitude / 2}, tracking_offset=offset,
            share=share, faults=max(0, 2 - week), assist_kp={"knee": kp, "ankle": kp / 4}),
            custom_data={"exo_ros.patient_yaml": patient})
        weeks.append(str(bag.parent))
    print("exo_report --progress", flush=True)
    run([sys.executable, "-m", "exo_ros.cli.exo_report", "--progress", *weeks,
         "--out", str(work / "progress")], work / "progress.log")
    shutil.copyfile(work / "progress" / "progress.png", IMAGES / "progress.png")


def identify(work: Path) -> None:
    """The identification table against a plant 20 % heavier than the model."""
    py = sys.executable
    print("exo_sim identify_slow_sweeps (plant 20 % heavier) + exo_model identify", flush=True)
    sweeps = work / "identify"
    run([py, "-m", "exo_ros.cli.exo_sim", "--exercise", "identify_slow_sweeps",
         "--plant-mass-scale", "1.2", "--duration", "32", "--quiet", "--out", str(sweeps)],
        work / "identify_session.log")
    run([py, "-m", "exo_ros.cli.exo_model", "identify", str(sweeps / "bag"),
         "--out", str(work / "identified.yaml")], work / "identify.log")
    text = (work / "identify.log").read_text().replace(str(sweeps), "S").replace(
        f"{work}/", "")
    (IMAGES / "identify.txt").write_text(text)  # no machine paths in the repository


if __name__ == "__main__":
    sys.exit(main())
