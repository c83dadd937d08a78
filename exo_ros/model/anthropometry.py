"""Patient anthropometry: segment lengths, masses and inertias from body mass and height.

The pipeline is the paper's (Hanavan frustum segments, Drillis & Contini lengths, density from
the ponderal index), with its errata fixed; see docs/model.md for each step and where we differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

#: Drillis & Contini segment lengths as fractions of body height.
SHANK_LENGTH_FRACTION = 0.246
FOOT_LENGTH_FRACTION = 0.152
#: Hanavan radius ratios (small end / large end) measured by the paper's authors.
SHANK_RADIUS_RATIO = 1.0 / 1.54
FOOT_RADIUS_RATIO = 0.77


@dataclass(frozen=True, slots=True)
class SegmentTable:
    """Mass fractions of body mass and centre-of-mass positions (fraction of length from the
    proximal joint) for the shank and the foot. Segment parameters are the largest error source
    in gravity compensation, so the table is data the user chooses, not a constant.
    """

    name: str
    source: str
    shank_mass_fraction: float
    foot_mass_fraction: float
    shank_com_fraction: float = 0.5
    foot_com_fraction: float = 0.5

    def __post_init__(self) -> None:
        for field in ("shank_mass_fraction", "foot_mass_fraction"):
            value = getattr(self, field)
            if not 0.0 < value < 0.2:
                raise ValueError(f"{self.name}: {field}={value} outside (0, 0.2)")
        for field in ("shank_com_fraction", "foot_com_fraction"):
            value = getattr(self, field)
            if not 0.0 < value < 1.0:
                raise ValueError(f"{self.name}: {field}={value} outside (0, 1)")


SEGMENT_TABLES: dict[str, SegmentTable] = {
    table.name: table
    for table in (
        SegmentTable(
            "paper",
            "Dempster fractions as the paper's numbers use them (shank 0.0465, foot 0.0145), "
            "centres of mass at mid-length",
            0.0465,
            0.0145,
        ),
        SegmentTable(
            "winter",
            "Winter, Biomechanics and Motor Control of Human Movement, 4th ed., Table 4.1",
            0.0465,
            0.0145,
            shank_com_fraction=0.433,
            foot_com_fraction=0.50,
        ),
        SegmentTable(
            "de_leva_male",
            "de Leva 1996, J. Biomech. 29(9), Table 4 (male)",
            0.0433,
            0.0137,
            shank_com_fraction=0.4459,
            foot_com_fraction=0.4415,
        ),
        SegmentTable(
            "de_leva_female",
            "de Leva 1996, J. Biomech. 29(9), Table 4 (female)",
            0.0481,
            0.0129,
            shank_com_fraction=0.4416,
            foot_com_fraction=0.4014,
        ),
    )
}


def segment_table(name: str) -> SegmentTable:
    """Look a segment table up by name, with an error that lists the valid names."""
    try:
        return SEGMENT_TABLES[name]
    except KeyError:
        valid = ", ".join(sorted(SEGMENT_TABLES))
        raise ValueError(f"unknown segment table {name!r}; valid: {valid}") from None


@dataclass(frozen=True, slots=True)
class AddedMasses:
    """Exoskeleton masses carried by each link (kg), placed like the segment's own mass.

    Paper defaults: the structure (0.13 kg) on the shank; the ankle motor and gear (0.57 kg) plus
    structure (0.13 kg) on the foot. The knee motor sits on the thigh and does not load the shank.
    """

    shank_kg: float = 0.13
    foot_kg: float = 0.57 + 0.13

    def __post_init__(self) -> None:
        for field in ("shank_kg", "foot_kg"):
            value = getattr(self, field)
            if not (math.isfinite(value) and 0.0 <= value <= 20.0):
                raise ValueError(f"added mass {field}={value} outside [0, 20] kg")


#: The fields a patient file may give per segment, measured (e.g. from DXA, a pendulum test or a
#: tape): each replaces the anthropometric estimate of that one field.
SEGMENT_FIELDS: tuple[str, ...] = ("length_m", "mass_kg", "com_m", "inertia_kgm2")


FIELD_UNITS = {"length_m": "m", "mass_kg": "kg", "com_m": "m", "inertia_kgm2": "kg·m²"}
#: How each field is estimated when it is not measured.
ESTIMATED_BY = {
    "length_m": "Drillis & Contini fraction of height",
    "mass_kg": "segment table fraction of body mass",
    "com_m": "segment table fraction of the length",
    "inertia_kgm2": "Hanavan frustum, Eq. (5), of the segment alone",
}


@dataclass(frozen=True, slots=True)
class SegmentMeasurement:
    """Measured parameters of one body segment (None = not measured: the estimate is used).

    All of the patient's body segment alone: the exoskeleton's mass is `AddedMasses`. `com_m`
    is the distance of the centre of mass from the proximal joint (knee for the shank, ankle
    for the foot); `inertia_kgm2` the transverse moment of inertia about that centre; the foot's
    `length_m` is the ankle-to-toe lever of the model (L2), not the shoe size.
    """

    length_m: float | None = None
    mass_kg: float | None = None
    com_m: float | None = None
    inertia_kgm2: float | None = None

    def __post_init__(self) -> None:
        for field in SEGMENT_FIELDS:
            value = getattr(self, field)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"measured {field}={value} must be positive and finite")

    @property
    def given(self) -> tuple[str, ...]:
        """The measured fields."""
        return tuple(f for f in SEGMENT_FIELDS if getattr(self, f) is not None)


@dataclass(frozen=True, slots=True)
class MeasuredSegments:
    """What was measured of the shank and the foot (any subset, field by field)."""

    shank: SegmentMeasurement = SegmentMeasurement()
    foot: SegmentMeasurement = SegmentMeasurement()

    @property
    def given(self) -> tuple[str, ...]:
        """Measured fields as "shank.mass_kg", ...."""
        return tuple(f"{seg}.{f}" for seg in ("shank", "foot")
                     for f in getattr(self, seg).given)


def ponderal_index(mass_kg: float, height_m: float) -> float:
    """Ponderal index c = H / W^(1/3) (m/kg^(1/3)), not the "ratio" the paper's text says."""
    return height_m / mass_kg ** (1.0 / 3.0)


