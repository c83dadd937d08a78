"""The patients directory: one patient file per patient, their sessions beside them.

    DIR/subject1.yaml                      a patient file (the nodes' --params-file)
    DIR/sessions/<patient id>/<date-time>/ one session: bag/, report.md, metrics.json, plots

The console only reads patient files: limits are changed in the file, never from the page.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from exo_ros.device import config_path
from exo_ros.patient import Patient, load_patient_file
from exo_ros.schema import ConfigError

SESSIONS = "sessions"


@dataclass(frozen=True, slots=True)
class PatientEntry:
    """One patient file as the page lists it; `error` is the file's one-line reason when it
    does not validate (listed, but no session can start with it).
    """

    key: str  # the file's stem: what a start request names
    path: Path
    id: str = ""
    mass_kg: float = math.nan
    height_m: float = math.nan
    side: str = ""
    limits: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    error: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON for the page (angles in degrees, as a therapist reads them)."""
        return {"key": self.key, "id": self.id, "mass_kg": self.mass_kg,
                "height_m": self.height_m, "side": self.side, "error": self.error,
                "limits": {j: dict(v) for j, v in self.limits.items()}}


def _limits_deg(patient: Patient) -> dict[str, dict[str, float]]:
    return {joint: {"min_deg": round(math.degrees(lim.min_position), 1),
                    "max_deg": round(math.degrees(lim.max_position), 1),
                    "max_velocity": lim.max_velocity, "max_effort": lim.max_effort}
            for joint, lim in patient.limits.items()}


def list_patients(directory: Path, torque_limits: Mapping[str, float] | None = None
                  ) -> list[PatientEntry]:
    """Every ``*.yaml`` directly in `directory`, sorted by file name, each validated as the
    nodes validate it (`torque_limits`: the device's, per joint).
    """
    out = []
    for path in sorted(directory.glob("*.yaml")):
        try:
            p = load_patient_file(path, torque_limits)
        except ConfigError as exc:
            out.append(PatientEntry(path.stem, path, error=str(exc)))
            continue
        out.append(PatientEntry(path.stem, path, p.id, p.mass_kg, p.height_m, p.side,
                                _limits_deg(p)))
    return out


def find_patient(entries: list[PatientEntry], key: object) -> PatientEntry:
    """The entry named `key`; ConfigError with the reason for an unknown or invalid one."""
    for entry in entries:
        if entry.key == key:
            if entry.error:
                raise ConfigError(f"patient {key}: {entry.error}")
            return entry
    raise ConfigError(f"patient {key!r}: no such patient file in the patients directory")


def sessions_of(directory: Path, patient_id: str) -> list[Path]:
    """The patient's finished sessions (folders with a bag), oldest first."""
    root = directory / SESSIONS / patient_id
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if (p / "bag").is_dir())


def new_session_dir(directory: Path, patient_id: str, now: datetime) -> Path:
    """A fresh folder for a session of `patient_id` started at `now` (not created here; a
    suffix keeps two starts in the same second apart).
    """
    root = directory / SESSIONS / patient_id
    stem = now.strftime("%Y%m%d-%H%M%S")
    candidate, n = root / stem, 1
    while candidate.exists():
        n += 1
        candidate = root / f"{stem}-{n}"
    return candidate


def patients_dir(arg: Path | None) -> Path:
    """The patients directory; the default one starts with the shipped example patients."""
    if arg is not None:
        if not arg.is_dir():
            raise ConfigError(f"--patients {arg}: no such directory")
        return arg
    path = Path("patients")
    if not path.exists():
        path.mkdir()
        shipped = Path(config_path("patients/subject1_90kg_190cm.yaml")).parent
        for f in sorted(shipped.glob("*.yaml")):
            (path / f.name).write_text(f.read_text(encoding="utf-8"), encoding="utf-8")
    return path
