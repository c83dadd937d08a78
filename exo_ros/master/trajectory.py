"""Therapy exercises for the master leg: smooth, deterministic joint trajectories.

An exercise gives the knee and the ankle one *profile* each, and ``sample(t)`` returns the
position, velocity and acceleration of both joints at ``t`` seconds after the exercise started,
in anatomical SI units (knee flexion, ankle dorsiflexion; rad, rad/s, rad/s²). Everything is
scalar ``math`` on purpose: the node calls ``sample`` at 500 Hz and numpy's per-call overhead
would dominate. Profiles are pure functions of ``t`` (no state), so a run is reproducible from
its start time alone; ``t < 0`` holds the start pose.

Profiles:

* `Hold`: a constant position.
* `Sine`: ``centre + r(t) A sin(2π f t + φ)`` with a quintic amplitude ramp ``r`` (0 → 1 over
  ``ramp_s``, zero slope and curvature at both ends), so motion starts without a velocity or
  acceleration step.
* `MinJerk`: point-to-point moves through waypoints, each a minimum-jerk (quintic) move of its
  own duration followed by a hold; zero velocity and acceleration at every waypoint. Optionally
  repeated (the last waypoint must then return to the start).
* `Gait`: a stylised normal-gait pattern (see `GAIT_SERIES`), ramped in like `Sine`.
* `Chirp`: a logarithmic frequency sweep ``centre + r(t) A sin θ(t)`` from ``f_start_hz`` to
  ``f_end_hz`` over ``sweep_s``, ramped in and out (then it holds the centre): the excitation
  of the report's frequency response (slave/master amplitude and phase against frequency).
* `Scaled`: range-of-motion scaling about a profile's centre plus an offset (therapy
  progression).

`load_exercises` reads them from YAML (``config/exercises.yaml`` documents the format) and
`check_limits` samples a whole exercise against a patient's joint limits.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.schema import REQUIRED, ConfigError, Field, Section, read_yaml

__all__ = [
    "GAIT_RANGE",
    "GAIT_SERIES",
    "Chirp",
    "Exercise",
    "Gait",
    "Hold",
    "JointSetpoint",
    "MinJerk",
    "Profile",
    "Sample",
    "Scaled",
    "Sine",
    "Waypoint",
    "check_limits",
    "joint_extremes",
    "load_exercise",
    "load_exercises",
    "parse_exercises",
]

TWO_PI = 2.0 * math.pi
#: Sanity bounds of the file's values; the patient's limits are checked by `check_limits`.
MAX_ANGLE = math.pi
MAX_FREQUENCY_HZ = 5.0
MAX_DURATION_S = 3600.0
CADENCE_RANGE_SPM = (1.0, 130.0)


class JointSetpoint(NamedTuple):
    """One joint's reference at one instant (what a `Profile` gives): rad, rad/s, rad/s²."""

    position: float
    velocity: float
    acceleration: float


class Sample(NamedTuple):
    """Both joints at one instant, each a ``(knee, ankle)`` pair."""

    position: tuple[float, float]
    velocity: tuple[float, float]
    acceleration: tuple[float, float]


class Profile(Protocol):
    """What an exercise needs from one joint's motion."""

    @property
    def centre(self) -> float:
        """Position that range-of-motion scaling keeps fixed, rad."""

    @property
    def horizon_s(self) -> float:
        """Time after which the motion only repeats or holds: sampling [0, horizon] covers it."""

    def sample(self, t: float) -> JointSetpoint:
        """Position, velocity and acceleration at ``t`` s."""


def _finite(where: str, **values: float) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value):
            raise ValueError(f"{where}.{name} must be a finite number, got {value!r}")


def _ramp(t: float, duration: float) -> tuple[float, float, float]:
    """Quintic smoothstep 0 → 1 over ``duration`` and its two derivatives (C² at both ends)."""
    if t >= duration:
        return 1.0, 0.0, 0.0
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    s = t / duration
    s2 = s * s
    return (s2 * s * (10.0 - 15.0 * s + 6.0 * s2),
            30.0 * s2 * (1.0 - 2.0 * s + s2) / duration,
            60.0 * s * (1.0 - 3.0 * s + 2.0 * s2) / (duration * duration))


