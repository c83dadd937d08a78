"""The one harness of the controller's core tests: a `ControlCore` for a patient, a `Feed` that
ticks it with hand-made samples, and a `ControllerRuntime` from the node's default parameters.

Not in conftest.py (test/vm has one too, and `conftest` is ambiguous).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from paths import PATIENTS

from exo_ros.control import ControlGains, Controller, Mode
from exo_ros.control.assist import AssistSettings
from exo_ros.control.integral import IntegralSettings
from exo_ros.control.tick import ControlCore, ControlSettings, LatestJointState, TickResult
from exo_ros.patient import Patient, load_patient_file
from exo_ros.safety import SafetyConfig, SafetyLayer

SUBJECT2 = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
MOTORS = (25.0, 15.0)  # config/exoskeleton.yaml: AK70-10 knee, AK60-6 ankle
MOTOR_LIMITS = {"knee": MOTORS[0], "ankle": MOTORS[1]}

Pose = tuple[float, float]


def make_core(rate: float = 500.0, gains: ControlGains | None = None,
              config: SafetyConfig | None = None, patient: Patient = SUBJECT2,
              assist: AssistSettings | None = None, mode: Mode | None = None,
              integral: IntegralSettings | None = None, **settings: Any) -> ControlCore:
    """A core at `rate` Hz for `patient` with the device's motors; `mode` requested if given;
    `integral`: FOLLOW's tracking integral (default: off); `settings`: ControlSettings fields.
    """
    leg = patient.joint_space_leg()
    period = 1.0 / rate
    layer = SafetyLayer.for_patient(patient, MOTORS, config or SafetyConfig(), period=period)
    core = ControlCore(leg, Controller(leg, gains or ControlGains(), patient.limits), layer,
                       ControlSettings(period=period, **settings), assist=assist,
                       integral=integral)
    if mode is not None:
        core.request_mode(mode)
    return core


class Feed:
    """Ticks a core at a fixed period with samples set by the test; records the applied kp.

    Per tick: the slave at `q` (moving at `qd`) unless `slave_fresh` is false, the master at
    `master` (a pose, or a function of the time giving one) unless `master_fresh` is false.
    """

    def __init__(self, core: ControlCore, period: float = 0.002) -> None:
        self.core, self.period = core, period
        self.t = 0.0
        self.master, self.slave = LatestJointState(), LatestJointState()
        self.kp: list[tuple[float, float]] = []

    def run(self, seconds: float, q: Sequence[float] | None = None,
            master: Sequence[float] | Callable[[float], Sequence[float]] | None = None, *,
            qd: Sequence[float] = (0.0, 0.0), estop: bool = False, slave_fresh: bool = True,
            master_fresh: bool = True) -> list[TickResult]:
        """`seconds` of ticks; their results."""
        results = []
        for _ in range(round(seconds / self.period)):
            if q is not None and slave_fresh:
                self.slave.set(self.t, q, qd, (0.0, 0.0))
            if master is not None and master_fresh:
                pose = master(self.t) if callable(master) else master
                self.master.set(self.t, pose, (0.0, 0.0))
            results.append(self.core.step(self.t, self.master, self.slave, estop))
            self.kp.append(self.core.controller.applied_kp)
            self.t += self.period
        return results


def default_values(**overrides: Any) -> dict[str, Any]:
    """exo_controller's parameter defaults (its table), with `overrides` by dotted name."""
    from exo_ros.nodes.controller_params import controller_params

    values = {spec.name: spec.default for spec in controller_params()}
    unknown = set(overrides) - set(values)
    if unknown:
        raise KeyError(f"not exo_controller parameters: {sorted(unknown)}")
    return {**values, **overrides}
