"""The patient's own joint torque (participation), estimated from the slave leg's measurements.

Why: assist-as-needed, progress reports and the therapist's view all need to know how much of a
movement the patient makes. The motors measure their own torque; the rest of what the leg
needed to move as it did is the patient's:

    τ_patient = M(q) q̈ + V(q, q̇) + G(q) [+ Coulomb friction] − τ_motor

with the controller's patient model (`JointSpaceLeg`: inertia, Coriolis, gravity and the
patient file's viscous friction; Coulomb friction only if given, the patient file has none).

**How q̈ is avoided.** The estimator differentiates the generalised momentum p = M(q) q̇ instead of
q̇ alone: ṗ = M q̈ + Ṁ q̇, so τ_patient = ṗ + β(q, q̇) + G(q) [+ Coulomb] − τ_motor with
β = V − Ṁ q̇ (β₁ = b₁ θ̇₁, β₂ = h sin θ₂ θ̇₁ (θ̇₁ + θ̇₂) + b₂ θ̇₂ in the model frame). That is the
filtered derivative of the velocity, weighted by M(q), and exact even where M changes with the
ankle angle.

**The filter.** One first-order low-pass of time constant T (`filter_tau`) acts on the whole
residual: the derivative of p is the backward difference between consecutive samples, every
other term the mean of the same two samples (the same interval, so the terms stay
time-aligned), and that interval's value enters y ← y + α (raw − y) with α = 1 − exp(−Δt/T) for
the stamped Δt. On a motion consistent with the model the output is the true patient torque
through 1/(T s + 1): it lags by T (a ramp's estimate runs T behind; at f Hz the phase lag is
atan(2π f T) and the amplitude 1/√(1 + (2π f T)²)); the default T = 20 ms gives 3.6° and
−0.2 % at 0.5 Hz, and about 4 % of a 0.5 Hz sine's amplitude as RMS error.

**Bad input.** The estimate *holds* its last value (none before the first valid pair) over
every sample it *skips*: one with a non-finite position, velocity, effort or stamp (or values
so large that the arithmetic overflows), after which the next good sample only restarts the
difference, and one with a repeated or older stamp, which is ignored. A gap longer than
`MAX_GAP` restarts the difference the same way: nothing is ever differentiated across a gap.
The output is never NaN or inf.

Scalar math, no ROS, one call per slave sample (not per control tick: the estimate is a function
of the measured samples, and a tick that saw no new sample has nothing new to differentiate).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from exo_ros.model.dynamics import Coefficients
from exo_ros.model.joint_space import JointSpaceLeg

__all__ = ["DEFAULT_FILTER_TAU", "FILTER_TAU_RANGE", "MAX_GAP", "ParticipationEstimator"]

#: Default low-pass time constant, s: the estimate's lag.
DEFAULT_FILTER_TAU = 0.02
#: Accepted time constants, s.
FILTER_TAU_RANGE = (0.002, 1.0)
#: Samples further apart than this (s) are not differentiated across (the estimate holds).
MAX_GAP = 0.1


def _check_tau(tau: float) -> float:
    lo, hi = FILTER_TAU_RANGE
    if isinstance(tau, bool) or not isinstance(tau, int | float) or not (
            math.isfinite(tau) and lo <= tau <= hi):
        raise ValueError(f"participation filter_tau {tau!r} outside [{lo:g}, {hi:g}] s")
    return float(tau)


class ParticipationEstimator:
    """τ_patient from measured (q, q̇, τ_motor) samples and the patient model; see the module."""

    __slots__ = ("_a", "_b", "_b1", "_b2", "_coulomb", "_estimate", "_h", "_m11", "_m22",
                 "_pitch", "_prev", "_stamp", "_tau", "_vs", "samples", "skipped")

    def __init__(self, leg: JointSpaceLeg, filter_tau: float = DEFAULT_FILTER_TAU, *,
                 coulomb: tuple[float, float] = (0.0, 0.0),
                 coulomb_velocity: float = 0.05) -> None:
        """`leg`: the controller's patient model; `coulomb` (knee, ankle) N·m smoothed with
        tanh(q̇ / `coulomb_velocity`), as the simulated plant models it.
        """
        self._tau = _check_tau(filter_tau)
        if len(coulomb) != 2 or not all(math.isfinite(c) and c >= 0.0 for c in coulomb):
            raise ValueError(f"coulomb {coulomb!r}: two finite values >= 0, N·m")
        if not (math.isfinite(coulomb_velocity) and coulomb_velocity > 0.0):
            raise ValueError(f"coulomb_velocity {coulomb_velocity!r} must be > 0 rad/s")
        c = Coefficients.of(leg.model)
        self._m11, self._h, self._m22 = c.M11_const, c.M12_cos, c.M22
        self._b1, self._b2 = c.b1, c.b2
        self._a, self._b = c.G1_cos_th1, c.G2_cos_th12
        self._pitch = leg.frame.thigh_pitch
        self._coulomb = (float(coulomb[0]), float(coulomb[1]))
        self._vs = float(coulomb_velocity)
        self._estimate: tuple[float, float] | None = None
        # (momentum knee, ankle; static residual knee, ankle) of the previous good sample,
        # anatomical signs; None: the next good sample starts a new difference.
        self._prev: tuple[float, float, float, float] | None = None
        self._stamp = math.nan
        self.samples = 0  # samples that updated the estimate
        self.skipped = 0  # samples skipped (non-finite, repeated or out-of-order stamp)

    @property
    def filter_tau(self) -> float:
        """The low-pass time constant (s): the estimate's lag."""
        return self._tau

    @filter_tau.setter
    def filter_tau(self, tau: float) -> None:
        self._tau = _check_tau(tau)

    @property
    def estimate(self) -> tuple[float, float] | None:
        """The latest (knee, ankle) patient torque, N·m (None before the first valid pair)."""
        return self._estimate

    def reset(self) -> None:
        """Forget everything (the next two good samples start a new estimate)."""
        self._estimate = None
        self._prev = None
        self._stamp = math.nan

    def update(self, stamp: float, position: Sequence[float], velocity: Sequence[float],
               effort: Sequence[float]) -> tuple[float, float] | None:
        """One measured sample, taken at `stamp` (s, the sender's clock); returns the estimate
        (held on a skipped sample, None before the first valid pair).
        """
        knee, ankle = position[0], position[1]
        wk, wa = velocity[0], velocity[1]
        ek, ea = effort[0], effort[1]
        if not (math.isfinite(knee) and math.isfinite(ankle) and math.isfinite(wk)
                and math.isfinite(wa) and math.isfinite(ek) and math.isfinite(ea)
                and math.isfinite(stamp)):
            self.skipped += 1
            self._prev = None
            return self._estimate
        dt = stamp - self._stamp
        if dt <= 0.0:  # the same sample again, or one older than the last
            self.skipped += 1
            return self._estimate
        # Model frame: θ1 = pitch − knee, θ2 = ankle + π/2, θ̇1 = −knee rate; τ_knee = −τ1.
        q1 = self._pitch - knee
        q2 = ankle + 0.5 * math.pi
        w1 = -wk
        hc = self._h * math.cos(q2)
        hs = self._h * math.sin(q2)
        m12 = self._m22 + hc
        p1 = (self._m11 + 2.0 * hc) * w1 + m12 * wa
        p2 = m12 * w1 + self._m22 * wa
        foot = self._b * math.cos(q1 + q2)
        s1 = self._b1 * w1 + self._a * math.cos(q1) + foot  # β1 + G1
        s2 = hs * w1 * (w1 + wa) + self._b2 * wa + foot  # β2 + G2
        # Anatomical: momentum and static residual (what the motor and friction leave over).
        r_k = -s1 - ek
        r_a = s2 - ea
        ck, ca = self._coulomb
        if ck:
            r_k += ck * math.tanh(wk / self._vs)
        if ca:
            r_a += ca * math.tanh(wa / self._vs)
        if not math.isfinite(p1 + p2 + r_k + r_a):  # absurd but finite input overflowed
            self.skipped += 1
            self._prev = None
            return self._estimate
        current = (-p1, p2, r_k, r_a)
        prev = self._prev
        self._prev = current
        self._stamp = stamp
        if prev is None or dt > MAX_GAP:
            return self._estimate
        raw_k = (current[0] - prev[0]) / dt + 0.5 * (r_k + prev[2])
        raw_a = (current[1] - prev[1]) / dt + 0.5 * (r_a + prev[3])
        est = self._estimate
        if est is None:
            new = (raw_k, raw_a)
        else:
            alpha = 1.0 - math.exp(-dt / self._tau)
            new = (est[0] + alpha * (raw_k - est[0]), est[1] + alpha * (raw_a - est[1]))
        if not (math.isfinite(new[0]) and math.isfinite(new[1])):
            self.skipped += 1  # a difference too large for a float: hold
            self._prev = None
            return est
        self._estimate = new
        self.samples += 1
        return new