@dataclass(frozen=True, slots=True)
class Hold:
    """Stay at ``position`` (rad): e.g. the ankle while the knee exercises."""

    position: float

    def __post_init__(self) -> None:
        """A NaN hold would be published as a target."""
        _finite("Hold", position=self.position)

    @property
    def centre(self) -> float:
        """The held position."""
        return self.position

    @property
    def horizon_s(self) -> float:
        """Constant from the start."""
        return 0.0

    def sample(self, t: float) -> JointSetpoint:
        """Constant position, zero velocity and acceleration."""
        return JointSetpoint(self.position, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Sine:
    """Flexion/extension about ``centre``: amplitude (rad), frequency (Hz), phase (rad).

    The amplitude ramps in over ``ramp_s`` with a quintic, so the first sample is the centre at
    rest whatever the phase; ``ramp_s = 0`` starts at full amplitude (a velocity step unless
    ``cos(phase) = 0``).
    """

    amplitude: float
    centre: float
    frequency_hz: float
    phase: float = 0.0
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        """Refuse values that would make a jump or a NaN."""
        _finite("Sine", amplitude=self.amplitude, centre=self.centre,
                frequency_hz=self.frequency_hz, phase=self.phase, ramp_s=self.ramp_s)
        if not 0.0 <= self.amplitude <= MAX_ANGLE:
            raise ValueError(f"Sine.amplitude must be in [0, π] rad, got {self.amplitude}")
        if not 0.0 < self.frequency_hz <= MAX_FREQUENCY_HZ:
            raise ValueError(f"Sine.frequency_hz must be in (0, {MAX_FREQUENCY_HZ:g}] Hz, got "
                             f"{self.frequency_hz}")
        if not 0.0 <= self.ramp_s <= MAX_DURATION_S:
            raise ValueError(f"Sine.ramp_s must be in [0, {MAX_DURATION_S:g}] s, got {self.ramp_s}")

    @property
    def horizon_s(self) -> float:
        """Ramp plus one period."""
        return self.ramp_s + 1.0 / self.frequency_hz

    def sample(self, t: float) -> JointSetpoint:
        """Analytic position, velocity and acceleration (product rule over the ramp)."""
        t = max(t, 0.0)
        w = TWO_PI * self.frequency_hz
        th = w * t + self.phase
        s, c = math.sin(th), math.cos(th)
        if self.ramp_s > 0.0:
            r, dr, ddr = _ramp(t, self.ramp_s)
        else:
            r, dr, ddr = 1.0, 0.0, 0.0
        a = self.amplitude
        return JointSetpoint(self.centre + a * r * s,
                           a * (dr * s + r * w * c),
                           a * (ddr * s + 2.0 * dr * w * c - r * w * w * s))


@dataclass(frozen=True, slots=True)
class Chirp:
    """A logarithmic sweep about ``centre``: amplitude (rad), ``f_start_hz`` → ``f_end_hz``
    over ``sweep_s``, the amplitude ramped in over the first ``ramp_s`` and out over the last.

    Instantaneous frequency f(t) = f₀ κ^(t/T), κ = f₁/f₀, so every octave gets the same time
    (a frequency response is read on a log axis); phase θ(t) = 2π f₀ T (κ^(t/T) − 1) / ln κ.
    Before the start and after ``sweep_s`` it holds the centre at rest.
    """

    amplitude: float
    centre: float
    f_start_hz: float = 0.1
    f_end_hz: float = 2.0
    sweep_s: float = 60.0
    ramp_s: float = 3.0

    def __post_init__(self) -> None:
        """Refuse a sweep that would jump, run backwards or have no steady part."""
        _finite("Chirp", amplitude=self.amplitude, centre=self.centre,
                f_start_hz=self.f_start_hz, f_end_hz=self.f_end_hz, sweep_s=self.sweep_s,
                ramp_s=self.ramp_s)
        if not 0.0 <= self.amplitude <= MAX_ANGLE:
            raise ValueError(f"Chirp.amplitude must be in [0, π] rad, got {self.amplitude}")
        if not 0.0 < self.f_start_hz < self.f_end_hz <= MAX_FREQUENCY_HZ:
            raise ValueError(f"Chirp needs 0 < f_start_hz < f_end_hz <= {MAX_FREQUENCY_HZ:g} "
                             f"Hz, got {self.f_start_hz} -> {self.f_end_hz}")
        if not 0.0 < self.sweep_s <= MAX_DURATION_S:
            raise ValueError(f"Chirp.sweep_s must be in (0, {MAX_DURATION_S:g}] s, got "
                             f"{self.sweep_s}")
        if not 0.0 <= 2.0 * self.ramp_s <= self.sweep_s:
            raise ValueError(f"Chirp.ramp_s must be in [0, sweep_s / 2], got {self.ramp_s}")

    @property
    def horizon_s(self) -> float:
        """The sweep (then it holds)."""
        return self.sweep_s

    def frequency_hz(self, t: float) -> float:
        """Instantaneous frequency at ``t`` s (f_start before, f_end after the sweep)."""
        t = min(max(t, 0.0), self.sweep_s)
        return self.f_start_hz * (self.f_end_hz / self.f_start_hz) ** (t / self.sweep_s)

    def sample(self, t: float) -> JointSetpoint:
        """Analytic position, velocity and acceleration (product rule over the ramps)."""
        T = self.sweep_s
        if t <= 0.0 or t >= T:
            return JointSetpoint(self.centre, 0.0, 0.0)
        rate = math.log(self.f_end_hz / self.f_start_hz) / T
        f = self.f_start_hz * math.exp(rate * t)
        th = TWO_PI * (f - self.f_start_hz) / rate
        thd = TWO_PI * f
        thdd = thd * rate
        s, c = math.sin(th), math.cos(th)
        if self.ramp_s > 0.0 and t < self.ramp_s:
            r, dr, ddr = _ramp(t, self.ramp_s)
        elif self.ramp_s > 0.0 and t > T - self.ramp_s:
            r, dr, ddr = _ramp(T - t, self.ramp_s)
            dr = -dr
        else:
            r, dr, ddr = 1.0, 0.0, 0.0
        a = self.amplitude
        return JointSetpoint(self.centre + a * r * s,
                             a * (dr * s + r * thd * c),
                             a * (ddr * s + 2.0 * dr * thd * c + r * (thdd * c - thd * thd * s)))


@dataclass(frozen=True, slots=True)
class Waypoint:
    """Move to ``position`` (rad) in ``duration_s`` with a minimum-jerk profile, then hold."""

    position: float
    duration_s: float
    hold_s: float = 0.0

    def __post_init__(self) -> None:
        """A zero-duration move would be a position step."""
        _finite("Waypoint", position=self.position, duration_s=self.duration_s,
                hold_s=self.hold_s)
        if not 0.0 < self.duration_s <= MAX_DURATION_S:
            raise ValueError(f"Waypoint.duration_s must be in (0, {MAX_DURATION_S:g}] s, got "
                             f"{self.duration_s}")
        if not 0.0 <= self.hold_s <= MAX_DURATION_S:
            raise ValueError(f"Waypoint.hold_s must be in [0, {MAX_DURATION_S:g}] s, got "
                             f"{self.hold_s}")


@dataclass(frozen=True, slots=True)
class MinJerk:
    """Minimum-jerk moves from ``start`` through ``waypoints`` (Flash & Hogan 1985).

    Each move is ``q0 + (q1 - q0)(10s³ - 15s⁴ + 6s⁵)``, ``s = τ / T``: zero velocity and
    acceleration at both ends, peak velocity 1.875 |Δq| / T. With ``repeat`` the sequence loops,
    which needs the last waypoint back at ``start`` (else the loop would jump).
    """

    start: float
    waypoints: tuple[Waypoint, ...]
    repeat: bool = False
    _starts: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _total: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Build the segment start times once, so `sample` is a bisect and a polynomial."""
        _finite("MinJerk", start=self.start)
        if not self.waypoints:
            raise ValueError("MinJerk needs at least one waypoint")
        if not all(isinstance(w, Waypoint) for w in self.waypoints):
            raise TypeError("MinJerk.waypoints must be Waypoint objects")
        object.__setattr__(self, "waypoints", tuple(self.waypoints))
        starts, t = [], 0.0
        for w in self.waypoints:
            starts.append(t)
            t += w.duration_s + w.hold_s
        if t > MAX_DURATION_S:
            raise ValueError(f"MinJerk total duration {t:g} s exceeds {MAX_DURATION_S:g} s")
        if self.repeat and abs(self.waypoints[-1].position - self.start) > 1e-9:
            raise ValueError(f"MinJerk with repeat must end at its start {self.start:g} rad, "
                             f"ends at {self.waypoints[-1].position:g} rad")
        object.__setattr__(self, "_starts", tuple(starts))
        object.__setattr__(self, "_total", t)

    @property
    def duration_s(self) -> float:
        """One pass through all waypoints, s."""
        return self._total

    @property
    def centre(self) -> float:
        """Middle of the visited range: scaling shrinks the moves about it."""
        positions = [self.start, *(w.position for w in self.waypoints)]
        return 0.5 * (min(positions) + max(positions))

    @property
    def horizon_s(self) -> float:
        """One pass (then it holds or repeats)."""
        return self._total

    def waypoint_times(self) -> tuple[float, ...]:
        """Times at which each move ends (the extremes of the motion), s."""
        return tuple(s + w.duration_s for s, w in zip(self._starts, self.waypoints, strict=True))

    def sample(self, t: float) -> JointSetpoint:
        """Quintic within a move, constant during holds and after the end (unless repeating)."""
        if t <= 0.0:
            return JointSetpoint(self.start, 0.0, 0.0)
        total = self._total
        if t >= total:
            if not self.repeat:
                return JointSetpoint(self.waypoints[-1].position, 0.0, 0.0)
            t = math.fmod(t, total)
        i = bisect.bisect_right(self._starts, t) - 1
        w = self.waypoints[i]
        q0 = self.start if i == 0 else self.waypoints[i - 1].position
        tau = t - self._starts[i]
        if tau >= w.duration_s:
            return JointSetpoint(w.position, 0.0, 0.0)
        d = w.position - q0
        T = w.duration_s
        s = tau / T
        s2 = s * s
        return JointSetpoint(q0 + d * s2 * s * (10.0 - 15.0 * s + 6.0 * s2),
                           d * 30.0 * s2 * (1.0 - 2.0 * s + s2) / T,
                           d * 60.0 * s * (1.0 - 3.0 * s + 2.0 * s2) / (T * T))


#: Fourier series (degrees, cycle from heel strike) of a *stylised* normal-gait pattern: a
#: periodic cubic spline through key points read off typical adult level-walking curves
#: (Perry & Burnfield, "Gait Analysis", 2nd ed., ch. 4-5; Winter, "Biomechanics and Motor
#: Control of Human Movement", 4th ed., appendix), truncated to 4 (knee) and 5 (ankle)
#: harmonics. Key points (% cycle, °) — knee: 0/5, 13/18 (loading response), 40/5 (terminal
#: stance), 72/60 (swing peak), 97/6; ankle: 0/0, 7/-6, 45/10 (peak dorsiflexion), 64/-15
#: (after toe-off), 90/0. It is a smooth, plausible shape for passive therapy, not normative
#: data. Entries are (a_k, b_k) of a_k cos(2πkφ) + b_k sin(2πkφ), k = 1..; the mean is dropped
#: because `Gait` maps the shape onto its own range.
GAIT_SERIES: Mapping[str, tuple[tuple[float, float], ...]] = {
    "knee": ((-1.111, -19.962), (-14.031, 7.037), (0.223, 3.669), (-1.316, 0.345)),
    "ankle": ((-1.836, 6.248), (1.496, -5.408), (-3.175, -0.156), (2.240, -0.841),
              (0.128, -1.174)),
}
#: Default range the shape is mapped onto: knee flexion 5..60°, ankle -15..+10°.
GAIT_RANGE: Mapping[str, tuple[float, float]] = {
    "knee": (math.radians(5.0), math.radians(60.0)),
    "ankle": (math.radians(-15.0), math.radians(10.0)),
}


def _series(coeffs: tuple[tuple[float, float], ...], phi: float) -> tuple[float, float, float]:
    """Value and first two derivatives (per cycle) of a zero-mean Fourier series at ``phi``."""
    f = df = ddf = 0.0
    for k, (a, b) in enumerate(coeffs, start=1):
        w = TWO_PI * k
        c, s = math.cos(w * phi), math.sin(w * phi)
        f += a * c + b * s
        df += w * (b * c - a * s)
        ddf -= w * w * (a * c + b * s)
    return f, df, ddf


def _series_extremes(coeffs: tuple[tuple[float, float], ...], n: int = 20000) -> tuple[float,
                                                                                      float]:
    values = [_series(coeffs, i / n)[0] for i in range(n)]
    return min(values), max(values)


_GAIT_EXTREMES = {joint: _series_extremes(c) for joint, c in GAIT_SERIES.items()}


@dataclass(frozen=True, slots=True)
class Gait:
    """One joint of the stylised gait pattern, mapped onto [minimum, maximum] (rad).

    The stride period is ``120 / cadence_spm`` s (two steps per stride); ``phase`` shifts the
    cycle (fraction of a stride). The pattern's deviation from its mean ramps in over ``ramp_s``
    (as `Sine`), so it starts at rest at the mean pose. Use the same cadence and phase for both
    joints to keep them coordinated; therapy cadences are far below walking (~100 spm), which
    also keeps the velocities low.
    """

    joint: str
    cadence_spm: float
    minimum: float | None = None
    maximum: float | None = None
    phase: float = 0.0
    ramp_s: float = 0.0
    _gain: float = field(init=False, repr=False, compare=False)
    _mean: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Fill in the default range and precompute the affine map of the shape."""
        if self.joint not in GAIT_SERIES:
            raise ValueError(f"Gait.joint must be one of {', '.join(GAIT_SERIES)}, got "
                             f"{self.joint!r}")
        lo_default, hi_default = GAIT_RANGE[self.joint]
        minimum = lo_default if self.minimum is None else self.minimum
        maximum = hi_default if self.maximum is None else self.maximum
        object.__setattr__(self, "minimum", minimum)
        object.__setattr__(self, "maximum", maximum)
        _finite("Gait", cadence_spm=self.cadence_spm, minimum=minimum, maximum=maximum,
                phase=self.phase, ramp_s=self.ramp_s)
        lo, hi = CADENCE_RANGE_SPM
        if not lo <= self.cadence_spm <= hi:
            raise ValueError(f"Gait.cadence_spm must be in [{lo:g}, {hi:g}], got "
                             f"{self.cadence_spm}")
        if not minimum < maximum:
            raise ValueError(f"Gait.minimum {minimum:g} must be below maximum {maximum:g}")
        if not 0.0 <= self.ramp_s <= MAX_DURATION_S:
            raise ValueError(f"Gait.ramp_s must be in [0, {MAX_DURATION_S:g}] s, got {self.ramp_s}")
        fmin, fmax = _GAIT_EXTREMES[self.joint]
        gain = (maximum - minimum) / (fmax - fmin)
        object.__setattr__(self, "_gain", gain)
        object.__setattr__(self, "_mean", minimum - gain * fmin)

    @property
    def period_s(self) -> float:
        """One stride, s."""
        return 120.0 / self.cadence_spm

    @property
    def centre(self) -> float:
        """Mean of the pattern over a stride (the start pose, and the scaling centre)."""
        return self._mean

    @property
    def horizon_s(self) -> float:
        """Ramp plus one stride."""
        return self.ramp_s + self.period_s

    def sample(self, t: float) -> JointSetpoint:
        """Series value and derivatives (chain rule: dφ/dt = 1 / period)."""
        t = max(t, 0.0)
        rate = 1.0 / self.period_s
        f, df, ddf = _series(GAIT_SERIES[self.joint], t * rate + self.phase)
        g = self._gain
        f, df, ddf = g * f, g * df * rate, g * ddf * rate * rate
        if self.ramp_s > 0.0:
            r, dr, ddr = _ramp(t, self.ramp_s)
        else:
            r, dr, ddr = 1.0, 0.0, 0.0
        return JointSetpoint(self._mean + r * f, dr * f + r * df, ddr * f + 2.0 * dr * df + r * ddf)


@dataclass(frozen=True, slots=True)
class Scaled:
    """A profile's excursion about its centre times ``rom_scale``, then shifted by ``offset``.

    ``rom_scale`` in [0, 1] grows the range of motion session by session; ``offset`` (rad) moves
    the whole exercise (e.g. more flexion). Velocity and acceleration scale with the range.
    """

    profile: Profile
    rom_scale: float = 1.0
    offset: float = 0.0

    def __post_init__(self) -> None:
        """Scaling above 1 would leave the range the exercise was designed (and checked) for."""
        _finite("Scaled", rom_scale=self.rom_scale, offset=self.offset)
        if not 0.0 <= self.rom_scale <= 1.0:
            raise ValueError(f"rom_scale must be in [0, 1], got {self.rom_scale}")
        if abs(self.offset) > MAX_ANGLE:
            raise ValueError(f"offset must be within ±π rad, got {self.offset}")

    @property
    def centre(self) -> float:
        """The shifted centre."""
        return self.profile.centre + self.offset

    @property
    def horizon_s(self) -> float:
        """As the scaled profile."""
        return self.profile.horizon_s

    def waypoint_times(self) -> tuple[float, ...]:
        """The inner profile's extreme times, if it has any."""
        inner = getattr(self.profile, "waypoint_times", None)
        return inner() if inner is not None else ()

    def sample(self, t: float) -> JointSetpoint:
        """``c + k (q - c) + offset``, ``k dq``, ``k ddq``."""
        q, dq, ddq = self.profile.sample(t)
        c = self.profile.centre
        k = self.rom_scale
        return JointSetpoint(c + k * (q - c) + self.offset, k * dq, k * ddq)


@dataclass(frozen=True, slots=True)
class Exercise:
    """A named exercise: one profile per joint, sampled together."""

    name: str
    knee: Profile
    ankle: Profile
    description: str = ""

    def __post_init__(self) -> None:
        """Profiles must be sampleable (duck-typed, so tests may pass their own)."""
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Exercise.name must be a non-empty string, got {self.name!r}")
        for joint in JOINT_NAMES:
            if not callable(getattr(getattr(self, joint), "sample", None)):
                raise TypeError(f"Exercise({self.name}).{joint} has no sample(t)")

    def sample(self, t: float) -> Sample:
        """Both joints at ``t`` s after the start (``t < 0`` holds the start pose)."""
        k = self.knee.sample(t)
        a = self.ankle.sample(t)
        return Sample((k[0], a[0]), (k[1], a[1]), (k[2], a[2]))

    def profile(self, joint: str) -> Profile:
        """The profile of ``joint`` ('knee' or 'ankle')."""
        if joint not in JOINT_NAMES:
            raise KeyError(f"unknown joint {joint!r}; joints: {', '.join(JOINT_NAMES)}")
        return getattr(self, joint)

    @property
    def start_position(self) -> tuple[float, float]:
        """Pose at t = 0: where a start delay holds."""
        return self.sample(0.0).position

    @property
    def horizon_s(self) -> float:
        """Longest per-joint horizon, s."""
        return max(self.knee.horizon_s, self.ankle.horizon_s)

    def scaled(self, rom_scale: float = 1.0,
               offsets: tuple[float, float] = (0.0, 0.0)) -> Exercise:
        """The same exercise with its range scaled about each centre and shifted (knee, ankle)."""
        if rom_scale == 1.0 and offsets[0] == 0.0 and offsets[1] == 0.0:
            return self
        return Exercise(self.name, Scaled(self.knee, rom_scale, offsets[0]),
                        Scaled(self.ankle, rom_scale, offsets[1]), self.description)


# ----- limits ---------------------------------------------------------------------------------


class _Extremes(NamedTuple):
    min_position: float
    t_min: float
    max_position: float
    t_max: float
    max_speed: float
    t_speed: float


def joint_extremes(profile: Profile, step_s: float = 1e-3,
                   max_samples: int = 400_000) -> _Extremes:
    """Sampled extremes of one joint over its horizon, with the times they occur.

    Sampling every ``step_s`` (coarser when the horizon is long) plus the waypoint times of
    min-jerk moves, where their extremes lie exactly.
    """
    horizon = profile.horizon_s
    n = max(1, min(max_samples, math.ceil(horizon / step_s)))
    times = [horizon * i / n for i in range(n + 1)]
    extra = getattr(profile, "waypoint_times", None)
    if extra is not None:
        times.extend(extra())
    q, dq, _ = profile.sample(times[0])  # n >= 1: two times at least
    lo, hi, speed = q, q, abs(dq)
    t_lo = t_hi = t_speed = times[0]
    for t in times[1:]:
        q, dq, _ = profile.sample(t)
        if q < lo:
            lo, t_lo = q, t
        if q > hi:
            hi, t_hi = q, t
        if abs(dq) > speed:
            speed, t_speed = abs(dq), t
    return _Extremes(lo, t_lo, hi, t_hi, speed, t_speed)


def _rad_deg(x: float) -> str:
    return f"{x:.4f} rad ({math.degrees(x):.1f}°)"


def check_limits(exercise: Exercise, limits: Mapping[str, _Limits],
                 source: str = "patient") -> dict[str, _Extremes]:
    """Raise ConfigError unless every sampled position and speed is inside ``limits``.

    Joint limits are independent per joint, so each joint is checked over its own horizon (after
    which it only repeats or holds). Returns the extremes found, for logging.
    """
    found = {}
    for joint in JOINT_NAMES:
        lim = limits[joint]
        ext = joint_extremes(exercise.profile(joint))
        found[joint] = ext
        where = f"exercise {exercise.name}: {joint}"
        if ext.min_position < lim.min_position:
            raise ConfigError(
                f"{where} reaches {_rad_deg(ext.min_position)} at t={ext.t_min:.3f} s, below "
                f"min_position {_rad_deg(lim.min_position)} of {source}")
        if ext.max_position > lim.max_position:
            raise ConfigError(
                f"{where} reaches {_rad_deg(ext.max_position)} at t={ext.t_max:.3f} s, above "
                f"max_position {_rad_deg(lim.max_position)} of {source}")
        if ext.max_speed > lim.max_velocity:
            raise ConfigError(
                f"{where} moves at {ext.max_speed:.3f} rad/s at t={ext.t_speed:.3f} s, above "
                f"max_velocity {lim.max_velocity:g} rad/s of {source}")
    return found


# ----- YAML -----------------------------------------------------------------------------------

class _Limits(Protocol):
    """What `check_limits` reads of a joint's limits (`exo_ros.patient.JointLimits`)."""

    @property
    def min_position(self) -> float: ...
    @property
    def max_position(self) -> float: ...
    @property
    def max_velocity(self) -> float: ...


def _number(key: str, default: Any = REQUIRED, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> Field:
    return Field(key, float, "", default, lo=lo, hi=hi, lo_open=lo_open)


def _angle(f: Section, key: str, default: Any = REQUIRED, lo: float = -MAX_ANGLE,
           hi: float = MAX_ANGLE) -> float:
    """``key`` in rad or ``key_deg`` in degrees (one of them), returned in rad."""
    deg = key + "_deg"
    if key in f and deg in f:
        raise f.error(key, f"give {key} (rad) or {deg} (degrees), not both")
    if deg in f:
        return math.radians(f.get(_number(deg, lo=math.degrees(lo), hi=math.degrees(hi))))
    if key not in f and default is REQUIRED:
        raise f.error(key, f"missing (as {key} in rad or {deg} in degrees)")
    return float(f.get(_number(key, default, lo, hi)))


def _profile(source: str, where: str, joint: str, data: Any) -> Profile:
    try:
        return _build_profile(source, where, joint, data)
    except (ValueError, TypeError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{source}: {where}: {exc}") from None


def _build_profile(source: str, where: str, joint: str, data: Any) -> Profile:
    f = Section(source, where, data)
    kind = f.raw("type")
    if kind == "hold":
        profile: Profile = Hold(_angle(f, "position"))
    elif kind == "sine":
        profile = Sine(amplitude=_angle(f, "amplitude", lo=0.0),
                       centre=_angle(f, "centre"),
                       frequency_hz=f.get(_number("frequency_hz", lo=0.0, hi=MAX_FREQUENCY_HZ,
                                                  lo_open=True)),
                       phase=_angle(f, "phase", 0.0, lo=-TWO_PI, hi=TWO_PI),
                       ramp_s=f.get(_number("ramp_s", 0.0, 0.0, MAX_DURATION_S)))
    elif kind == "chirp":
        profile = Chirp(amplitude=_angle(f, "amplitude", lo=0.0),
                        centre=_angle(f, "centre"),
                        f_start_hz=f.get(_number("f_start_hz", 0.1, 0.0, MAX_FREQUENCY_HZ,
                                                 lo_open=True)),
                        f_end_hz=f.get(_number("f_end_hz", 2.0, 0.0, MAX_FREQUENCY_HZ,
                                               lo_open=True)),
                        sweep_s=f.get(_number("sweep_s", 60.0, 0.0, MAX_DURATION_S,
                                              lo_open=True)),
                        ramp_s=f.get(_number("ramp_s", 3.0, 0.0, MAX_DURATION_S)))
    elif kind == "min_jerk":
        profile = _min_jerk(f)
    elif kind == "gait":
        lo_default, hi_default = GAIT_RANGE[joint]
        minimum = _angle(f, "min", lo_default)
        maximum = _angle(f, "max", hi_default)
        if not minimum < maximum:
            raise f.error("min", f"{math.degrees(minimum):g}° must be below max "
                                 f"{math.degrees(maximum):g}°")
        profile = Gait(joint, f.get(_number("cadence_spm", lo=CADENCE_RANGE_SPM[0],
                                            hi=CADENCE_RANGE_SPM[1])),
                       minimum, maximum,
                       phase=f.get(_number("phase_cycles", 0.0, 0.0, 1.0)),
                       ramp_s=f.get(_number("ramp_s", 0.0, 0.0, MAX_DURATION_S)))
    elif kind is None:
        raise f.error("type", "missing (one of: hold, sine, min_jerk, gait, chirp)")
    else:
        raise f.error("type", f"{kind!r} is not one of: hold, sine, min_jerk, gait, chirp")
    f.finish()
    return profile


def _min_jerk(f: Section) -> MinJerk:
    start = _angle(f, "start")
    repeat = f.get(Field("repeat", bool, "", False))
    raw = f.raw("waypoints")
    if not isinstance(raw, list) or not raw:
        raise f.error("waypoints", f"expected a non-empty list of {{position, duration_s, "
                                   f"hold_s}}, got {raw!r}")
    waypoints = []
    for i, item in enumerate(raw):
        w = Section(f.source, f"{f.where}.waypoints[{i}]", item)
        waypoints.append(Waypoint(_angle(w, "position"),
                                  w.get(_number("duration_s", lo=0.0, hi=MAX_DURATION_S,
                                                lo_open=True)),
                                  w.get(_number("hold_s", 0.0, 0.0, MAX_DURATION_S))))
        w.finish()
    if repeat and abs(waypoints[-1].position - start) > 1e-9:
        raise f.error("repeat", f"a repeating move must end at its start "
                                f"({math.degrees(start):g}°), the last waypoint is at "
                                f"{math.degrees(waypoints[-1].position):g}°")
    try:
        return MinJerk(start, tuple(waypoints), repeat)
    except ValueError as exc:
        raise f.error("waypoints", str(exc)) from None


def parse_exercises(document: Any, source: str) -> dict[str, Exercise]:
    """Validate a loaded exercises document (``exercises: {name: {knee, ankle, description}}``)."""
    if not isinstance(document, Mapping) or "exercises" not in document:
        raise ConfigError(f"{source}: expected a mapping with an 'exercises:' section")
    for key in document:
        if key != "exercises":
            raise ConfigError(f"{source}: {key}: unknown top-level key (only 'exercises')")
    section = document["exercises"]
    if not isinstance(section, Mapping) or not section:
        raise ConfigError(f"{source}: exercises: expected a non-empty mapping of named exercises")
    out: dict[str, Exercise] = {}
    for name, body in section.items():
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{source}: exercises: names must be non-empty strings, "
                              f"got {name!r}")
        f = Section(source, name, body)
        description = f.raw("description", "")
        if not isinstance(description, str):
            raise f.error("description", f"expected a string, got {description!r}")
        profiles = {}
        for joint in JOINT_NAMES:
            if joint not in f:
                raise f.error(joint, "missing (give a profile per joint, e.g. {type: hold, "
                                     "position_deg: 0})")
            profiles[joint] = _profile(source, f"{name}.{joint}", joint, f.raw(joint))
        f.finish()
        out[name] = Exercise(name, profiles["knee"], profiles["ankle"], description)
    return out


def load_exercises(path: str | Path) -> dict[str, Exercise]:
    """Read and validate an exercises file; ConfigError (one line) for anything wrong."""
    return parse_exercises(read_yaml(path), str(path))


def load_exercise(path: str | Path, name: str) -> Exercise:
    """One named exercise of a file; the error lists the names the file has."""
    exercises = load_exercises(path)
    try:
        return exercises[name]
    except KeyError:
        raise ConfigError(f"{path}: exercise {name!r} not found; the file has: "
                          f"{', '.join(exercises)}") from None
