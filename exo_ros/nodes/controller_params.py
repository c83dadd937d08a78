"""exo_controller's parameter table (exo_slave's starts from it; docs/parameters.md is made
from it): name, default, description, range, and which may change at run time.

The values are checked together, and turned into the controller's frozen configuration, by
`exo_ros.control.runtime.ControllerConfig.from_values`.
"""

from __future__ import annotations

from collections.abc import Callable

from exo_ros.control import ControlGains
from exo_ros.control.assist import (
    ERROR_DEADBAND_RANGE,
    ERROR_GAIN_RANGE,
    FORGETTING_TIME_RANGE,
    AssistSettings,
)
from exo_ros.control.engage import MAX_ENGAGE_TIME
from exo_ros.control.gait import GaitSettings
from exo_ros.control.inputs import MASTER_CHECK_BOUNDS, MASTER_CHECK_DEFAULTS
from exo_ros.control.integral import (
    INTEGRAL_TIME_RANGE,
    LEAK_TIME_RANGE,
    MAX_AUTHORITY,
    MAX_INTEGRAL_RATIO,
    IntegralSettings,
)
from exo_ros.control.law import MAX_KD, MAX_KP
from exo_ros.control.participation import DEFAULT_FILTER_TAU, FILTER_TAU_RANGE
from exo_ros.control.runtime import MODES
from exo_ros.control.tick import ControlSettings
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.params import ParamSpec, estop_params
from exo_ros.safety import SafetyConfig
from exo_ros.safety.controlled_stop import MAX_STOP_TIME

__all__ = ["controller_params"]


