"""What the page may ask for, validated like the nodes' parameters before anything moves.

A start request names a patient file, an exercise, a range-of-motion scale, a mode and (assist
mode) an assistance level; nothing else. Keys that would change limits, gains or the patient
model are refused by name: those are changed in the patient file, never from the page. A bad
value is refused with the reason the node itself would give (the same range, the same
exercise-against-limits check that master_leg runs at start).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo_ros.console.patients import PatientEntry, find_patient
from exo_ros.master.trajectory import check_limits, load_exercises
from exo_ros.patient import load_patient_file
from exo_ros.schema import ConfigError

#: The controller modes a session can run in from the page.
MODES = ("follow", "assist", "gravity", "mirror_gait")
#: master_leg's `rom_scale` range (its parameter table).
ROM_SCALE_RANGE = (0.0, 1.0)
#: Assistance levels of assist mode → `assist.error_gain` (1/(rad·s)) the controller gets:
#: how fast guidance grows while the patient lags (the gains' bounds stay the file's).
ASSISTANCE = {"low": 1.43, "normal": 2.86, "high": 5.72}  # normal: the controller's default
ALLOWED_KEYS = frozenset({"patient", "exercise", "rom_scale", "mode", "assistance"})


class RequestError(ConfigError):
    """A request the console refuses; the message is shown on the page as it is."""


@dataclass(frozen=True, slots=True)
class StartRequest:
    """A validated session start."""

    patient: PatientEntry
    exercise: str
    rom_scale: float
    mode: str
    assistance: str

    def describe(self) -> str:
        """One line for the log and the session's events."""
        extra = f", assistance {self.assistance}" if self.mode == "assist" else ""
        return (f"patient {self.patient.id}, exercise {self.exercise}, rom_scale "
                f"{self.rom_scale:g}, mode {self.mode}{extra}")


def validate_start(body: Any, patients: list[PatientEntry], exercises_file: Path,
                   torque_limits: Mapping[str, float] | None = None) -> StartRequest:
    """A StartRequest from the page's JSON body, or RequestError naming the field and why."""
    if not isinstance(body, Mapping):
        raise RequestError("the request must be a JSON object")
    unknown = sorted(set(body) - ALLOWED_KEYS)
    if unknown:
        raise RequestError(f"{', '.join(unknown)}: not accepted from the console (limits, gains "
                           "and the patient model are changed in the patient file)")
    try:
        entry = find_patient(patients, body.get("patient"))
    except ConfigError as exc:
        raise RequestError(str(exc)) from None
    mode = body.get("mode", "follow")
    if mode not in MODES:
        raise RequestError(f"mode {mode!r}: must be one of {', '.join(MODES)}")
    rom = body.get("rom_scale", 1.0)
    lo, hi = ROM_SCALE_RANGE
    if isinstance(rom, bool) or not isinstance(rom, int | float) or not math.isfinite(rom):
        raise RequestError(f"rom_scale {rom!r}: must be a number in [{lo:g}, {hi:g}]")
    if not lo <= rom <= hi:
        raise RequestError(f"rom_scale {rom:g} outside the allowed range [{lo:g}, {hi:g}]")
    assistance = body.get("assistance", "normal")
    if assistance not in ASSISTANCE:
        raise RequestError(f"assistance {assistance!r}: must be one of "
                           f"{', '.join(ASSISTANCE)}")
    name = body.get("exercise")
    try:
        exercises = load_exercises(exercises_file)
        if name not in exercises:
            raise RequestError(f"exercise {name!r}: not in {exercises_file.name} "
                               f"({', '.join(sorted(exercises))})")
        patient = load_patient_file(entry.path, torque_limits)
        check_limits(exercises[name].scaled(float(rom), (0.0, 0.0)), patient.limits,
                     f"patient {entry.id}")
    except RequestError:
        raise
    except ConfigError as exc:
        raise RequestError(str(exc)) from None
    return StartRequest(entry, str(name), float(rom), str(mode), str(assistance))
