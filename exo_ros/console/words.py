"""Plain-language status and fault texts for the therapist (the README's fault tables).

The controller's "exo_controller: control" status and the driver's "can_driver: bus" and
motor statuses carry codes (TRACKING, REPLY_TIMEOUT, "hot: torque derated to 50%"); the page
shows what happened and what to do next instead. Pure functions of the statuses' text.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

CONTROL_STATUS = "exo_controller: control"
MODEL_STATUS = "exo_controller: model"
BUS_STATUS = "can_driver: bus"
MOTOR_PREFIX = "can_driver: "
MOTOR_SUFFIX = " motor"
#: A status older than this is no longer the node's word (its node is gone or silent), s.
STATUS_STALE_S = 3.0
#: Diagnostic levels (diagnostic_msgs/DiagnosticStatus).
OK, WARN, ERROR, STALE = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class StatusView:
    """One diagnostic status as last received: level, message, values, receive time (s)."""

    level: int
    message: str
    values: Mapping[str, str]
    received: float = 0.0

    def get(self, key: str, default: str = "") -> str:
        """A value by key ("" when the node did not send it)."""
        return self.values.get(key, default)


@dataclass(frozen=True, slots=True)
class FaultText:
    """A fault or warning in words: what happened, what to do next, how bad (WARN/ERROR)."""

    key: str  # stable identifier (the code it was made from), for the page and the tests
    level: int
    what: str
    next_step: str


#: The controller's latched faults (exo_ros.safety.layer.Fault names).
CONTROLLER_FAULTS: dict[str, tuple[str, str]] = {
    "ESTOP": ("The e-stop was pressed: the leg was lowered and the torque removed.",
              "When it is safe: release every e-stop, then Reset and re-enable the motors."),
    "TRACKING": ("The leg could not follow the master leg closely enough, so the device "
                 "lowered it.",
                 "Check that nothing blocks the leg and the patient is not resisting, then "
                 "Reset."),
    "RANGE": ("A joint is far outside its range of motion: the device's zero may be lost.",
              "Do not continue: have the device re-homed by a technician before the next "
              "session."),
    "NONFINITE": ("The controller received invalid numbers from the sensors.",
                  "Check the motors and their cables, then Reset; call a technician if it "
                  "repeats."),
    "STATE_LOST": ("The leg's sensors have been silent for more than a second.",
                   "Check the CAN cable and the motors' power, then Reset."),
    "STATE_SOURCE": ("Two programs report the leg's position, so the device cannot trust "
                     "either.",
                     "Close the extra program (a bag replay, a second driver), then Reset."),
}

#: The driver's latched faults (exo_ros.canbus.driver.DriverFault names).
DRIVER_FAULTS: dict[str, tuple[str, str]] = {
    "ESTOP": ("The e-stop was pressed: the motors lowered the leg and switched off.",
              "When it is safe: release every e-stop, then Reset and re-enable the motors."),
    "REPLY_TIMEOUT": ("A motor stopped replying: all motors were switched to zero torque.",
                      "Check the motor's power and CAN cable, then re-enable the motors."),
    "MOTOR_ERROR": ("A motor reported a fatal error (over-current or encoder): all motors "
                    "were switched off.",
                    "Note the error code, re-enable the motors; call a technician if it "
                    "repeats."),
    "OVER_TEMPERATURE": ("A motor overheated: all motors were switched off.",
                         "Let the motors cool (at least 15 minutes) before re-enabling."),
    "BUS_ERROR": ("The CAN bus could not send: all motors were switched to zero torque.",
                  "Check the CAN adapter and its cable, then re-enable the motors."),
    "COMMAND_SOURCE": ("Two programs are commanding the motors: they were switched to zero "
                       "torque.",
                       "Close the extra program, then Reset."),
    "V3_SPEED_UNIT": ("A motor's speed reading does not match its motion (a firmware "
                      "setting).",
                      "Have a technician fix the device file (v3_speed_unit) and restart."),
    "DRIVE_STATE": ("A drive left its enabled state or reported a fault: all motors were "
                    "switched to zero torque.",
                    "Check the drive's fault display, then re-enable the motors; call a "
                    "technician if it repeats."),
    "DRIVE_EMCY": ("A drive sent an emergency message: all motors were switched to zero "
                   "torque.",
                   "Note the drive's error, re-enable the motors; call a technician if it "
                   "repeats."),
    "DRIVE_LOST": ("A drive stopped answering or restarted: all motors were switched to zero "
                   "torque.",
                   "Check the drive's power and CAN cable, then re-enable the motors."),
}

_HOT = re.compile(r"hot: torque derated to (\d+)%")
_ERROR_CODE = re.compile(r"error code (\S+)")


def _motor_joint(name: str) -> str | None:
    if name.startswith(MOTOR_PREFIX) and name.endswith(MOTOR_SUFFIX):
        return name[len(MOTOR_PREFIX):-len(MOTOR_SUFFIX)]
    return None


def motor_text(joint: str, status: StatusView) -> FaultText | None:
    """A motor status ("can_driver: knee motor") in words; None when it is fine."""
    if status.level == OK:
        return None
    temperature = status.get("temperature_c", "n/a")
    msg = status.message
    key = f"motor.{joint}"
    if hot := _HOT.search(msg):
        return FaultText(key + ".hot", status.level,
                         f"The {joint} motor is hot ({temperature} °C): its torque is reduced "
                         f"to {hot.group(1)} %.",
                         "Give the patient and the motor a pause; continue with a gentler "
                         "exercise or a smaller range of motion.")
    if msg == "no reply":
        return FaultText(key + ".silent", status.level, f"The {joint} motor does not reply.",
                         "Check its power and CAN cable.")
    if code := _ERROR_CODE.search(msg):
        return FaultText(key + ".error", status.level,
                         f"The {joint} motor reports error code {code.group(1)}.",
                         "Note the code; re-enable the motors, and call a technician if it "
                         "repeats.")
    if "outward torque cut" in msg:
        return FaultText(key + ".range", status.level,
                         f"The {joint} is at the end of its range: torque pushing it further "
                         "is cut.",
                         "Check the patient's position; it clears by itself once the joint "
                         "moves back.")
    if "temperature" in msg:
        return FaultText(key + ".temperature", status.level,
                         f"The {joint} motor no longer reports its temperature: torque is "
                         "reduced.",
                         "Finish the session and have a technician check the motor.")
    return FaultText(key, status.level, f"The {joint} motor: {msg}.",
                     "Check the motor; call a technician if it repeats.")


def fault_texts(statuses: Mapping[str, StatusView], now: float,
                console_pressed: bool = False) -> list[FaultText]:
    """Every current fault and warning in words, the worst first.

    `statuses`: the latest status by name; one older than STATUS_STALE_S counts as its node
    gone. `console_pressed`: this console's STOP is pressed.
    """
    out: list[FaultText] = []
    control = statuses.get(CONTROL_STATUS)
    bus = statuses.get(BUS_STATUS)
    estop = console_pressed or any(
        s is not None and now - s.received < STATUS_STALE_S and s.get("estop") == "True"
        for s in (control, bus))
    if console_pressed:
        out.append(FaultText("estop.console", ERROR, "STOP was pressed on this console.",
                             "When it is safe: Release STOP, then Reset and re-enable the "
                             "motors (the steps below)."))
    elif estop:
        out.append(FaultText("estop", ERROR, "An e-stop is pressed (a button or another "
                             "console).", "Release it where it was pressed, then Reset."))
    bus_fresh = bus is not None and now - bus.received < STATUS_STALE_S
    # With the motors stopped (an e-stop's or a driver fault's) the driver sends no more
    # replies, so the controller's lost-data words are a consequence, not a second fault.
    motors_stopped = estop or (bus_fresh and bus is not None
                               and bus.get("fault", "none") != "none")
    if control is None or now - control.received >= STATUS_STALE_S:
        out.append(FaultText("controller.missing", ERROR, "No controller is running.",
                             "Start a session, or ask a technician to start the device."))
    else:
        faults = control.get("faults", "none")
        for name in faults.split("|") if faults != "none" else ():
            what, step = CONTROLLER_FAULTS.get(name, (f"Controller fault {name}.",
                                                      "Reset; call a technician if it "
                                                      "repeats."))
            if not (name == "ESTOP" and estop) and not (name == "STATE_LOST"
                                                        and motors_stopped):
                out.append(FaultText(f"controller.{name}", ERROR, what, step))
        if control.get("master_stale") == "true":
            out.append(FaultText("master.lost", WARN, "The master leg's signal is lost: the "
                                 "device holds the leg.", "Check the master leg's connection; "
                                 "following resumes by itself."))
        elif control.get("master_refused_because", "-") not in ("-", ""):
            out.append(FaultText("master.refused", WARN, "The master leg's signal is "
                                 f"implausible ({control.get('master_refused_because')}): the "
                                 "device holds the leg.", "Check the master leg; following "
                                 "resumes by itself."))
        if "slave data stale" in control.message and not motors_stopped:
            out.append(FaultText("slave.stale", ERROR, "The leg's sensors are late: torque is "
                                 "off until they are back.", "Wait a moment; check the CAN "
                                 "cable if it persists."))
    if bus is not None and now - bus.received < STATUS_STALE_S:
        fault = bus.get("fault", "none")
        if fault != "none" and not (fault == "ESTOP" and estop):
            what, step = DRIVER_FAULTS.get(fault, (f"Motor driver fault {fault}.",
                                                   "Re-enable the motors; call a technician "
                                                   "if it repeats."))
            out.append(FaultText(f"driver.{fault}", ERROR, what, step))
    for name, status in sorted(statuses.items()):
        joint = _motor_joint(name)
        if joint is not None and now - status.received < STATUS_STALE_S:
            text = motor_text(joint, status)
            if text is not None:
                out.append(text)
    model = statuses.get(MODEL_STATUS)
    if model is not None and model.level == WARN and now - model.received < STATUS_STALE_S:
        out.append(FaultText("model", WARN, "The patient's model does not match the measured "
                             "torque.", "Check the patient's mass and the device's added masses "
                             "in the patient file (a technician's change)."))
    return sorted(out, key=lambda f: -f.level)


def status_line(statuses: Mapping[str, StatusView], now: float,
                console_pressed: bool = False) -> str:
    """One plain-language line: what the device is doing now and why."""
    control = statuses.get(CONTROL_STATUS)
    bus = statuses.get(BUS_STATUS)
    fresh = [s for s in (control, bus) if s is not None and now - s.received < STATUS_STALE_S]
    if console_pressed or any(s.get("estop") == "True" for s in fresh):
        return "stopped: e-stop pressed"
    if control is None or control not in fresh:
        return "not running: no controller on the graph"
    faults = control.get("faults", "none")
    if faults != "none":
        return f"stopped: fault ({faults.replace('|', ', ').lower().replace('_', ' ')})"
    if bus is not None and bus in fresh and bus.get("fault", "none") != "none":
        what = DRIVER_FAULTS.get(bus.get("fault"), (bus.get("fault"), ""))[0]
        return f"stopped: motors off ({what.split(':')[0].rstrip('.').lower()})"
    if control.get("driver", "ok") != "ok":
        return f"waiting: motors not enabled ({control.get('driver')})"
    if control.get("stop") == "controlled":
        return "stopping: lowering the leg under damping"
    mode = control.get("mode", "off")
    if mode == "off":
        return "off: no torque"
    if control.get("master_stale") == "true":
        return "holding: master signal lost"
    if control.get("master_refused_because", "-") not in ("-", ""):
        return "holding: master signal refused"
    if mode == "gravity":
        return "gravity compensation: the patient moves freely"
    if mode == "hold":
        return "holding the leg still"
    try:
        ramp = float(control.get("ramp", "1"))
        engage = float(control.get("engage", "1"))
    except ValueError:
        ramp = engage = 1.0
    if ramp < 1.0:
        return "starting: torque ramping in"
    if engage < 1.0:
        return f"engaging: moving onto the master leg ({engage:.0%})"
    return {"assist": "assisting: following with adaptive help",
            "mirror_gait": "mirroring the master's gait"}.get(mode, "following")
