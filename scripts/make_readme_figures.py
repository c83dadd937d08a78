"""Regenerate the README's pictures of the patient-in-the-loop features from real sessions.

Runs simulated sessions with `exo_sim` (every node, real CAN frames on a virtual bus), then
`exo_report --progress` over them and `exo_model identify` on a slow-sweep session against a
plant 20 % heavier than the model, and copies the report figures to docs/images/; `frequency`:
the `chirp` exercise in the ROS-free closed loop with and without the feedforward, their
frequency responses (each from its bag, as the report computes it) in one Bode figure;
`tracking`: the README's tracking table (RMS while following, the PD law alone, with the
feedforward, with the feedforward and the tracking integral), printed. DDS sends multicast, so
run it inside a network namespace:

    scripts/in-netns.sh python scripts/make_readme_figures.py        # ~8 min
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
    parser.add_argument("--only", default="sessions,progress,identify,frequency,tracking",
                        help="comma-separated subset of sessions, progress, identify, "
                             "frequency, tracking")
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
    if "frequency" in only:
        frequency(work)
    if "tracking" in only:
        tracking()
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


def frequency(work: Path) -> None:
    """The default gains' frequency response with and without the feedforward.

    From the ROS-free closed loop of test/tracking_sim.py (the controller's core at 500 Hz, the
    leg's physics at 1 kHz, the master read through its encoders) on the `chirp` exercise, not
    from exo_sim: a loaded host slows exo_sim's loops (and with them the response), the figure
    is about the control law. Each run is written into a bag and read back through the
    report's own `compute_metrics`; `exo_sim --exercise chirp --duration 66` puts the same
    section into a real session's report.
    """
    sys.path.insert(0, str(ROOT / "test"))
    from tracking_sim import exercise, track

    from exo_ros.recording.metrics import compute_metrics
    from exo_ros.recording.plots import plot_bode
    from exo_ros.recording.session import load_session
    from exo_ros.recording.synthetic import joint_state, write_bag

    curves = {}
    names = ["knee", "ankle"]
    for label, feedforward in (("PD + feedforward (default)", True), ("PD only", False)):
        print(f"closed loop, chirp, feedforward {feedforward}", flush=True)
        run_ = track(exercise("chirp"), feedforward=feedforward, master="can", duration=66.0,
                     settle=4.0)
        entries = []
        for (t, q, qd, _tau, _result), (qm, vm) in zip(run_.loop.trace, run_.published,
                                                      strict=True):
            if t < 4.0:  # the engagement from rest: not the law's response
                continue
            ns = PROGRESS_T0 + round(t * 1e9)
            entries.append(("/master/joint_states", ns, joint_state(ns, names, qm, vm)))
            entries.append(("/slave/joint_states", ns + 100_000, joint_state(ns, names, q, qd)))
        bag = work / ("chirp_ff" if feedforward else "chirp_pd")
        shutil.rmtree(bag, ignore_errors=True)
        write_bag(bag, entries)
        curves[label] = compute_metrics(load_session(bag)).frequency_response
    plot_bode(curves, IMAGES / "frequency_response.png",
              "Frequency response, default gains (65 kg patient, 500 Hz, encoder master): "
              "slave / master")


#: The tracking table's rows: (exercise, master, plant mass scale, label, (duration, settle) s,
#: goal) as test/test_control_tracking.py runs and asserts them.
TRACKING_ROWS = (
    ("knee_sine_20deg_0p5hz", "exact", 1.0, "knee_sine_20deg_0p5hz", (9.0, 5.0),
     "≤ 0.5 / ≤ 0.3"),
    ("knee_sine_20deg_0p5hz", "can", 1.0, "knee_sine_20deg_0p5hz", (9.0, 5.0), "≤ 0.5 / ≤ 0.3"),
    ("gait_like", "exact", 1.0, "gait_like", (15.0, 10.0), "≤ 0.8 / ≤ 0.3"),
    ("gait_like", "can", 1.0, "gait_like", (15.0, 10.0), "≤ 0.8 / ≤ 0.3"),
    ("knee_sine_20deg_0p5hz", "can", 1.2, "knee_sine, plant 20 % heavier", (9.0, 5.0),
     "≤ 1 / ≤ 1"),
)


def tracking() -> None:
    """The README's tracking table from the ROS-free closed loop of test/tracking_sim.py (the
    controller's core at 500 Hz, default gains, 65 kg patient): RMS while following, knee /
    ankle (deg), for the PD law alone, with the feedforward, and with the feedforward and the
    tracking integral as exo_controller's parameter table sets them (the default); then the
    knee's torque ripple (N·m RMS) of the encoder master on the default exercise.
    """
    sys.path.insert(0, str(ROOT / "test"))
    from core_harness import default_values
    from tracking_sim import exercise, track

    from exo_ros.control.runtime import integral_settings_from

    integral = integral_settings_from(default_values())
    laws = (("PD only", False, None), ("feedforward", True, None),
            ("feedforward + integral (default)", True, integral))
    print("| exercise | master | " + " | ".join(label for label, _, _ in laws) + " | goal |")
    print("|---|---|" + "---|" * len(laws) + "---|")
    ripple = {}
    for name, master, mass_scale, label, (duration, settle), goal in TRACKING_ROWS:
        cells = []
        for law, feedforward, settings in laws:
            r = track(exercise(name), feedforward=feedforward, master=master,
                      mass_scale=mass_scale, duration=duration, settle=settle,
                      integral=settings)
            cells.append(f"{r.rms_deg[0]:.2f} / {r.rms_deg[1]:.2f}" + (" (fault)" if r.faulted
                                                                      else ""))
            if (name, master, mass_scale) == ("knee_sine_20deg_0p5hz", "can", 1.0):
                ripple[law] = r.ripple[0]
        shown = "encoder" if master == "can" else master
        print(f"| {label} | {shown} | " + " | ".join(cells) + f" | {goal} |", flush=True)
    print("knee torque ripple, N·m RMS (encoder master, default exercise): "
          + ", ".join(f"{law} {value:.2f}" for law, value in ripple.items()))


if __name__ == "__main__":
    sys.exit(main())
