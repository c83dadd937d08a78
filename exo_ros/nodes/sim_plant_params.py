"""sim_plant's parameter table (`exo_ros.nodes.sim_plant`): the descriptions are
`docs/parameters.md` and `ros2 param describe`; the runtime (`exo_ros.sim.runtime`) reads the
declared values by these names.
"""

from __future__ import annotations

import math
from typing import Any

from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.params import ParamSpec
from exo_ros.sim.patient import MAX_DELAY, PatientKind
from exo_ros.sim.runtime import PASSIVE_RANGE, PATIENT_BOUNDS


def _dlc(value: Any) -> str:
    return "" if value in (6, 8) else f"reply_dlc must be 6 or 8, got {value!r}"


def plant_params(joints: tuple[str, ...], rest: tuple[float, float]) -> list[ParamSpec]:
    """The node's parameter table; descriptions are the documentation (`ros2 param describe`)."""
    specs = [
        ParamSpec("allow_real_bus", False, "answer as the motors on a bus that may carry real "
                  "ones (anything but virtual, udp_multicast or a vcan* channel): a bench with "
                  "no motors attached only", read_only=True),
        ParamSpec("rate_hz", 1000.0, "physics step and bus polling rate (dt = 1/rate_hz), Hz",
                  (50.0, 5000.0), read_only=True),
        ParamSpec("publish_rate_hz", 100.0, "rate of /sim/joint_states, Hz", (1.0, 1000.0),
                  read_only=True),
        ParamSpec("plant.mass_scale", 1.0, "plant masses and inertias / the patient file's: "
                  "model error against the controller", (0.5, 2.0), read_only=True),
        ParamSpec("plant.initial_knee", rest[0], "initial knee flexion, rad (default: "
                  "the leg at rest with zero torque)", (-math.pi, 1.5 * math.pi),
                  read_only=True),
        ParamSpec("plant.initial_ankle", rest[1], "initial ankle dorsiflexion, rad (default: "
                  "the relaxed foot on its passive stop, about −43°)", (-math.pi, math.pi),
                  read_only=True),
        ParamSpec("plant.encoder_noise_std", 0.0, "Gaussian noise on the reported position, "
                  "motor rad (std)", (0.0, 0.1), read_only=True),
        ParamSpec("plant.seed", 0, "seed of the encoder noise", (0, 2**31 - 1), read_only=True),
        ParamSpec("plant.coulomb_velocity", 0.05, "tanh smoothing velocity of the Coulomb "
                  "friction, rad/s (raised if needed for stability)", (1e-4, 1.0),
                  read_only=True),
        ParamSpec("plant.max_catch_up", 50, "most steps run in one timer callback after a "
                  "stall; the rest are skipped and counted", (1, 1000), read_only=True),
        ParamSpec("plant.latency_s", 0.0, "bus latency added to every reply, s (dynamic; "
                  "resolution 1/rate_hz)", (0.0, 0.5), dynamic=True),
    ]
    specs.append(ParamSpec("plant.passive_limits", True, "model the joints' anatomical stops "
                           "(plant.passive_min/max.<joint>): a relaxed foot hangs plantarflexed, "
                           "not in line with the shank", read_only=True))
    for joint in joints:
        specs.append(ParamSpec(f"plant.coulomb_friction.{joint}", 0.0,
                               f"{joint} Coulomb friction, N·m (smoothed)", (0.0, 10.0),
                               read_only=True))
        lo, hi = PASSIVE_RANGE[joint]
        specs += [
            ParamSpec(f"plant.passive_min.{joint}", lo, f"{joint} anatomical stop, rad",
                      (-math.pi, math.pi), read_only=True),
            ParamSpec(f"plant.passive_max.{joint}", hi, f"{joint} anatomical stop, rad",
                      (-math.pi, math.pi), read_only=True),
        ]
    specs += patient_params()
    for joint in joints:
        p = f"fault.{joint}."
        specs += [
            ParamSpec(p + "drop_replies", False, f"{joint} motor obeys but never replies",
                      dynamic=True),
            ParamSpec(p + "freeze_encoder", False, f"{joint} encoder stuck at its last "
                      "reading (the firmware's law sees the stale angle too)", dynamic=True),
            ParamSpec(p + "temperature_c", -1.0, f"{joint} reported temperature, °C; "
                      "negative = the thermal model", (-1.0, 250.0), dynamic=True),
            ParamSpec(p + "error_code", 0, f"{joint} error byte in replies (0 none, 1 over-"
                      "temperature, 2 over-current, ... 5 encoder); fatal codes remove torque",
                      (0, 255), dynamic=True),
            ParamSpec(p + "latency_s", 0.0, f"{joint} extra reply latency, s", (0.0, 0.5),
                      dynamic=True),
            ParamSpec(p + "reply_dlc", 8, f"{joint} reply length: 8, or 6 (legacy firmware "
                      "without temperature and error bytes; V3 replies are always 8)", (6, 8),
                      dynamic=True, check=_dlc),
        ]
    return specs


def patient_params() -> list[ParamSpec]:
    """The simulated patient's parameters (all settable at run time)."""
    p = "patient_effort."
    specs = [
        ParamSpec(p + "kind", "passive", "the simulated patient's own torque: passive (none), "
                  "fraction (of what the master's motion needs on this leg), delayed (the same, "
                  "delay_s late), sine (amplitude.<joint> at frequency_hz)",
                  choices=tuple(k.value for k in PatientKind), dynamic=True),
        ParamSpec(p + "fraction", 0.0, "fraction / delayed: share of the torque the master's "
                  "motion needs (inverse dynamics of this leg)", (0.0, 1.5), dynamic=True),
        ParamSpec(p + "delay_s", 0.0, "delayed: how late the patient copies the master, s",
                  (0.0, MAX_DELAY), dynamic=True),
        ParamSpec(p + "frequency_hz", 0.5, "sine: frequency, Hz", (0.01, 5.0), dynamic=True),
        ParamSpec(p + "start_after_s", 3.0, "the patient pushes only once both motors have "
                  "been in motor mode this long, s (a sine at its next zero crossing): a leg "
                  "swung before the device holds it fails the driver's start-up checks",
                  (0.0, 600.0), dynamic=True),
    ]
    what = {"stiffness": ("fraction / delayed: pull towards the master's pose", "N·m/rad"),
            "damping": ("fraction / delayed: pull towards the master's velocity", "N·m·s/rad"),
            "amplitude": ("sine: amplitude", "N·m")}
    for name, (text, unit) in what.items():
        for i, joint in enumerate(JOINT_NAMES):
            specs.append(ParamSpec(f"{p}{name}.{joint}", 0.0, f"{text}, {joint}, {unit}",
                                   (0.0, PATIENT_BOUNDS[name][i]), dynamic=True))
    return specs


__all__ = ["patient_params", "plant_params"]