def body_density(mass_kg: float, height_m: float) -> float:
    """Drillis & Contini average body density in kg/m³ (the paper's Eq. (4) gives kg/L)."""
    return (0.69 + 0.9 * ponderal_index(mass_kg, height_m)) * 1000.0


def frustum_inertia(mass: float, density: float, length: float, radius_ratio: float) -> float:
    """Moment of inertia (kg·m²) of a solid frustum about a transverse axis through its centroid.

    Eq. (5) of the paper. It depends only on mass, density, length and the ratio of the radii;
    the absolute radii follow from the mass and density.
    """
    mu = radius_ratio
    s2 = 1.0 + mu + mu * mu
    s4 = s2 + mu**3 + mu**4
    q = 1.0 + 4.0 * mu + 10.0 * mu * mu + 4.0 * mu**3 + mu**4
    radial = 9.0 * mass / (20.0 * math.pi * density * length) * s4 / (s2 * s2)
    axial = 3.0 * length * length / 80.0 * q / (s2 * s2)
    return mass * (radial + axial)


def frustum_small_radius(mass: float, density: float, length: float, radius_ratio: float) -> float:
    """Small-end radius of a frustum of given mass: Eq. (3) with the paper's garbling fixed."""
    k = 1.0 / radius_ratio  # large / small
    return math.sqrt(3.0 * mass / (density * math.pi * length * (1.0 + k + k * k)))


@dataclass(frozen=True, slots=True)
class Anthropometry:
    """Derived segment parameters of one leg (SI units). Link 1 is the shank, link 2 the foot."""

    mass_kg: float
    height_m: float
    ponderal_index: float
    density: float
    shank_length: float
    foot_length: float
    shank_segment_mass: float
    foot_segment_mass: float
    shank_mass: float
    foot_mass: float
    shank_com: float
    foot_com: float
    shank_inertia: float
    foot_inertia: float
    #: The body segment's own inertia about its centre of mass: measured, or the frustum of the
    #: segment alone (the link's above includes the exoskeleton).
    shank_segment_inertia: float
    foot_segment_inertia: float
    shank_radii: tuple[float, float]
    foot_radii: tuple[float, float]
    table: str
    #: The fields taken from measurements ("shank.mass_kg", ...); every other one is estimated.
    measured: tuple[str, ...] = ()

    def source(self, field: str) -> str:
        """Whether a segment field such as "foot.com_m" is "measured" or "estimated"."""
        return "measured" if field in self.measured else "estimated"

    def segment_rows(self) -> list[dict[str, Any]]:
        """Per segment field (the body alone): the value used, its unit, "measured" or
        "estimated", and how (for `exo_model params` and the model report).
        """
        values = {
            "shank": (self.shank_length, self.shank_segment_mass, self.shank_com,
                      self.shank_segment_inertia),
            "foot": (self.foot_length, self.foot_segment_mass, self.foot_com,
                     self.foot_segment_inertia),
        }
        rows = []
        for segment, vals in values.items():
            for field, value in zip(SEGMENT_FIELDS, vals, strict=True):
                key = f"{segment}.{field}"
                source = self.source(key)
                how = "patient file" if source == "measured" else ESTIMATED_BY[field]
                rows.append({"field": key, "value": value, "unit": FIELD_UNITS[field],
                             "source": source, "how": how})
        return rows


