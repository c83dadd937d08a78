"""A simulated patient: the voluntary joint torque the patient adds to the motors'.

Every patient-in-the-loop feature (the participation estimate, assist-as-needed, identification)
needs a closed loop in which the patient does part of the work. `SimulatedPatient` is that part,
as a torque added at the plant's joints, in one of four kinds:

* ``passive``  — zero: the leg is carried;
* ``fraction`` — a fraction of the torque the intended motion needs on the plant's own leg
  (inverse dynamics of the master's q, q̇, q̈: gravity, inertia, Coriolis and viscous friction),
  plus an optional stiffness of the patient's own towards the intended pose: the patient tries
  to make the movement the healthy leg makes;
* ``delayed``  — the same, for the master's motion `delay_s` earlier: a patient who copies the
  healthy leg late;
* ``sine``     — an independent sinusoid per joint (amplitude, frequency): a known torque for
  checking an estimator against.

The intended motion comes from `set_intent` (the master's samples, in time order). Until the
first one arrives, and when it is older than `INTENT_TIMEOUT`, a ``fraction``/``delayed``
patient relaxes (zero torque): a patient with no movement to copy does not push. Scalar math,
no ROS.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg

__all__ = ["INTENT_TIMEOUT", "MAX_PATIENT_TORQUE", "PatientKind", "PatientSettings",
           "SimulatedPatient"]

#: Intended-motion samples older than this (s) are not copied: the patient relaxes.
INTENT_TIMEOUT = 0.5
#: Largest voluntary torque per joint (knee, ankle), N·m: a strong adult's knee extensors give
#: well over 100 N·m, but a rehabilitation patient's effort in this device stays far below; the
#: bound keeps a mis-set simulation physical.
MAX_PATIENT_TORQUE = (60.0, 30.0)
#: Longest delay of a ``delayed`` patient, s.
MAX_DELAY = 2.0
#: One intended sample: (t s, q rad, q̇ rad/s, q̈ rad/s²), each a (knee, ankle) pair.
IntentSample = tuple[float, tuple[float, float], tuple[float, float], tuple[float, float]]


class PatientKind(str, Enum):
    """How the simulated patient produces torque."""

    PASSIVE = "passive"
    FRACTION = "fraction"
    DELAYED = "delayed"
    SINE = "sine"


@dataclass(frozen=True, slots=True)
class PatientSettings:
    """What the simulated patient does; per-joint values are (knee, ankle).

    `fraction` (0..1.5) scales the torque the intended motion needs; `stiffness` (N·m/rad) and
    `damping` (N·m·s/rad) are the patient's own pull towards the intended pose and velocity
    (``fraction``/``delayed``); `amplitude` (N·m) and `frequency_hz` shape a ``sine`` patient.
    """

    kind: PatientKind = PatientKind.PASSIVE
    fraction: float = 0.0
    delay_s: float = 0.0
    stiffness: tuple[float, float] = (0.0, 0.0)
    damping: tuple[float, float] = (0.0, 0.0)
    amplitude: tuple[float, float] = (0.0, 0.0)
    frequency_hz: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", PatientKind(self.kind))
        if not (math.isfinite(self.fraction) and 0.0 <= self.fraction <= 1.5):
            raise ValueError(f"patient fraction {self.fraction!r} outside [0, 1.5]")
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= MAX_DELAY):
            raise ValueError(f"patient delay_s {self.delay_s!r} outside [0, {MAX_DELAY}] s")
        if not (math.isfinite(self.frequency_hz) and 0.0 < self.frequency_hz <= 5.0):
            raise ValueError(f"patient frequency_hz {self.frequency_hz!r} outside (0, 5] Hz")
        for name, top in (("stiffness", (200.0, 100.0)), ("damping", (20.0, 5.0)),
                          ("amplitude", MAX_PATIENT_TORQUE)):
            values = getattr(self, name)
            if len(values) != 2:
                raise ValueError(f"patient {name} {values!r} must be (knee, ankle)")
            for joint, value, hi in zip(JOINT_NAMES, values, top, strict=True):
                if not (math.isfinite(value) and 0.0 <= value <= hi):
                    raise ValueError(f"patient {name}.{joint} {value!r} outside [0, {hi:g}]")

    @property
    def active(self) -> bool:
        """The patient produces torque at all."""
        if self.kind == PatientKind.SINE:
            return any(self.amplitude)
        if self.kind == PatientKind.PASSIVE:
            return False
        return self.fraction > 0.0 or any(self.stiffness) or any(self.damping)


class SimulatedPatient:
    """The voluntary torque of a simulated patient, evaluated once per plant step."""

    __slots__ = ("_intent", "_last", "_leg", "settings")

    def __init__(self, leg: JointSpaceLeg, settings: PatientSettings | None = None) -> None:
        """`leg`: the plant's true leg (the patient knows their own body, not the model)."""
        self._leg = leg
        self.settings = settings or PatientSettings()
        # (t, q, q̇, q̈) of the intended motion, oldest first; kept for the delay plus a margin.
        self._intent: deque[IntentSample] = deque()
        self._last = (0.0, 0.0)

    @property
    def last_torque(self) -> tuple[float, float]:
        """The torque of the latest `torque` call, N·m (the ground truth for an estimator)."""
        return self._last

    def set_intent(self, t: float, position: tuple[float, float],
                   velocity: tuple[float, float],
                   acceleration: tuple[float, float] | None = None) -> None:
        """The motion the patient tries to make at time `t` (s, on the clock `torque` is
        called with: the plant's integration time): the master's sample as it arrives.

        Non-finite or out-of-order samples are ignored (the patient keeps the last good one).
        """
        accel = (0.0, 0.0) if acceleration is None else acceleration
        values = (*position, *velocity, *accel)
        if not all(math.isfinite(v) for v in values) or not math.isfinite(t):
            return
        if self._intent and t <= self._intent[-1][0]:
            return
        self._intent.append((t, (position[0], position[1]), (velocity[0], velocity[1]),
                             (accel[0], accel[1])))
        keep = self.settings.delay_s + INTENT_TIMEOUT + 0.5
        while len(self._intent) > 2 and t - self._intent[1][0] > keep:
            self._intent.popleft()

    def _intent_at(self, t: float) -> IntentSample | None:
        """The latest intended sample taken at or before `t`, if it is recent enough."""
        chosen: IntentSample | None = None
        for sample in reversed(self._intent):
            if sample[0] <= t:
                chosen = sample
                break
        if chosen is None or t - chosen[0] > INTENT_TIMEOUT:
            return None
        return chosen

    def torque(self, t: float, position: tuple[float, float],
               velocity: tuple[float, float]) -> tuple[float, float]:
        """(knee, ankle) voluntary torque, N·m, at time `t` for the leg's measured state."""
        s = self.settings
        kind = s.kind
        if kind == PatientKind.PASSIVE:
            out = (0.0, 0.0)
        elif kind == PatientKind.SINE:
            phase = math.sin(2.0 * math.pi * s.frequency_hz * t)
            out = (s.amplitude[0] * phase, s.amplitude[1] * phase)
        else:
            delay = s.delay_s if kind == PatientKind.DELAYED else 0.0
            sample = self._intent_at(t - delay)
            if sample is None:
                out = (0.0, 0.0)
            else:
                _, q_i, qd_i, qdd_i = sample
                n0, n1 = self._leg.inverse(q_i, qd_i, qdd_i)
                (k0, k1), (c0, c1) = s.stiffness, s.damping
                out = (s.fraction * n0 + k0 * (q_i[0] - position[0])
                       + c0 * (qd_i[0] - velocity[0]),
                       s.fraction * n1 + k1 * (q_i[1] - position[1])
                       + c1 * (qd_i[1] - velocity[1]))
        lim0, lim1 = MAX_PATIENT_TORQUE
        out = (max(-lim0, min(lim0, out[0])), max(-lim1, min(lim1, out[1])))
        self._last = out
        return out
