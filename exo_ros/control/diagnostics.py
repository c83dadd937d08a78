"""The controller's diagnostics as typed records, with their names and keys defined once.

`ControllerRuntime.statuses` returns `exo_ros.diagnostics.DiagRecord`s; the node turns each into a
diagnostic_msgs/DiagnosticStatus in one small function, `recording.metrics` reads bags by these
names and keys and `recording.synthetic` fakes them from here: no module spells a key itself,
and nothing reads the human message (`ControlKey.MASTER_STALE` says what "master data stale"
says, machine-readably).

No ROS here: the records and levels are `exo_ros.diagnostics`', shared with the driver.
"""

from __future__ import annotations

from typing import Final

from exo_ros.canbus.diagnostic_keys import BUS_RECORD
from exo_ros.diagnostics import DiagRecord, Level
from exo_ros.model.joint_space import JOINT_NAMES

__all__ = [
    "CONTROL_STATUS",
    "DRIVER_STATUS",
    "ESTOP_STATUS",
    "HARDWARE_ID",
    "MODEL_STATUS",
    "TORQUE_STATUS",
    "ControlKey",
    "DiagRecord",
    "Level",
    "assist_kp_key",
    "control_record",
    "flag",
]

HARDWARE_ID: Final = "exo_controller"
#: The controller's statuses on /diagnostics.
CONTROL_STATUS: Final = "exo_controller: control"
TORQUE_STATUS: Final = "exo_controller: torque"
MODEL_STATUS: Final = "exo_controller: model"
ESTOP_STATUS: Final = "exo_controller: e-stop"
#: The driver's status the controller follows (its values `BusKey.STATE` and `BusKey.FAULT`).
DRIVER_STATUS: Final = BUS_RECORD


class ControlKey:
    """The keys of the "exo_controller: control" status's values."""

    MODE: Final = "mode"  # the mode in effect (off | gravity | follow | hold | assist | ...)
    REQUESTED_MODE: Final = "requested_mode"
    STOP: Final = "stop"  # none | immediate | controlled
    APPLIED_KP: Final = "applied_kp"
    APPLIED_KD: Final = "applied_kd"
    #: FOLLOW's tracking integral (knee, ankle), N·m: what the device adds beyond its model
    #: (a lasting value of one sign: the patient file's gravity is off).
    INTEGRAL_NM: Final = "integral_nm"
    PERIOD_ESTIMATE_MS: Final = "period_estimate_ms"
    FAULTS: Final = "faults"
    WARNINGS: Final = "warnings"  # SafetyWarning names, e.g. MASTER_TIMEOUT
    RAMP: Final = "ramp"  # "1.00": full torque
    ENGAGE: Final = "engage"  # "1.00": the reference is the master's; n/a outside tracking
    RATE_HZ: Final = "rate_hz"
    MAX_PERIOD_MS: Final = "max_period_ms"
    MASTER_AGE_MS: Final = "master_age_ms"
    SLAVE_AGE_MS: Final = "slave_age_ms"
    ESTOP: Final = "estop"
    #: "true" while the master's data is stale (the fallback is on for its age, not for a
    #: refusal): the machine-readable form of the message "master data stale".
    MASTER_STALE: Final = "master_stale"
    MASTER_REFUSED: Final = "master_refused"
    MASTER_REFUSED_BECAUSE: Final = "master_refused_because"
    MASTER_PUBLISHERS: Final = "master_publishers"
    SLAVE_REFUSED_STAMPS: Final = "slave_refused_stamps"
    DRIVER: Final = "driver"
    MASTER_AGE_AT_USE_P50_MS: Final = "master_age_at_use_p50_ms"
    MASTER_AGE_AT_USE_P99_MS: Final = "master_age_at_use_p99_ms"
    MASTER_AGE_AT_USE_MAX_MS: Final = "master_age_at_use_max_ms"
    MASTER_AGE_AT_USE_TICKS: Final = "master_age_at_use_ticks"
    GAIT_PERIOD_S: Final = "gait_period_s"
    GAIT_AMPLITUDE_DEG: Final = "gait_amplitude_deg"
    GAIT_REGULAR: Final = "gait_regular"
    GAIT_IRREGULAR_BECAUSE: Final = "gait_irregular_because"
    #: Prefix of `assist_kp.<joint>` (assist mode only): the stiffness applied now, N·m/rad.
    ASSIST_KP_PREFIX: Final = "assist_kp."
    #: The three master-age-at-use percentiles, p50 / p99 / max (ms).
    MASTER_AGE_AT_USE: Final = (MASTER_AGE_AT_USE_P50_MS, MASTER_AGE_AT_USE_P99_MS,
                                MASTER_AGE_AT_USE_MAX_MS)


def assist_kp_key(joint: str) -> str:
    """`assist_kp.<joint>`; ValueError for a joint the controller does not have."""
    if joint not in JOINT_NAMES:
        raise ValueError(f"assist_kp_key: no joint {joint!r} (knee | ankle)")
    return ControlKey.ASSIST_KP_PREFIX + joint


def flag(value: bool) -> str:
    """A boolean value as the statuses write it ("true" / "false")."""
    return "true" if value else "false"


def control_record(name: str, level: Level, message: str,
                   values: tuple[tuple[str, str], ...] = ()) -> DiagRecord:
    """One status of the controller's (hardware id `exo_controller`), values in order."""
    return DiagRecord(level, name, message, HARDWARE_ID, values)