def _link_inertia(measured: float | None, segment_mass: float, link_mass: float,
                  density: float, length: float, radius_ratio: float) -> float:
    """The link's inertia about its centre of mass: the measured segment's, with the
    exoskeleton's share in proportion to mass (placed like the tissue), else Eq. (5).
    """
    if measured is not None:
        return measured * link_mass / segment_mass
    return frustum_inertia(link_mass, density, length, radius_ratio)


def compute_anthropometry(
    mass_kg: float,
    height_m: float,
    added: AddedMasses | None = None,
    table: SegmentTable | str = "paper",
    measured: MeasuredSegments | None = None,
) -> Anthropometry:
    """Every segment parameter of the model from body mass and height, with `measured`
    fields replacing their estimates one by one.

    The frustum inertia uses the link's total mass (segment plus exoskeleton), which is what the
    paper's Eq. (28) numbers need; the added mass is thus spread like the segment's own tissue.
    Estimated fields are derived from the best inputs there are: a measured length moves the
    estimated centre of mass (table fraction × length) and enters the frustum inertia, a
    measured mass enters the frustum inertia; a measured inertia replaces Eq. (5) (and with it
    the radius ratio it rests on).
    """
    if not (math.isfinite(mass_kg) and mass_kg > 0.0):
        raise ValueError(f"mass_kg={mass_kg} must be a positive number")
    if not (math.isfinite(height_m) and height_m > 0.0):
        raise ValueError(f"height_m={height_m} must be a positive number")
    added = added or AddedMasses()
    meas = measured or MeasuredSegments()
    shank, foot = meas.shank, meas.foot
    tab = segment_table(table) if isinstance(table, str) else table
    rho = body_density(mass_kg, height_m)
    l1 = shank.length_m if shank.length_m is not None else SHANK_LENGTH_FRACTION * height_m
    l2 = foot.length_m if foot.length_m is not None else FOOT_LENGTH_FRACTION * height_m
    shank_seg = shank.mass_kg if shank.mass_kg is not None else tab.shank_mass_fraction * mass_kg
    foot_seg = foot.mass_kg if foot.mass_kg is not None else tab.foot_mass_fraction * mass_kg
    lc1 = shank.com_m if shank.com_m is not None else tab.shank_com_fraction * l1
    lc2 = foot.com_m if foot.com_m is not None else tab.foot_com_fraction * l2
    for name, com, length in (("shank", lc1, l1), ("foot", lc2, l2)):
        if not com < length:
            raise ValueError(f"{name} centre of mass {com:g} m must lie inside the segment "
                             f"(length {length:g} m)")
    m1 = shank_seg + added.shank_kg
    m2 = foot_seg + added.foot_kg
    r_shank = frustum_small_radius(shank_seg, rho, l1, SHANK_RADIUS_RATIO)
    # Table 1 fixes the foot radii from height alone (R_f = 0.0195 H); kept for reference/URDF.
    big_foot = 0.5 * 0.039 * height_m
    return Anthropometry(
        mass_kg=mass_kg,
        height_m=height_m,
        ponderal_index=ponderal_index(mass_kg, height_m),
        density=rho,
        shank_length=l1,
        foot_length=l2,
        shank_segment_mass=shank_seg,
        foot_segment_mass=foot_seg,
        shank_mass=m1,
        foot_mass=m2,
        shank_com=lc1,
        foot_com=lc2,
        shank_inertia=_link_inertia(shank.inertia_kgm2, shank_seg, m1, rho, l1,
                                    SHANK_RADIUS_RATIO),
        foot_inertia=_link_inertia(foot.inertia_kgm2, foot_seg, m2, rho, l2, FOOT_RADIUS_RATIO),
        shank_segment_inertia=shank.inertia_kgm2 if shank.inertia_kgm2 is not None
        else frustum_inertia(shank_seg, rho, l1, SHANK_RADIUS_RATIO),
        foot_segment_inertia=foot.inertia_kgm2 if foot.inertia_kgm2 is not None
        else frustum_inertia(foot_seg, rho, l2, FOOT_RADIUS_RATIO),
        shank_radii=(r_shank, r_shank / SHANK_RADIUS_RATIO),
        foot_radii=(FOOT_RADIUS_RATIO * big_foot, big_foot),
        table=tab.name,
        measured=meas.given,
    )
