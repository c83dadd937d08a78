"""Two-link pendulum dynamics of shank + foot: M(q) q̈ + V(q, q̇) + G(q) = τ.

Internal (paper) frame: θ1 is the shank angle from the horizontal (hanging = −π/2), θ2 the foot
angle relative to the shank (foot in line with the shank = 0), both counter-clockwise positive,
gravity along −y. Everything here is scalar `math`: at 2×2 a numpy call costs more than the
arithmetic, and these functions run every control tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from exo_ros.model.anthropometry import (
    AddedMasses,
    MeasuredSegments,
    SegmentTable,
    compute_anthropometry,
)

#: Gravity used by the paper (m/s²).
PAPER_GRAVITY = 9.8
#: Viscous joint friction used by the paper (N·m·s/rad).
PAPER_FRICTION = 0.3

Vec2 = tuple[float, float]
Mat2 = tuple[tuple[float, float], tuple[float, float]]


@dataclass(frozen=True, slots=True)
class LegModel:
    """Constant description of the leg (SI units). Link 1 = shank, link 2 = foot.

    `lc1`, `lc2` are the distances from the proximal joint to each link's centre of mass,
    `inertia1`, `inertia2` the moments of inertia about those centres.

    `gravity_scale1`, `gravity_scale2` are identified corrections of the gravity torque
    (`exo_ros.model.identify`), 1 = the body model as it is: the first multiplies the moment
    only the knee carries, a = g (m1 lc1 + m2 L1) (the shank, and the foot's weight at the
    ankle), the second the foot's moment about the ankle, b = g m2 lc2, which both joints
    carry. They leave M, V and the inertial terms alone.
    """

    length1: float
    length2: float
    mass1: float
    mass2: float
    lc1: float
    lc2: float
    inertia1: float
    inertia2: float
    friction1: float = PAPER_FRICTION
    friction2: float = PAPER_FRICTION
    gravity: float = PAPER_GRAVITY
    gravity_scale1: float = 1.0
    gravity_scale2: float = 1.0

    def __post_init__(self) -> None:
        for name in ("length1", "length2", "mass1", "mass2", "lc1", "lc2", "inertia1", "inertia2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"LegModel.{name}={value} must be positive and finite")
        for name in ("friction1", "friction2", "gravity"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"LegModel.{name}={value} must be non-negative and finite")
        for name in ("gravity_scale1", "gravity_scale2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"LegModel.{name}={value} must be positive and finite")

    @classmethod
    def from_anthropometrics(
        cls,
        mass_kg: float,
        height_m: float,
        *,
        added: AddedMasses | None = None,
        table: SegmentTable | str = "paper",
        friction: tuple[float, float] = (PAPER_FRICTION, PAPER_FRICTION),
        gravity: float = PAPER_GRAVITY,
        measured: MeasuredSegments | None = None,
        gravity_scale: tuple[float, float] = (1.0, 1.0),
    ) -> LegModel:
        """The patient's leg model from body mass and height (the paper's pipeline), with
        `measured` segment fields replacing their estimates.
        """
        a = compute_anthropometry(mass_kg, height_m, added, table, measured)
        return cls(
            length1=a.shank_length,
            length2=a.foot_length,
            mass1=a.shank_mass,
            mass2=a.foot_mass,
            lc1=a.shank_com,
            lc2=a.foot_com,
            inertia1=a.shank_inertia,
            inertia2=a.foot_inertia,
            friction1=friction[0],
            friction2=friction[1],
            gravity=gravity,
            gravity_scale1=gravity_scale[0],
            gravity_scale2=gravity_scale[1],
        )

    def scaled(self, mass_scale: float) -> LegModel:
        """The same leg with every mass and inertia scaled: a model-error knob for the plant."""
        if not (math.isfinite(mass_scale) and mass_scale > 0.0):
            raise ValueError(f"mass_scale={mass_scale} must be positive")
        return LegModel(
            length1=self.length1,
            length2=self.length2,
            mass1=self.mass1 * mass_scale,
            mass2=self.mass2 * mass_scale,
            lc1=self.lc1,
            lc2=self.lc2,
            inertia1=self.inertia1 * mass_scale,
            inertia2=self.inertia2 * mass_scale,
            friction1=self.friction1,
            friction2=self.friction2,
            gravity=self.gravity,
            gravity_scale1=self.gravity_scale1,
            gravity_scale2=self.gravity_scale2,
        )

    @property
    def coefficients(self) -> Coefficients:
        """Constant coefficients of M, V and G in the form of the paper's Eq. (28)."""
        return Coefficients.of(self)


@dataclass(frozen=True, slots=True)
class Coefficients:
    """M, V, G written as constants times trigonometric terms (paper's Eq. (28) form).

    M11 = M11_const + M11_cos cos θ2, M12 = M12_const + M12_cos cos θ2, M22 = M22;
    V1 = V1_sin_th1d_th2d sin θ2 θ̇1θ̇2 + V1_sin_th2d2 sin θ2 θ̇2² + b1 θ̇1;
    V2 = V2_sin_th1d2 sin θ2 θ̇1² + b2 θ̇2;
    G1 = G1_cos_th1 cos θ1 + G1_cos_th12 cos(θ1+θ2), G2 = G2_cos_th12 cos(θ1+θ2).
    """

    M11_const: float
    M11_cos: float
    M12_const: float
    M12_cos: float
    M22: float
    V1_sin_th1d_th2d: float
    V1_sin_th2d2: float
    V2_sin_th1d2: float
    b1: float
    b2: float
    G1_cos_th1: float
    G1_cos_th12: float
    G2_cos_th12: float

    @classmethod
    def of(cls, leg: LegModel) -> Coefficients:
        """Coefficients from the Lagrangian of the two-link pendulum."""
        h = leg.mass2 * leg.length1 * leg.lc2
        m22 = leg.inertia2 + leg.mass2 * leg.lc2**2
        m11 = leg.inertia1 + leg.mass1 * leg.lc1**2 + leg.mass2 * leg.length1**2 + m22
        g = leg.gravity
        foot = g * leg.mass2 * leg.lc2 * leg.gravity_scale2
        return cls(
            M11_const=m11,
            M11_cos=2.0 * h,
            M12_const=m22,
            M12_cos=h,
            M22=m22,
            V1_sin_th1d_th2d=-2.0 * h,
            V1_sin_th2d2=-h,
            V2_sin_th1d2=h,
            b1=leg.friction1,
            b2=leg.friction2,
            G1_cos_th1=g * (leg.mass1 * leg.lc1 + leg.mass2 * leg.length1) * leg.gravity_scale1,
            G1_cos_th12=foot,
            G2_cos_th12=foot,
        )