def controller_params(kd_check: Callable[[int, float], str] | None = None
                      ) -> list[ParamSpec]:
    """The controller's parameter table; gains and mode may change at run time.

    `kd_check(joint_index, kd)` says why a damping gain is refused (empty: accepted): the node
    passes the sampled-damping rule for its rate and patient.
    """
    b = SafetyConfig.BOUNDS
    integral = IntegralSettings()
    master_defaults = MASTER_CHECK_DEFAULTS
    specs = [
        ParamSpec("rate_hz", 500.0, "control rate", (10.0, 2000.0), read_only=True),
        ParamSpec("mode", "follow", "off | gravity (transparent) | follow (master-slave) | "
                  "hold (hold the current pose) | assist (follow with assist-as-needed "
                  "stiffness) | mirror_gait (follow the master half its gait period late; hold "
                  "while its gait is not regular)", choices=tuple(MODES), dynamic=True),
        ParamSpec("gravity_fraction", 1.0, "fraction of the model's gravity torque applied",
                  (0.0, 1.0), dynamic=True),
        ParamSpec("feedforward", True, "add the model's inertial/Coriolis torque of the "
                  "master motion, M(q)·q̈_m + C(q, q̇_m)·q̇_m on the master's estimated "
                  "acceleration (without it the slave overshoots the master's swing by about "
                  "I·ω²/Kp); false: the PD law alone", dynamic=True),
        ParamSpec("integral.enabled", True, "follow mode: add a bounded, leaky integral of "
                  "the tracking error (removes a model's static offset, e.g. a patient file's "
                  "wrong mass: 0.2·G/Kp for 20 %), at most integral.authority.knee / .ankle; "
                  "reset at every engagement, stop, fault and mode change; false: the law "
                  "without it",
                  dynamic=True),
        ParamSpec("integral.time", integral.integral_time, "s: follow mode: the integral removes "
                  "an offset with about this time constant (Ki = Kp / time); a time faster than "
                  f"the damping allows (I / ({MAX_INTEGRAL_RATIO:g}·kd), I the joint's largest "
                  "inertia) is slowed to that, with a warning",
                  INTEGRAL_TIME_RANGE, dynamic=True),
        ParamSpec("integral.leak_time", integral.leak_time, "s: follow mode: a correction "
                  "nobody needs fades with this time constant", LEAK_TIME_RANGE, dynamic=True),
        ParamSpec("fallback_mode", "hold", "mode when master data goes stale: hold | gravity",
                  choices=("hold", "gravity"), read_only=True),
        ParamSpec("master_timeout", 0.1, "s: master data older than this → fallback mode",
                  b["master_timeout"], read_only=True),
        ParamSpec("state_timeout", 0.05, "s: slave data older than this → zero torque; a "
                  "slave sample stamped further than this from now (or unstamped) is dropped",
                  b["state_timeout"], read_only=True),
        ParamSpec("master_check.max_velocity", master_defaults["max_velocity"], "rad/s: a master "
                  "velocity above this (reported, or implied by the position's change) is "
                  "refused → fallback_mode (no leg moves that fast; not the patient's limit)",
                  MASTER_CHECK_BOUNDS["max_velocity"], read_only=True),
        ParamSpec("master_check.max_acceleration", master_defaults["max_acceleration"], "rad/s²: a "
                  "master velocity changing faster than this is refused → fallback_mode",
                  MASTER_CHECK_BOUNDS["max_acceleration"], read_only=True),
        ParamSpec("master_check.range_margin", master_defaults["range_margin"], "rad: a master "
                  "position more than this outside the patient's range is refused → "
                  "fallback_mode", MASTER_CHECK_BOUNDS["range_margin"], read_only=True),
        ParamSpec("master_check.stamp_tolerance", master_defaults["stamp_tolerance"], "s: a master "
                  "sample stamped further than this from now, or unstamped (a replayed bag, a "
                  "wrong clock), is refused → fallback_mode",
                  MASTER_CHECK_BOUNDS["stamp_tolerance"], read_only=True),
        ParamSpec("slew_rate", 100.0, "N·m/s torque slew-rate limit", b["slew_rate"],
                  read_only=True),
        ParamSpec("ramp_time", 1.0, "s ramp-in whenever torque is enabled", b["ramp_time"],
                  read_only=True),
        ParamSpec("engage_time", 2.0, "s over which the reference blends from the slave's pose "
                  "onto the master's when following starts or torque returns (0: step)",
                  (0.0, MAX_ENGAGE_TIME), read_only=True),
        ParamSpec("tracking_time", 0.5, "s the tracking error may exceed its bound before a "
                  "fault", b["tracking_time"], read_only=True),
        ParamSpec("state_lost_time", 1.0, "s: slave data stale this long → latched STATE_LOST "
                  "(a shorter gap only zeroes torque until fresh data)", (0.05, 10.0),
                  read_only=True),
        ParamSpec("stop_time", 3.0, "s: longest category-1 controlled stop (e-stop, tracking "
                  "fault, operator stop) before torque off", (0.1, MAX_STOP_TIME),
                  read_only=True),
        ParamSpec("diagnostics_rate_hz", 2.0, "rate of /diagnostics", (0.1, 50.0),
                  read_only=True),
        ParamSpec("participation.filter_tau", DEFAULT_FILTER_TAU, "s: time constant of the "
                  "first-order low-pass on /slave/patient_effort (the estimate lags by it)",
                  FILTER_TAU_RANGE, dynamic=True),
        *estop_params(),
    ]
    assist = AssistSettings()
    specs += [
        ParamSpec("assist.forgetting_time", assist.forgetting_time, "s: assist mode: with "
                  "no error above the deadband the stiffness decays to kp_min with this time "
                  "constant", FORGETTING_TIME_RANGE, dynamic=True),
        ParamSpec("assist.error_gain", assist.error_gain, "1/(rad·s): assist mode: share of "
                  "kp_max − kp_min added per second per rad of error above the deadband; a "
                  "patient who needs guidance settles at a mean absolute error ≤ error_deadband + "
                  "1/(error_gain·forgetting_time)", ERROR_GAIN_RANGE, dynamic=True),
        ParamSpec("assist.error_deadband", assist.error_deadband, "rad: assist mode: tracking "
                  "error that adds no guidance", ERROR_DEADBAND_RANGE, dynamic=True),
    ]
    gait, gb = GaitSettings(), GaitSettings.BOUNDS
    specs += [
        ParamSpec("mirror_gait.min_period", gait.min_period, "s: shortest master gait period "
                  "mirror_gait accepts as regular", gb["min_period"], read_only=True),
        ParamSpec("mirror_gait.max_period", gait.max_period, "s: longest master gait period "
                  "mirror_gait accepts (sizes its delay line: max_period / 2 of master samples)",
                  gb["max_period"], read_only=True),
        ParamSpec("mirror_gait.tolerance", gait.tolerance, "fraction: the last periods must "
                  "each be within ± this of their median (and no knee crossing later than "
                  "1 + this periods) for a regular gait", gb["tolerance"], read_only=True),
        ParamSpec("mirror_gait.min_amplitude", gait.min_amplitude, "rad: smallest master knee "
                  "amplitude (half its peak-to-trough) of a regular gait", gb["min_amplitude"],
                  read_only=True),
        ParamSpec("mirror_gait.periods", gait.periods, "how many last periods must agree "
                  "(the estimate is their median)", gb["periods"], read_only=True),
    ]
    defaults = ControlGains()
    stop_damping = ControlSettings().stop_damping
    for i, joint in enumerate(JOINT_NAMES):
        specs += [
            ParamSpec(f"gains.{joint}.kp", defaults.kp[i], f"{joint} stiffness, N·m/rad",
                      (0.0, MAX_KP[i]), dynamic=True),
            ParamSpec(f"gains.{joint}.kd", defaults.kd[i], f"{joint} damping, N·m·s/rad; "
                      "refused where kd·dt/I > 0.5 at rate_hz for this patient (it would ring)",
                      (0.0, MAX_KD[i]), dynamic=True,
                      check=None if kd_check is None else
                      (lambda value, i=i: kd_check(i, value))),
            ParamSpec(f"integral.authority.{joint}", integral.authority[i], f"{joint}: the "
                      "most the follow mode's tracking integral adds to the law, either way, "
                      "N·m", (0.0, MAX_AUTHORITY[i]), dynamic=True),
            ParamSpec(f"tracking_bound.{joint}", 0.26, f"{joint} tracking error bound, rad",
                      SafetyConfig.TRACKING_BOUND, read_only=True),
            ParamSpec(f"stop_damping.{joint}", stop_damping[i], f"{joint} damping of the "
                      "controlled stop, N·m·s/rad", (0.1, 50.0), read_only=True),
            ParamSpec(f"assist.kp_min.{joint}", assist.kp_min[i], f"{joint} stiffness the "
                      "assist mode decays to when the patient follows, N·m/rad (≤ kp_max)",
                      (0.0, MAX_KP[i]), dynamic=True),
            ParamSpec(f"assist.kp_max.{joint}", assist.kp_max[i], f"{joint} stiffness the "
                      "assist mode starts from and never exceeds, N·m/rad (≥ kp_min; the "
                      "rate-aware cap applies too)", (0.0, MAX_KP[i]), dynamic=True),
        ]
    return specs
