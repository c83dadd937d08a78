"""The driver's diagnostic vocabulary: its records' names and their keys, defined once.

`canbus.supervisor` builds the records with them; `control` (which follows the bus record's
state and fault) and `recording` (which reads and fakes bags) import them from here, below all
three, so no module spells "can_driver: bus" or one of its keys itself. No ROS, no I/O.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["BUS_RECORD", "ENABLED_STATE", "ESTOP_RECORD", "FAULT_NONE", "BusKey", "MotorKey",
           "motor_record"]

#: The records' names on /diagnostics (exo_controller follows the bus record's state and fault).
BUS_RECORD = "can_driver: bus"
ESTOP_RECORD = "can_driver: e-stop"


class BusKey(StrEnum):
    """The keys of the "can_driver: bus" record (read by recording/ and the tests)."""

    STATE = "state"
    FAULT = "fault"
    BUS_LOAD = "bus_load"
    CYCLE_RATE_HZ = "cycle_rate_hz"
    MAX_CYCLE_PERIOD_MS = "max_cycle_period_ms"
    FOREIGN_FRAMES = "foreign_frames"
    REJECTED_COMMANDS = "rejected_commands"
    NONFINITE_COMMANDS = "nonfinite_commands"
    UNKNOWN_JOINTS = "unknown_joints"
    COMMAND_TIMEOUTS = "command_timeouts"
    STALE_COMMANDS = "stale_commands"
    SEND_ERRORS = "send_errors"
    EXIT_RETRIES_EXHAUSTED = "exit_retries_exhausted"
    COMMAND_PUBLISHERS = "command_publishers"
    STOPPING = "stopping"
    ESTOP = "estop"


class MotorKey(StrEnum):
    """The keys of each "can_driver: <joint> motor" record."""

    TEMPERATURE_C = "temperature_c"
    TEMPERATURE_LOST_REPLIES = "temperature_lost_replies"
    ERROR_CODE = "error_code"
    REPLY_AGE_MS = "reply_age_ms"
    FRAMES_SENT = "frames_sent"
    FRAMES_RECEIVED = "frames_received"
    REPLIES_MISSED = "replies_missed"
    COMMANDS_CLAMPED = "commands_clamped"
    RANGE_CUTS = "range_cuts"
    V3_SPEED_UNIT_VERIFIED = "v3_speed_unit_verified"
    DERATE = "derate"
    EXIT_OWED = "exit_owed"
    POSITION = "position"
    EFFORT = "effort"


def motor_record(joint: str) -> str:
    """The name of a joint's motor record."""
    return f"can_driver: {joint} motor"


#: `BusKey.FAULT`'s value while no fault is latched.
FAULT_NONE = "none"
#: `BusKey.STATE`'s value while the driver applies torque (`canbus.driver.DriverState.ENABLED`'s
#: value, which control may not import: a test holds the two equal).
ENABLED_STATE = "enabled"
