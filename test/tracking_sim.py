"""Tracking in closed loop without ROS: an exercise played by a master (exact or read through
its motors' encoders), the controller's core at its rate, and the slave leg's physics.

The master is what master_leg publishes: `source: trajectory` gives the exercise's analytic
position and velocity; `source: can` gives the master motors' reply position (the MIT reply's
16-bit field over ±p_max, so quantised to 25 rad / 65535 ≈ 0.022°, with Gaussian encoder noise
before the quantiser) and the velocity of `exo_ros.master.velocity.VelocityEstimator` at the
node's default 20 Hz cut-off. The slave leg is `leg_sim.plant_with_passive_stops` (the plant of
the nodes' sessions), integrated at 1 kHz; `ClosedLoop` adds one tick of delay each way.

"RMS while following" is measured as the report does: slave position against the published
master position, over the ticks where the controller follows at full torque with its
engagement complete, here from `settle` s on.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from core_harness import SUBJECT2, make_core
from leg_sim import ClosedLoop, plant_with_passive_stops
from paths import ROOT

from exo_ros.canbus.ak_mit import float_to_uint, uint_to_float
from exo_ros.control import ControlGains, Mode
from exo_ros.control.integral import IntegralSettings
from exo_ros.master.trajectory import Exercise, load_exercise
from exo_ros.master.velocity import VelocityEstimator, VelocityFilterConfig

EXERCISES = ROOT / "config" / "exercises.yaml"
#: The AK motors' MIT reply position field (legacy firmware): ±12.5 rad in 16 bits.
P_MAX, POSITION_BITS = 12.5, 16
#: One LSB of the reply position, rad (joint_gear 1).
POSITION_LSB = 2.0 * P_MAX / ((1 << POSITION_BITS) - 1)


def exercise(name: str) -> Exercise:
    """A shipped exercise (config/exercises.yaml)."""
    return load_exercise(EXERCISES, name)


class ExactMaster:
    """`source: trajectory`: the exercise's analytic position and velocity."""

    def __init__(self, ex: Exercise) -> None:
        self.exercise = ex

    def __call__(self, t: float) -> tuple[tuple[float, float], tuple[float, float]]:
        s = self.exercise.sample(t)
        return s.position, s.velocity


class EncoderMaster:
    """`source: can`: the master leg moving along the exercise, read through the reply's
    quantised position (`noise_std` rad of encoder noise before the quantiser) and
    master_leg's velocity estimator.
    """

    def __init__(self, ex: Exercise, *, noise_std: float = 0.5 * POSITION_LSB, seed: int = 1,
                 cutoff_hz: float = 20.0) -> None:
        self.exercise = ex
        self.noise_std = noise_std
        self._rng = random.Random(seed)
        config = VelocityFilterConfig(cutoff_hz=cutoff_hz)
        self._estimators = (VelocityEstimator(config), VelocityEstimator(config))

    def read(self, true_position: float) -> float:
        """One reply's position: noise, then the 16-bit field."""
        noisy = true_position + self._rng.gauss(0.0, self.noise_std)
        return uint_to_float(float_to_uint(noisy, -P_MAX, P_MAX, POSITION_BITS), -P_MAX, P_MAX,
                             POSITION_BITS)

    def __call__(self, t: float) -> tuple[tuple[float, float], tuple[float, float]]:
        s = self.exercise.sample(t)
        position = (self.read(s.position[0]), self.read(s.position[1]))
        velocity = []
        for est, p in zip(self._estimators, position, strict=True):
            est.update(p, t)
            v = est.estimate(t).velocity
            velocity.append(0.0 if v != v else v)
        return position, (velocity[0], velocity[1])


@dataclass(frozen=True)
class TrackingRun:
    """RMS and max |error| while following (deg), the commanded torque's ripple (N·m RMS),
    per (knee, ankle); `faults`: whether any fault latched.
    """

    rms_deg: tuple[float, float]
    max_deg: tuple[float, float]
    ripple: tuple[float, float]
    faulted: bool
    loop: ClosedLoop
    published: list[tuple[tuple[float, float], tuple[float, float]]]  # per tick: q_m, q̇_m


#: Ripple: the commanded torque minus its centred moving mean over this many ticks (50 ms at
#: 500 Hz): what is left is the content above ~10 Hz, where the leg's motion has none.
RIPPLE_WINDOW = 25


def ripple_rms(values: list[float], window: int = RIPPLE_WINDOW) -> float:
    """RMS of `values` minus their centred moving mean (`window` samples, odd)."""
    half = window // 2
    sums = [0.0]
    for v in values:
        sums.append(sums[-1] + v)
    residual = [values[i] - (sums[i + half + 1] - sums[i - half]) / window
                for i in range(half, len(values) - half)]
    return math.sqrt(sum(r * r for r in residual) / len(residual))


def track(ex: Exercise, *, feedforward: bool, master: str = "exact", mass_scale: float = 1.0,
          rate: float = 500.0, duration: float = 12.0, settle: float = 6.0,
          gains: ControlGains | None = None, seed: int = 1,
          start: tuple[float, float] | None = None,
          integral: IntegralSettings | None = None) -> TrackingRun:
    """Follow `ex` for `duration` s from its start pose (or the leg at `start`, rad: the
    engagement from there included); measure from `settle` s. `master`: "exact" or "can";
    `mass_scale`: the plant's masses against the controller's model (1.2: the model 20 %
    light); `integral`: FOLLOW's tracking integral (default: off).
    """
    period = 1.0 / rate
    core = make_core(rate, gains or ControlGains(feedforward=feedforward), mode=Mode.FOLLOW,
                     integral=integral)
    plant = plant_with_passive_stops(SUBJECT2, mass_scale)
    source = ExactMaster(ex) if master == "exact" else EncoderMaster(ex, seed=seed)
    published: list[tuple[tuple[float, float], tuple[float, float]]] = []

    def recorded(t: float) -> tuple[tuple[float, float], tuple[float, float]]:
        sample = source(t)
        published.append(sample)
        return sample

    loop = ClosedLoop(core, plant, ex.start_position if start is None else start,
                      period=period)
    loop.run(duration, recorded)
    sq, peak, n = [0.0, 0.0], [0.0, 0.0], 0
    torques: tuple[list[float], list[float]] = ([], [])
    faulted = False
    for (t, q, _qd, tau, result), (qm, _vm) in zip(loop.trace, published, strict=True):
        faulted |= bool(result.safety.faults)
        if t < settle:
            continue
        n += 1
        for i in range(2):
            e = q[i] - qm[i]
            sq[i] += e * e
            peak[i] = max(peak[i], abs(e))
            torques[i].append(tau[i])
    return TrackingRun(
        tuple(math.degrees(math.sqrt(s / n)) for s in sq),  # type: ignore[arg-type]
        (math.degrees(peak[0]), math.degrees(peak[1])),
        (ripple_rms(torques[0]), ripple_rms(torques[1])), faulted, loop, published)
