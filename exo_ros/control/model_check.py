"""Does the patient model's gravity torque match what the motors carry? Checked at rest.

Gravity compensation is only as good as the model behind it: a wrong mass or height in the
patient file, an exoskeleton part missing from the device's added masses, or a wrong motor
torque constant all make the leg drift or sag (field lesson: franka_ros#160). While the leg is
still, the torque the motors measure is the leg's true holding torque (plus static friction),
whatever the control law commands, so

    mismatch = τ_measured − Ĝ(q)        averaged over time at rest

is the model's gravity error, in N·m, per joint. `GravityCheck` averages it only once both
joints have been still for `settle_s` (velocity below `still_speed`), with a first-order filter
of time constant `time_constant`; `verdict` says whether it is within tolerance
(max(`abs_tolerance`, `rel_tolerance` · |Ĝ|)). Scalar math, one call per control tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from exo_ros.model.joint_space import JOINT_NAMES


@dataclass(frozen=True, slots=True)
class GravityVerdict:
    """The averaged comparison at rest, per joint (knee, ankle)."""

    model: tuple[float, float]  # Ĝ(q), N·m
    measured: tuple[float, float]  # τ measured, N·m
    still_s: float  # how long the leg has been still (s)
    within: tuple[bool, bool]

    @property
    def mismatch(self) -> tuple[float, float]:
        """τ_measured − Ĝ, N·m."""
        return (self.measured[0] - self.model[0], self.measured[1] - self.model[1])

    @property
    def ok(self) -> bool:
        """Both joints within tolerance."""
        return self.within[0] and self.within[1]

    def message(self) -> str:
        """One line for diagnostics."""
        if self.ok:
            worst = max(abs(m) for m in self.mismatch)
            return f"gravity model matches the motors at rest (within {worst:.2f} N·m)"
        parts = []
        for j, name in enumerate(JOINT_NAMES):
            if not self.within[j]:
                model, measured = self.model[j], self.measured[j]
                rel = f" ({100.0 * (measured / model - 1.0):+.0f} %)" \
                    if abs(model) > 0.5 else ""
                parts.append(f"{name} measured {measured:.2f} vs model {model:.2f} N·m{rel}")
        return ("gravity model off at rest: " + "; ".join(parts)
                + ": check the patient's mass and height, the device's added masses and the "
                "motors' torque scale, or identify the leg from a session bag (exo_model "
                "identify)")


class GravityCheck:
    """Averages τ_measured − Ĝ(q) while the leg is still (see the module docstring)."""

    __slots__ = ("_last", "_measured", "_model", "_n", "_still", "abs_tolerance",
                 "rel_tolerance", "settle_s", "still_speed", "time_constant")

    def __init__(self, *, still_speed: float = 0.05, settle_s: float = 0.5,
                 time_constant: float = 1.0, abs_tolerance: float = 1.0,
                 rel_tolerance: float = 0.2) -> None:
        for name, value in (("still_speed", still_speed), ("settle_s", settle_s),
                            ("time_constant", time_constant), ("abs_tolerance", abs_tolerance),
                            ("rel_tolerance", rel_tolerance)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"GravityCheck.{name}={value!r} must be positive and finite")
        self.still_speed = still_speed
        self.settle_s = settle_s
        self.time_constant = time_constant
        self.abs_tolerance = abs_tolerance
        self.rel_tolerance = rel_tolerance
        self._still = 0.0
        self._n = 0
        self._last: GravityVerdict | None = None
        self._model = [0.0, 0.0]
        self._measured = [0.0, 0.0]

    def interrupt(self) -> None:
        """The comparison does not hold now (torque off, a joint at a stop): settle afresh."""
        if self._still:
            self._last = self.verdict()
        self._still, self._n = 0.0, 0

    def update(self, dt: float, qd: Sequence[float], measured: Sequence[float],
               model: Sequence[float]) -> None:
        """One tick: joint velocities (rad/s), measured torques and Ĝ(q) (N·m)."""
        values = (dt, qd[0], qd[1], measured[0], measured[1], model[0], model[1])
        if not all(math.isfinite(v) for v in values) or dt <= 0.0 or \
                abs(qd[0]) > self.still_speed or abs(qd[1]) > self.still_speed:
            # Moving (or no data): keep the verdict of this rest, average afresh at the next.
            self.interrupt()
            return
        self._still += dt
        if self._still < self.settle_s:
            return
        a = 1.0 if self._n == 0 else dt / (self.time_constant + dt)
        for j in range(2):
            self._model[j] += a * (model[j] - self._model[j])
            self._measured[j] += a * (measured[j] - self._measured[j])
        self._n += 1

    def verdict(self) -> GravityVerdict | None:
        """The comparison at the present rest, else at the last one long enough (or None)."""
        if self._n == 0 or self._still < self.settle_s + self.time_constant:
            return self._last
        within = tuple(
            abs(self._measured[j] - self._model[j])
            <= max(self.abs_tolerance, self.rel_tolerance * abs(self._model[j]))
            for j in range(2))
        return GravityVerdict((self._model[0], self._model[1]),
                              (self._measured[0], self._measured[1]), self._still,
                              (within[0], within[1]))