class LegDynamics:
    """Fast evaluation of the leg's dynamics; built once per model, called every tick.

    Holds the model's constant coefficients as plain floats so each call is a handful of
    multiplications (about a microsecond in CPython).
    """

    __slots__ = ("_a", "_b", "_b1", "_b2", "_h", "_m11", "_m22", "model")

    def __init__(self, model: LegModel) -> None:
        self.model = model
        c = Coefficients.of(model)
        self._m11 = c.M11_const
        self._h = c.M12_cos  # m2 L1 lc2
        self._m22 = c.M22
        self._b1 = c.b1
        self._b2 = c.b2
        self._a = c.G1_cos_th1
        self._b = c.G2_cos_th12

    def mass_matrix(self, q2: float) -> Mat2:
        """M(q): depends on the relative foot angle only."""
        hc = self._h * math.cos(q2)
        m12 = self._m22 + hc
        return ((self._m11 + 2.0 * hc, m12), (m12, self._m22))

    def coriolis_friction(self, q2: float, qd1: float, qd2: float) -> Vec2:
        """V(q, q̇): Coriolis, centripetal and viscous friction torques."""
        hs = self._h * math.sin(q2)
        return (
            -hs * qd2 * (2.0 * qd1 + qd2) + self._b1 * qd1,
            hs * qd1 * qd1 + self._b2 * qd2,
        )

    def gravity(self, q1: float, q2: float) -> Vec2:
        """G(q): the torques gravity exerts, i.e. what holds the leg still (static τ = G)."""
        foot = self._b * math.cos(q1 + q2)
        return (self._a * math.cos(q1) + foot, foot)

    def forward(
        self, q1: float, q2: float, qd1: float, qd2: float, tau1: float, tau2: float
    ) -> Vec2:
        """q̈ = M⁻¹ (τ − V − G), with the true 2×2 inverse (the paper inverts element-wise)."""
        s2 = math.sin(q2)
        hc = self._h * math.cos(q2)
        hs = self._h * s2
        m22 = self._m22
        m12 = m22 + hc
        m11 = self._m11 + 2.0 * hc
        foot = self._b * math.cos(q1 + q2)
        v1 = -hs * qd2 * (2.0 * qd1 + qd2) + self._b1 * qd1
        r1 = tau1 - v1 - (self._a * math.cos(q1) + foot)
        r2 = tau2 - (hs * qd1 * qd1 + self._b2 * qd2) - foot
        det = m11 * m22 - m12 * m12
        return ((m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det)

    def inverse(
        self, q1: float, q2: float, qd1: float, qd2: float, qdd1: float, qdd2: float
    ) -> Vec2:
        """τ = M q̈ + V + G."""
        (m11, m12), (_, m22) = self.mass_matrix(q2)
        v1, v2 = self.coriolis_friction(q2, qd1, qd2)
        g1, g2 = self.gravity(q1, q2)
        return (m11 * qdd1 + m12 * qdd2 + v1 + g1, m12 * qdd1 + m22 * qdd2 + v2 + g2)

    def kinetic_energy(self, q2: float, qd1: float, qd2: float) -> float:
        """T = ½ q̇ᵀ M q̇ (J)."""
        (m11, m12), (_, m22) = self.mass_matrix(q2)
        return 0.5 * (m11 * qd1 * qd1 + 2.0 * m12 * qd1 * qd2 + m22 * qd2 * qd2)

    def potential_energy(self, q1: float, q2: float) -> float:
        """U relative to the knee height (J); its gradient is G (gravity scales included)."""
        return self._a * math.sin(q1) + self._b * math.sin(q1 + q2)

    def energy(self, q1: float, q2: float, qd1: float, qd2: float) -> float:
        """Total mechanical energy (J): conserved when friction and torques are zero."""
        return self.kinetic_energy(q2, qd1, qd2) + self.potential_energy(q1, q2)

    def equilibrium(self, tau1: float, tau2: float, *, near_q1: float = -math.pi / 2) -> Vec2:
        """Static pose (q1, q2) where constant torques balance gravity (stable branch).

        From G(q) = τ: b cos(q1+q2) = τ2 and a cos q1 = τ1 − τ2. Raises ValueError when no
        equilibrium exists (a torque larger than gravity can balance).
        """
        c1 = (tau1 - tau2) / self._a
        c12 = tau2 / self._b
        if abs(c1) > 1.0 or abs(c12) > 1.0:
            raise ValueError(f"no static equilibrium for tau=({tau1}, {tau2}) N·m")
        q1 = -math.acos(c1) if near_q1 < 0.0 else math.acos(c1)
        q12 = -math.acos(c12)  # foot below horizontal: the stable branch
        return q1, q12 - q1
