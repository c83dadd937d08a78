"""Range-of-motion and velocity limits as effort bounds: ros2_control's soft-limit law.

The exoskeleton commands torque only, so every limit is expressed as an interval [lo, hi] the
joint torque must lie in. Per joint, with q, q̇ measured and E the effort limit::

    v_lo = clip(−k_p (q − s_lo), −v_max, v_max)      v_hi = clip(−k_p (q − s_hi), −v_max, v_max)
    lo   = clip(G − k_v (q̇ − v_lo), −E, E)          hi   = clip(G − k_v (q̇ − v_hi), −E, E)

then the hard rules, which override the soft law:

    q ≥ max_position → hi ≤ 0,   q ≤ min_position → lo ≥ 0    (never push further out)
    q̇ > v_max       → hi ≤ 0,   q̇ < −v_max       → lo ≥ 0    (beyond v_max only brake)
    lo > hi (rules in conflict) → both = the value of [hi, lo] nearest zero

What that means: away from the soft limits both velocity bounds are ±v_max and the bounds are
±E while |q̇| ≤ v_max − E/k_v. Approaching a soft limit the allowed velocity shrinks linearly
(k_p per second), and past it the velocity bound turns inward, so the bound becomes a
spring-damper −k_v k_p (q − s) − k_v q̇ pushing back.

G is the model's gravity (holding) torque at q (`bias`; ros2_control has none): the soft law
is a velocity servo, and centred on G it spends its authority k_v·v_max on moving the joint,
not on carrying it. Without it a gravity-loaded joint settles inside the soft limit by
G/(k_v k_p), and where k_v is small (a light foot at a slow loop rate: k_v ≤ 0.5 I/dt) the
push-back k_v·v_max (1.1 N·m for a 65 kg ankle at 50 Hz) cannot lift the foot back into its
range at all, so the controller's tracking watchdog trips on a joint the limit itself holds
out of range. The hard rules below still act on the total torque.

Differences from ros2_control's `JointSoftLimiter`: velocities come from the measured q (there
is no position command to use instead); the hard position rule applies whatever the velocity
(ros2_control only while moving outward or at rest); and there is no 1°/s "reach velocity"
servo between the soft and the hard limit, which for a leg would drive it with full effort.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.patient import JointLimits

#: Soft limits sit this far inside the hard limits by default (rad).
DEFAULT_MARGIN = math.radians(5.0)
#: Default k_velocity = this × E / v_max: full effort is available up to ⅔ of v_max.
K_VELOCITY_FACTOR = 3.0
#: Upper bound of the sampled damper gain k_v·dt/I (stable, non-oscillating below 1).
MAX_DAMPER_GAIN = 0.5
#: Upper bound of the sampled spring gain K·dt²/I of the push-back (K = k_v·k_p): (ω·dt)² with
#: ω·dt ≤ 0.14, so that the spring stays well damped with the two or three periods of delay a
#: real loop has (measure → command → motor); beyond it the soft zone rings (in closed loop
#: with two ticks of delay: the foot lifted off its stop rang at 8–12 Hz at 250–500 Hz, and at
#: 50 Hz the fixed E/margin = 172 N·m/rad spring made the whole leg swing).
MAX_SPRING_GAIN = 0.02

#: Reasons a bound was active (bit values shared with `exo_ros.safety.layer.Limited`).
REASON_SOFT = 2
REASON_VELOCITY = 4


@dataclass(frozen=True, slots=True)
class SoftLimits:
    """Soft-limit parameters of one joint (ros2_control names and units).

    k_position (1/s) shrinks the allowed velocity towards a soft limit; k_velocity (N·m·s/rad)
    turns a velocity excess into an effort bound. soft_lower/soft_upper in rad.
    """

    k_position: float
    k_velocity: float
    soft_lower: float
    soft_upper: float

    def __post_init__(self) -> None:
        for name in ("k_position", "k_velocity"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"SoftLimits.{name}={value!r} must be positive and finite")
        for name in ("soft_lower", "soft_upper"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"SoftLimits.{name}={value!r} must be finite")
        if not self.soft_lower < self.soft_upper:
            raise ValueError(
                f"SoftLimits.soft_lower={self.soft_lower} must be below "
                f"soft_upper={self.soft_upper}"
            )

    @classmethod
    def from_hard(
        cls,
        limits: JointLimits,
        *,
        margin: float = DEFAULT_MARGIN,
        max_effort: float | None = None,
        k_velocity: float | None = None,
        inertia: float | None = None,
        period: float | None = None,
    ) -> SoftLimits:
        """Defaults derived from the hard limits, so a patient file needs no extra values.

        Soft limits `margin` inside the hard ones; k_velocity = 3 E/v_max (full effort up to
        ⅔ v_max); k_position = E/(k_velocity·margin), so the push-back reaches full effort E
        at the hard limit (stiffness E/margin). With `inertia` and `period` both given the
        result is `capped_for` that loop: the bound acts as a sampled damper and spring that
        would oscillate on a light joint (the foot) at a slow loop rate.
        """
        if not (math.isfinite(margin) and margin > 0.0):
            raise ValueError(f"margin={margin!r} must be positive and finite")
        if 2.0 * margin >= limits.max_position - limits.min_position:
            raise ValueError(
                f"margin={margin:g} rad leaves no range inside "
                f"[{limits.min_position:g}, {limits.max_position:g}]"
            )
        effort = limits.max_effort if max_effort is None else max_effort
        if not (math.isfinite(effort) and effort > 0.0):
            raise ValueError(f"max_effort={effort!r} must be positive and finite")
        if k_velocity is None:
            k_velocity = K_VELOCITY_FACTOR * effort / limits.max_velocity
        soft = cls(
            k_position=effort / (k_velocity * margin),
            k_velocity=k_velocity,
            soft_lower=limits.min_position + margin,
            soft_upper=limits.max_position - margin,
        )
        if inertia is not None and period is not None:
            soft = soft.capped_for(inertia, period)
        return soft


    def capped_for(self, inertia: float, period: float) -> SoftLimits:
        """These limits made stable for a loop of `period` s on `inertia` kg·m²: k_velocity ≤
        `MAX_DAMPER_GAIN`·I/dt and the push-back stiffness k_velocity·k_position ≤
        `MAX_SPRING_GAIN`·I/dt² (a slower loop gets a softer soft zone, never an oscillating one).
        """
        if not (inertia > 0.0 and period > 0.0):
            raise ValueError(f"inertia={inertia!r}, period={period!r} must be positive")
        k_v = min(self.k_velocity, MAX_DAMPER_GAIN * inertia / period)
        stiffness = min(self.k_velocity * self.k_position,
                        MAX_SPRING_GAIN * inertia / (period * period))
        if k_v == self.k_velocity and stiffness == self.k_velocity * self.k_position:
            return self
        return SoftLimits(stiffness / k_v, k_v, self.soft_lower, self.soft_upper)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def effort_bounds(
    limits: JointLimits, soft: SoftLimits, q: float, qd: float, max_effort: float,
    bias: float = 0.0,
) -> tuple[float, float, int, int]:
    """(lo, hi, lo_reason, hi_reason): the law of the module docstring, with why each bound is
    what it is (REASON_SOFT: range of motion, REASON_VELOCITY: velocity limit); `bias` is G,
    the gravity torque at q. Never lo > hi; non-finite q, q̇ or bias gives (0, 0).
    """
    if not (math.isfinite(q) and math.isfinite(qd) and math.isfinite(bias)) \
            or not max_effort > 0.0:
        return 0.0, 0.0, REASON_SOFT, REASON_SOFT
    vmax = limits.max_velocity
    kp = soft.k_position
    kv = soft.k_velocity
    raw_lo = -kp * (q - soft.soft_lower)
    raw_hi = -kp * (q - soft.soft_upper)
    why_lo = REASON_VELOCITY if raw_lo <= -vmax else REASON_SOFT
    why_hi = REASON_VELOCITY if raw_hi >= vmax else REASON_SOFT
    v_lo = _clip(raw_lo, -vmax, vmax)
    v_hi = _clip(raw_hi, -vmax, vmax)
    lo = _clip(bias - kv * (qd - v_lo), -max_effort, max_effort)
    hi = _clip(bias - kv * (qd - v_hi), -max_effort, max_effort)
    if q >= limits.max_position and hi > 0.0:
        hi, why_hi = 0.0, REASON_SOFT
    if q <= limits.min_position and lo < 0.0:
        lo, why_lo = 0.0, REASON_SOFT
    if qd > vmax and hi > 0.0:
        hi, why_hi = 0.0, REASON_VELOCITY
    if qd < -vmax and lo < 0.0:
        lo, why_lo = 0.0, REASON_VELOCITY
    if lo > hi:
        mid = _clip(0.0, hi, lo)
        lo = hi = mid
    return lo, hi, why_lo, why_hi


def compute_effort_limits(
    limits: JointLimits,
    soft: SoftLimits,
    q: float,
    qd: float,
    max_effort: float | None = None,
    bias: float = 0.0,
) -> tuple[float, float]:
    """(lo, hi) effort bounds (N·m) of one joint; `max_effort` defaults to the hard limit's.

    See the module docstring for the law (`bias`: G). Never lo > hi; non-finite q or q̇ gives
    (0, 0).
    """
    effort = limits.max_effort if max_effort is None else max_effort
    lo, hi, _, _ = effort_bounds(limits, soft, q, qd, effort, bias)
    return lo, hi


def references_clipped(
    q_ref: Sequence[float], limits: Mapping[str, JointLimits] | Sequence[JointLimits]
) -> tuple[float, float]:
    """(knee, ankle) reference clipped into each joint's [min_position, max_position].

    A master leg that moves further than the patient may must not drag the slave into its
    limits. `limits` is a patient's ``limits`` mapping or a (knee, ankle) sequence. Non-finite
    values pass through unchanged so that the safety layer still sees and rejects them.
    """
    if isinstance(limits, Mapping):
        limits = [limits[name] for name in JOINT_NAMES]
    out = []
    for value, lim in zip(q_ref, limits, strict=True):
        out.append(_clip(value, lim.min_position, lim.max_position) if math.isfinite(value)
                   else value)
    return out[0], out[1]
