"""Master–slave control law of the slave leg: scalar math, one call per control tick.

Modes (τ per joint, Ĝ = the patient model's gravity torque, f = gravity fraction)::

    OFF      τ = 0
    GRAVITY  τ = f Ĝ(q)                                   transparent: the leg feels weightless
    FOLLOW   τ = f Ĝ(q) + Kp (q_m − q) + Kd (q̇_m − q̇) [+ M(q) q̈_m + V(q, q̇_m)]
    HOLD     τ = f Ĝ(q) + Kp (q_hold − q) − Kd q̇          q_hold captured when HOLD is entered
    ASSIST   as FOLLOW with Kp, Kd set per tick by the caller (`set_assist_gains`): the
             assist-as-needed stiffness of `exo_ros.control.assist`, capped like Kp and Kd;
             the feedforward scaled by the guidance's share, min(1, Kp_assist / Kp_follow)
             per joint, so that it fades with the stiffness (help only as needed)
    MIRROR_GAIT  the FOLLOW law on the master delayed by half its gait period (the caller,
             `exo_ros.control.tick`, passes the delayed reference: `exo_ros.control.gait`)

The optional feedforward uses the master's velocity and acceleration estimate (not the slave's
noisy ones) and includes the model's viscous friction. Everything here may produce NaN from NaN
input: the safety layer after it rejects that, and limits every torque.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum

from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
from exo_ros.patient import JointLimits

#: Largest gains accepted (knee, ankle): beyond them the loop is stiff enough to hurt.
MAX_KP = (150.0, 50.0)  # N·m/rad
MAX_KD = (10.0, 3.0)  # N·m·s/rad


#: kd·dt/I above this and the sampled D term overshoots its own correction: with loop delay
#: added, the joint oscillates (the safety layer caps its soft-limit damper at the same value).
MAX_SAMPLED_DAMPING = 0.5
#: kp·dt²/I above this ((ω·dt)², ω·dt ≤ 0.25) and the sampled P term, with the two or three
#: periods of delay of a real loop, loses its phase margin: the joint swings.
MAX_SAMPLED_STIFFNESS = 0.0625


def sampled_damping_warnings(
    kd: Sequence[float], inertia: Sequence[float], period: float
) -> list[str]:
    """Why these damping gains are too high for this loop period (empty: fine).

    A D term acts once per `period`: kd·dt/I is the fraction of a velocity error it removes in
    one tick on inertia I (the smallest the joint sees). The defaults are tuned for 500 Hz; the
    light foot makes the ankle the first joint to oscillate on a slower loop.
    """
    out = []
    for name, k, i in zip(JOINT_NAMES, kd, inertia, strict=True):
        ratio = k * period / i
        if ratio > MAX_SAMPLED_DAMPING:
            out.append(
                f"gains.{name}.kd {k:g} N·m·s/rad at {1.0 / period:g} Hz: kd·dt/I = {ratio:.2f} "
                f"on this patient's {name} (I = {i:.4f} kg·m²) exceeds {MAX_SAMPLED_DAMPING:g} "
                f"and would oscillate; raise rate_hz to ≥ "
                f"{k / (MAX_SAMPLED_DAMPING * i):.0f} Hz or lower the kd to ≤ "
                f"{MAX_SAMPLED_DAMPING * i / period:.3g}")
    return out


class Mode(IntEnum):
    """Control modes of the slave leg."""

    OFF = 0
    GRAVITY = 1
    FOLLOW = 2
    HOLD = 3
    ASSIST = 4  # FOLLOW with the adaptive (assist-as-needed) stiffness
    MIRROR_GAIT = 5  # FOLLOW on the master half a gait cycle ago (walking practice)


#: Modes that track the master (engagement blend, master-stale fallback, tracking watchdog).
TRACKING_MODES = (Mode.FOLLOW, Mode.ASSIST, Mode.MIRROR_GAIT)


@dataclass(frozen=True, slots=True)
class ControlGains:
    """PD gains per joint (knee, ankle), feedforward switch and gravity fraction (0..1).

    Defaults: with gravity compensation they track a 0.5 Hz ±20° knee sine within about 2°
    RMS for a 65 kg patient (test_control_closed_loop.py) and stay soft (a 10° knee error
    costs 7 N·m). The damping gives ζ ≈ 0.6 at the knee (65 kg), ~10 % overshoot on a step
    instead of ~40 % with kd = 2, and costs 1.4 N·m at 1 rad/s of velocity error.
    """

    kp: tuple[float, float] = (40.0, 10.0)
    kd: tuple[float, float] = (5.0, 0.7)
    feedforward: bool = False
    gravity_fraction: float = 1.0

    def __post_init__(self) -> None:
        for name, maxima in (("kp", MAX_KP), ("kd", MAX_KD)):
            values = getattr(self, name)
            if not (isinstance(values, tuple) and len(values) == 2):
                raise ValueError(f"ControlGains.{name}={values!r} must be a (knee, ankle) tuple")
            for joint, value, top in zip(JOINT_NAMES, values, maxima, strict=True):
                if not (isinstance(value, (int, float)) and math.isfinite(value)
                        and 0.0 <= value <= top):
                    raise ValueError(f"ControlGains.{name}[{joint}]={value!r} outside [0, {top}]")
        if not isinstance(self.feedforward, bool):
            raise ValueError(f"ControlGains.feedforward={self.feedforward!r} must be a bool")
        f = self.gravity_fraction
        if not (isinstance(f, (int, float)) and math.isfinite(f) and 0.0 <= f <= 1.0):
            raise ValueError(f"ControlGains.gravity_fraction={f!r} outside [0, 1]")


class Controller:
    """The control law with its one piece of state: the mode and the captured hold pose.

    With `limits` (a patient's ``limits``), references are clipped into each joint's range of
    motion, and the reference velocity and acceleration of a clipped joint are zeroed.
    """

    __slots__ = ("_assist_kd", "_assist_kp", "_gains", "_hold", "_kd_cap", "_kp_cap", "_leg",
                 "_limits", "_mode")

    def __init__(
        self,
        leg: JointSpaceLeg,
        gains: ControlGains | None = None,
        limits: Mapping[str, JointLimits] | None = None,
    ) -> None:
        self._leg = leg
        self._gains = gains or ControlGains()
        self._limits = (
            None if limits is None else tuple(
                (limits[n].min_position, limits[n].max_position) for n in JOINT_NAMES)
        )
        self._mode = Mode.OFF
        self._hold = (0.0, 0.0)
        self._kd_cap = (math.inf, math.inf)
        self._kp_cap = (math.inf, math.inf)
        self._assist_kp = self._gains.kp
        self._assist_kd = self._gains.kd

    @property
    def mode(self) -> Mode:
        """The current mode."""
        return self._mode

    @property
    def hold_pose(self) -> tuple[float, float]:
        """(knee, ankle) pose held in HOLD mode (rad)."""
        return self._hold

    @property
    def gains(self) -> ControlGains:
        """The gains in use."""
        return self._gains

    def set_gains(self, gains: ControlGains) -> None:
        """Replace the gains (already validated by `ControlGains`)."""
        if not isinstance(gains, ControlGains):
            raise TypeError(f"gains must be ControlGains, got {type(gains).__name__}")
        self._gains = gains

    def set_reference_range(self, ranges: Sequence[tuple[float, float]]) -> None:
        """Clip references and the hold pose into these (knee, ankle) ranges (rad) instead of
        the hard limits: the safety layer's soft-limit zones, so that the control law never
        pulls the leg into a zone where the soft law pushes it back (two laws fighting at a
        boundary chatter).
        """
        (k_lo, k_hi), (a_lo, a_hi) = ranges
        if not (k_lo < k_hi and a_lo < a_hi):
            raise ValueError(f"reference ranges {ranges!r} must be increasing")
        self._limits = ((float(k_lo), float(k_hi)), (float(a_lo), float(a_hi)))

    def set_damping_cap(self, cap: Sequence[float]) -> None:
        """Upper bound (knee, ankle) on the kd actually applied, N·m·s/rad.

        A sampled D term is stable only while kd·dt/I stays below `MAX_SAMPLED_DAMPING`; the
        caller passes that bound for the period its loop achieves, so a late loop damps less
        instead of oscillating (`exo_ros.control.tick`).
        """
        self._kd_cap = (float(cap[0]), float(cap[1]))

    def set_stiffness_cap(self, cap: Sequence[float]) -> None:
        """Upper bound (knee, ankle) on the kp actually applied, N·m/rad: like the damping
        cap, for the period the caller's loop achieves (`MAX_SAMPLED_STIFFNESS`).
        """
        self._kp_cap = (float(cap[0]), float(cap[1]))

    def set_assist_gains(self, kp: Sequence[float], kd: Sequence[float]) -> None:
        """The (knee, ankle) stiffness and damping ASSIST applies (before the caps): the caller
        adapts them (`exo_ros.control.assist`) and keeps them within MAX_KP / MAX_KD.
        """
        self._assist_kp = (float(kp[0]), float(kp[1]))
        self._assist_kd = (float(kd[0]), float(kd[1]))

    def clip_reference(self, q_ref: Sequence[float]) -> tuple[float, float]:
        """`q_ref` clipped into the reference range: the pose FOLLOW and ASSIST really track."""
        return self._clip(q_ref[0], q_ref[1])

    @property
    def applied_kp(self) -> tuple[float, float]:
        """The stiffness gains in effect: the configured kp (in ASSIST the adaptive one),
        capped by `set_stiffness_cap`.
        """
        kp0, kp1 = self._assist_kp if self._mode == Mode.ASSIST else self._gains.kp
        c0, c1 = self._kp_cap
        return (kp0 if kp0 < c0 else c0), (kp1 if kp1 < c1 else c1)

    @property
    def applied_kd(self) -> tuple[float, float]:
        """The damping gains in effect: the configured kd (in ASSIST the adaptive one), capped
        by `set_damping_cap`.
        """
        kd0, kd1 = self._assist_kd if self._mode == Mode.ASSIST else self._gains.kd
        c0, c1 = self._kd_cap
        return (kd0 if kd0 < c0 else c0), (kd1 if kd1 < c1 else c1)

    def set_mode(self, mode: Mode, q_now: Sequence[float] | None = None) -> None:
        """Switch mode; entering HOLD captures `q_now` (clipped into range) as the pose to hold.

        Raises ValueError when HOLD gets no finite pose: holding an unknown pose is never
        what the caller meant.
        """
        mode = Mode(mode)
        if mode == Mode.HOLD:
            if q_now is None or not all(math.isfinite(v) for v in q_now):
                raise ValueError(f"HOLD needs a finite measured pose, got {q_now!r}")
            self._hold = self._clip(q_now[0], q_now[1])
        self._mode = mode

    def _clip(self, knee: float, ankle: float) -> tuple[float, float]:
        if self._limits is None:
            return knee, ankle
        (k_lo, k_hi), (a_lo, a_hi) = self._limits
        return min(max(knee, k_lo), k_hi), min(max(ankle, a_lo), a_hi)

    def compute(
        self,
        q: Sequence[float],
        qd: Sequence[float],
        q_ref: Sequence[float],
        qd_ref: Sequence[float],
        qdd_ref: Sequence[float] | None = None,
    ) -> tuple[float, float]:
        """(knee, ankle) torques (N·m) for measured q, q̇ and the master's q_m, q̇_m, q̈_m.

        `q_ref`, `qd_ref`, `qdd_ref` are used in FOLLOW, ASSIST and MIRROR_GAIT only (HOLD uses
        its own pose); MIRROR_GAIT is the FOLLOW law on whatever reference it is given.
        """
        mode = self._mode
        if mode == Mode.OFF:
            return 0.0, 0.0
        g = self._gains
        q0, q1 = q
        f = g.gravity_fraction
        if f > 0.0:
            g0, g1 = self._leg.gravity_torque(q0, q1)
            g0 *= f
            g1 *= f
        else:
            g0 = g1 = 0.0
        if mode == Mode.GRAVITY:
            return g0, g1
        qd0, qd1 = qd
        kp0, kp1 = self.applied_kp
        kd0, kd1 = self.applied_kd
        if mode == Mode.HOLD:
            h0, h1 = self._hold
            return g0 + kp0 * (h0 - q0) - kd0 * qd0, g1 + kp1 * (h1 - q1) - kd1 * qd1
        # FOLLOW, ASSIST, MIRROR_GAIT
        r0, r1 = q_ref
        v0, v1 = qd_ref
        a0, a1 = (0.0, 0.0) if qdd_ref is None else qdd_ref
        if self._limits is not None:
            c0, c1 = self._clip(r0, r1)
            if c0 != r0:
                r0, v0, a0 = c0, 0.0, 0.0
            if c1 != r1:
                r1, v1, a1 = c1, 0.0, 0.0
        t0 = g0 + kp0 * (r0 - q0) + kd0 * (v0 - qd0)
        t1 = g1 + kp1 * (r1 - q1) + kd1 * (v1 - qd1)
        if g.feedforward:
            i0, i1 = self._leg.inverse((q0, q1), (v0, v1), (a0, a1))
            s0, s1 = self._leg.gravity_torque(q0, q1)
            f0 = f1 = 1.0
            if mode == Mode.ASSIST:  # the feedforward is guidance too: it fades with Kp
                f0, f1 = self.assist_share
            t0 += f0 * (i0 - s0)
            t1 += f1 * (i1 - s1)
        return t0, t1

    @property
    def assist_share(self) -> tuple[float, float]:
        """ASSIST's guidance as a share of the follow mode's (knee, ankle): the applied kp over
        the configured follow kp, within [0, 1] (1 where the follow kp is 0); what ASSIST
        scales the feedforward by.
        """
        out = []
        for applied, full in zip(self.applied_kp, self._gains.kp, strict=True):
            out.append(1.0 if full <= 0.0 else min(1.0, max(0.0, applied / full)))
        return out[0], out[1]
