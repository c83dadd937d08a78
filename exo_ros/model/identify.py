"""Identify the leg's gravity and friction parameters from a recorded session (no ROS).

Why: gravity compensation is only as good as the model behind it, and the anthropometric
estimate of a patient's shank and foot can be 20 % off; whenever the leg moves slowly or is
held, the motors measure what it really takes. The parameters that matter for gravity
compensation and friction enter the dynamics linearly, so ordinary least squares finds them.

Model (anatomical joint torques; the body model's inertial terms are known and subtracted)::

    τ_meas − [M(q) q̈ + C(q, q̇) q̇]_body = s_knee φ_a(q) + s_ankle φ_b(q) + b q̇ + c sgn(q̇)

φ_a is the body model's gravity moment only the knee carries (a = g(m1 lc1 + m2 L1)), φ_b the
foot's (b = g m2 lc2, carried by both joints); s_knee, s_ankle are the gravity scales of
`LegModel` (`model.gravity_scale.<joint>` in the patient file), b the viscous and c the
Coulomb friction per joint: θ = (s_knee, s_ankle, b_knee, c_knee, b_ankle, c_ankle).

Samples. The series is cut into blocks of `Selection.block_s` (0.2 s); within a block the
torque and the regressors are averaged sample by sample (the model stays exactly linear), q̈ is
the slope of a straight line through the block's velocities. A block is used when both joints
are slow (|q̇| ≤ `max_speed`, |q̈| ≤ `max_accel`: there the inertial terms, and any error in
them, are small), every sample is inside the patient's joint limits (no anatomical stop
carries part of the leg), finite, and no gap splits it, and when each joint is either held
(its positions drift by less than `hold_speed` in the block and both neighbours: sgn = 0,
static friction at rest taken as zero on average) or moving one way (the velocity line stays
beyond `moving_speed`: sgn = ±1) for the whole block; a block in which a joint starts, stops,
creeps or turns is left out, since friction there is neither. A joint's friction is
fitted only when it moved in enough blocks at varying speed (else viscous and Coulomb friction
cannot be told apart): otherwise the patient file's value is kept and said so.

Fit: weighted least squares, each joint's rows weighted by its own residual scatter (a first
OLS pass), standard errors from the residual variance, widened for serial correlation of the
residuals from block to block (AR(1): × (1 + ρ)/(1 − ρ) on the variance), 95 % confidence
intervals from Student's t. The patient must be passive (relaxed) while recording: a voluntary
torque is not in the model.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from exo_ros.errors import ExoError
from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg

__all__ = [
    "PARAMETERS",
    "Identification",
    "IdentificationError",
    "ParameterEstimate",
    "Selection",
    "SlaveRecord",
    "identify",
    "override_values",
    "patient_override_text",
]

#: θ in order: (name, unit, the patient-file key it overrides or None).
PARAMETERS: tuple[tuple[str, str, str | None], ...] = (
    ("gravity_scale.knee", "", "model.gravity_scale.knee"),
    ("gravity_scale.ankle", "", "model.gravity_scale.ankle"),
    ("friction.knee", "N·m·s/rad", "friction.knee"),
    ("coulomb.knee", "N·m", None),
    ("friction.ankle", "N·m·s/rad", "friction.ankle"),
    ("coulomb.ankle", "N·m", None),
)
#: Columns of θ per joint's friction (viscous, Coulomb).
_FRICTION_COLUMNS = {0: (2, 3), 1: (4, 5)}
#: Largest normalised condition number of the design accepted (beyond it the CIs are noise).
MAX_CONDITION = 1e4
#: Serial correlation above this is capped (the inflation factor stays finite).
MAX_SERIAL_CORRELATION = 0.95
#: An estimate is written to the patient file only when its 95 % CI is within ± this share of
#: its value (friction: of at least `FRICTION_FLOOR`): a vaguer one would replace the file's
#: value by noise.
MAX_RELATIVE_HALF_WIDTH = 0.25
FRICTION_FLOOR = 0.05  # N·m·s/rad


class IdentificationError(ExoError, ValueError):
    """The recording cannot identify the parameters; the message says what to record."""


@dataclass(frozen=True)
class SlaveRecord:
    """The slave leg's measured series: t (n,) s; position, velocity, effort (n, 2) in
    (knee, ankle) order, rad, rad/s, N·m (the motors' measured torque).
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    source: str = "<record>"


@dataclass(frozen=True)
class Selection:
    """Which samples are usable (see the module docstring)."""

    block_s: float = 0.2
    max_speed: float = 1.0  # rad/s
    max_accel: float = 0.3  # rad/s²
    #: A joint is held when its positions drift by less than hold_speed in the block and both
    #: neighbours (a creeping or slowly turning joint is not held: friction is unknown) ...
    hold_speed: float = 0.003  # rad/s
    #: ... and moving when it stays beyond ±moving_speed (sgn(q̇) constant); else not used.
    moving_speed: float = 0.06  # rad/s
    max_gap_s: float = 0.05
    min_samples_per_block: int = 5
    min_blocks: int = 30
    #: A joint's friction is fitted only with this many moving blocks ...
    min_moving_blocks: int = 10
    #: ... whose speeds vary (std/mean of |q̇| at least this): else b and c are one number.
    min_speed_spread: float = 0.1

    def __post_init__(self) -> None:
        for name in ("block_s", "max_speed", "max_accel", "hold_speed", "moving_speed",
                     "max_gap_s", "min_speed_spread"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"Selection.{name}={value!r} must be positive and finite")

    def describe(self) -> str:
        """One line for the report."""
        return (f"{self.block_s:g} s blocks with |q̇| ≤ {self.max_speed:g} rad/s and |q̈| ≤ "
                f"{self.max_accel:g} rad/s² at both joints, inside the joint limits")


@dataclass(frozen=True)
class ParameterEstimate:
    """One identified parameter; `prior` is the value the patient file had."""

    name: str
    unit: str
    value: float
    std_error: float
    ci: tuple[float, float]
    prior: float
    identified: bool
    note: str = ""
    #: Precise enough to go into the patient file (only for the keys it has).
    write: bool = False

    def covers(self, value: float) -> bool:
        """`value` lies inside the 95 % confidence interval."""
        return self.ci[0] <= value <= self.ci[1]


@dataclass(frozen=True)
class Identification:
    """The result: estimates in `PARAMETERS` order and how much data they rest on."""

    estimates: tuple[ParameterEstimate, ...]
    blocks_used: int
    blocks_total: int
    duration_s: float
    residual_rms: tuple[float, float]  # N·m, knee and ankle rows
    serial_correlation: float  # the ρ the standard errors were widened for
    selection: Selection
    source: str

    def __getitem__(self, name: str) -> ParameterEstimate:
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(name)

    @property
    def used_s(self) -> float:
        """Seconds of recording the fit used."""
        return self.blocks_used * self.selection.block_s

    def table(self) -> list[str]:
        """The estimates as text lines."""
        lines = [f"{'parameter':22s} {'estimate':>9s}  {'95 % CI':21s} {'std err':>8s} "
                 f"{'file':>6s}  unit"]
        for e in self.estimates:
            if not e.identified:
                lines.append(f"{e.name:22s} {'—':>9s}  {'not identified':21s} {'':8s} "
                             f"{e.prior:6.3g}  {e.unit}  ({e.note})")
                continue
            ci = f"[{e.ci[0]:.4f}, {e.ci[1]:.4f}]"
            note = f"  ({e.note})" if e.note else ""
            lines.append(f"{e.name:22s} {e.value:9.4f}  {ci:21s} {e.std_error:8.4f} "
                         f"{e.prior:6.3g}  {e.unit}{note}")
        return lines

    def to_json(self) -> dict[str, Any]:
        """Plain data for --json."""
        return {
            "source": self.source,
            "selection": dataclasses.asdict(self.selection),
            "blocks_used": self.blocks_used, "blocks_total": self.blocks_total,
            "used_s": self.used_s, "duration_s": self.duration_s,
            "residual_rms": dict(zip(JOINT_NAMES, self.residual_rms, strict=True)),
            "serial_correlation": self.serial_correlation,
            "estimates": {e.name: {"value": e.value if e.identified else None,
                                   "std_error": e.std_error if e.identified else None,
                                   "ci95": list(e.ci) if e.identified else None,
                                   "unit": e.unit, "file": e.prior,
                                   "identified": e.identified, "note": e.note}
                          for e in self.estimates},
        }


# ----- data ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Blocks:
    """Per usable block: means and regressors, time order kept (`index`)."""

    index: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    phi_a: np.ndarray  # knee-only gravity regressor (knee row)
    phi_b: np.ndarray  # foot gravity regressor, (n, 2): knee row, ankle row
    sgn: np.ndarray  # (n, 2) sgn(q̇) of the block: 0 held, ±1 moving
    total: int
    #: Blocks with data left out, per first reason (for the error message).
    rejected: dict[str, int] = dataclasses.field(default_factory=dict)

    def why_not(self) -> str:
        """"N outside the joint limits, ..." (empty when nothing was left out)."""
        return ", ".join(f"{n} {why}" for why, n in self.rejected.items() if n)


def _block_sums(ids: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    return np.bincount(ids, weights=values, minlength=n)


def _blocks(record: SlaveRecord, leg: JointSpaceLeg, limits: Sequence[tuple[float, float]],
            sel: Selection) -> _Blocks:
    t = np.asarray(record.t, dtype=float)
    q = np.asarray(record.position, dtype=float)
    qd = np.asarray(record.velocity, dtype=float)
    tau = np.asarray(record.effort, dtype=float)
    order = np.argsort(t, kind="stable")
    t, q, qd, tau = t[order], q[order], qd[order], tau[order]
    finite = np.isfinite(t) & np.isfinite(q).all(1) & np.isfinite(qd).all(1) & \
        np.isfinite(tau).all(1)
    t, q, qd, tau = t[finite], q[finite], qd[finite], tau[finite]
    if len(t) < 2:
        empty = np.zeros((0, 2))
        return _Blocks(np.zeros(0, dtype=np.int64), q=empty, qd=empty, qdd=empty, tau=empty,
                       phi_a=empty, phi_b=empty, sgn=empty, total=0)
    ids = np.floor((t - t[0]) / sel.block_s).astype(np.int64)
    n = int(ids[-1]) + 1
    count = np.bincount(ids, minlength=n).astype(float)
    # Gaps inside a block, and samples outside the patient's limits, disqualify it.
    gap = np.zeros(n)
    same = ids[1:] == ids[:-1]
    np.maximum.at(gap, ids[1:][same], np.diff(t)[same])
    outside = np.zeros(len(t), dtype=bool)
    for j, (lo, hi) in enumerate(limits):
        outside |= (q[:, j] < lo) | (q[:, j] > hi)
    n_outside = _block_sums(ids, outside.astype(float), n)
    # Per-sample regressors (anatomical frame), averaged per block.
    # The body's moments (without any gravity scale): the scales come out absolute.
    model, c = leg.model, leg.model.coefficients
    a = c.G1_cos_th1 / model.gravity_scale1
    b = c.G2_cos_th12 / model.gravity_scale2
    th1, th2 = leg.frame.to_model(q[:, 0], q[:, 1])
    shank_term = a * np.cos(th1)  # model frame: G1 = shank_term + foot_term, G2 = foot_term
    foot_term = b * np.cos(th1 + th2)
    to_joint = leg.frame.torque_from_model  # anatomical knee = −τ1, ankle = τ2
    per_sample = {  # arrays (the frame's maps are elementwise; typed on floats)
        "phi_a": np.asarray(to_joint(shank_term, 0.0)[0]),
        "phi_b_knee": np.asarray(to_joint(foot_term, 0.0)[0]),
        "phi_b_ankle": np.asarray(to_joint(0.0, foot_term)[1]),
    }
    safe = np.maximum(count, 1.0)

    def mean(values: np.ndarray) -> np.ndarray:
        return _block_sums(ids, values, n) / safe

    tm = mean(t)
    q_m = np.column_stack([mean(q[:, j]) for j in range(2)])
    qd_m = np.column_stack([mean(qd[:, j]) for j in range(2)])
    tau_m = np.column_stack([mean(tau[:, j]) for j in range(2)])
    # q̈: the slope of the straight line through the block's velocities.
    dt = t - tm[ids]
    stt = _block_sums(ids, dt * dt, n)
    qdd_m = np.column_stack([
        _block_sums(ids, dt * (qd[:, j] - qd_m[ids, j]), n) / np.where(stt > 0, stt, np.inf)
        for j in range(2)])
    # Coulomb friction: a joint is held (sgn 0) or moving one way (sgn ±1) for the whole
    # block; a block where it starts, stops, creeps or turns is not used, since friction there
    # is neither. Held: the slope of the positions (far less noisy than a velocity reading)
    # stays below hold_speed in the block and both neighbours; moving: the velocity line stays
    # beyond moving_speed over the block.
    drift = np.column_stack([
        _block_sums(ids, dt * (q[:, j] - q_m[ids, j]), n) / np.where(stt > 0, stt, np.inf)
        for j in range(2)])
    speed = np.abs(qd_m)
    swing = 0.5 * sel.block_s * np.abs(qdd_m)
    still = (np.abs(drift) <= sel.hold_speed) & (count > 0)[:, None]
    held = still.copy()
    held[1:] &= still[:-1]
    held[:-1] &= still[1:]
    held[0] = held[-1] = False
    moving = speed - swing >= sel.moving_speed
    sgn_m = np.where(moving, np.sign(qd_m), 0.0)
    present = count > 0
    checks = (
        ("with too few samples or a gap", (count >= sel.min_samples_per_block)
         & (gap <= sel.max_gap_s) & (stt > 0)),
        ("outside the joint limits", n_outside == 0),
        ("too fast", (speed <= sel.max_speed).all(1)),
        ("accelerating", (np.abs(qdd_m) <= sel.max_accel).all(1)),
        ("starting, stopping, creeping or turning", (held | moving).all(1)),
    )
    usable = present.copy()
    rejected = {}
    for why, ok in checks:
        rejected[why] = int(np.sum(usable & ~ok))
        usable &= ok
    idx = np.flatnonzero(usable)
    return _Blocks(
        index=idx, q=q_m[idx], qd=qd_m[idx], qdd=qdd_m[idx], tau=tau_m[idx],
        phi_a=mean(per_sample["phi_a"])[idx],
        phi_b=np.column_stack([mean(per_sample["phi_b_knee"]),
                               mean(per_sample["phi_b_ankle"])])[idx],
        sgn=sgn_m[idx], total=int(present.sum()), rejected=rejected)


# ----- the fit ------------------------------------------------------------------------------

def _friction_identifiable(qd: np.ndarray, sel: Selection) -> tuple[bool, str]:
    speed = np.abs(qd)
    moving = speed[speed > sel.moving_speed]
    if len(moving) < sel.min_moving_blocks:
        return False, (f"moved faster than {sel.moving_speed:g} rad/s in only {len(moving)} "
                       f"usable blocks (need {sel.min_moving_blocks}): file value kept")
    spread = float(np.std(moving) / np.mean(moving))
    if spread < sel.min_speed_spread:
        return False, (f"moved at one speed only (spread {spread:.2f}): viscous and Coulomb "
                       "friction cannot be told apart; file value kept")
    return True, ""


def _serial_correlation(residual: np.ndarray, index: np.ndarray) -> float:
    """Lag-one autocorrelation of the residuals over adjacent blocks (0 when negative)."""
    adjacent = np.flatnonzero(np.diff(index) == 1)
    if len(adjacent) < 3:
        return 0.0
    num = float(np.sum(residual[adjacent] * residual[adjacent + 1]))
    den = float(np.sum(residual * residual))
    if den <= 0.0:
        return 0.0
    return min(max(num / den, 0.0), MAX_SERIAL_CORRELATION)


def identify(record: SlaveRecord, body: JointSpaceLeg,
             limits: Sequence[tuple[float, float]],
             prior_friction: tuple[float, float] = (0.0, 0.0),
             prior_gravity_scale: tuple[float, float] = (1.0, 1.0),
             selection: Selection | None = None) -> Identification:
    """Fit θ on `record` (see the module docstring).

    `body` is the leg as the patient file describes the body (`Patient.body_model`, in its
    `JointFrame`; any gravity scale it has is divided out, so the scales come out absolute);
    `limits` the patient's (min, max) position per joint; `prior_*` the patient file's values,
    reported beside the estimates and kept where a parameter cannot be identified.
    """
    from scipy.special import stdtrit  # Student's t quantile (scipy.stats imports for seconds)

    sel = selection or Selection()
    blocks = _blocks(record, body, limits, sel)
    n = len(blocks.index)
    duration = float(np.nanmax(record.t) - np.nanmin(record.t)) if len(record.t) else 0.0
    where = record.source
    if n < sel.min_blocks:
        left_out = f"; left out: {blocks.why_not()}" if blocks.why_not() else ""
        raise IdentificationError(
            f"{where}: only {n} usable {sel.block_s:g} s blocks of slow motion or holds "
            f"(need {sel.min_blocks}; {duration:.1f} s recorded, {blocks.total} blocks with "
            f"data{left_out}): record at least {sel.min_blocks * sel.block_s:g} s of slow "
            f"motion (|q̇| ≤ {sel.max_speed:g} rad/s, |q̈| ≤ {sel.max_accel:g} rad/s²) or holds "
            "inside the joint limits, with the motors on")
    rms_a = float(np.sqrt(np.mean(blocks.phi_a ** 2)))
    rms_b = float(np.sqrt(np.mean(blocks.phi_b[:, 1] ** 2)))
    if rms_a < 0.5 or rms_b < 0.05:
        raise IdentificationError(
            f"{where}: the leg's weight hardly loaded the motors in the usable samples (RMS of "
            f"the knee-only gravity moment {rms_a:.2f} N·m, of the foot's {rms_b:.3f} N·m: the "
            "shank hanging straight down?): record holds or slow motion over more of the range "
            "of motion, the knee extended away from hanging")
    # Known inertial terms of the body model (no gravity, no friction).
    inertial_model = dataclasses.replace(body.model, friction1=0.0, friction2=0.0, gravity=0.0)
    inertial = JointSpaceLeg(inertial_model, body.frame)
    known = np.array([inertial.inverse(tuple(q), tuple(v), tuple(a))
                      for q, v, a in zip(blocks.q, blocks.qd, blocks.qdd, strict=True)])
    y = blocks.tau - known  # (n, 2)
    # Design: rows [knee (n) ; ankle (n)], columns θ.
    x = np.zeros((2 * n, 6))
    x[:n, 0] = blocks.phi_a
    x[:n, 1] = blocks.phi_b[:, 0]
    x[n:, 1] = blocks.phi_b[:, 1]
    x[:n, 2], x[:n, 3] = blocks.qd[:, 0], blocks.sgn[:, 0]
    x[n:, 4], x[n:, 5] = blocks.qd[:, 1], blocks.sgn[:, 1]
    target = np.concatenate([y[:, 0], y[:, 1]])
    notes = {}
    keep = [0, 1]
    for j in range(2):
        ok, note = _friction_identifiable(blocks.qd[:, j], sel)
        viscous, coulomb = _FRICTION_COLUMNS[j]
        if ok:
            keep += [viscous, coulomb]
        else:
            joint_rows = slice(0, n) if j == 0 else slice(n, 2 * n)
            # the file's viscous friction stands in for the one that cannot be fitted
            target[joint_rows] -= prior_friction[j] * x[joint_rows, viscous]
            notes[viscous] = notes[coulomb] = f"{JOINT_NAMES[j]} {note}"
    xk = x[:, keep]
    norms = np.linalg.norm(xk, axis=0)
    cond = float(np.linalg.cond(xk / norms))
    if not math.isfinite(cond) or cond > MAX_CONDITION:
        raise IdentificationError(
            f"{where}: the usable samples do not separate the parameters (condition number "
            f"{cond:.3g}): record slow motion over more of the range of motion, at varying "
            "speed, or holds at several poses")
    p = len(keep)
    # Pass 1: OLS for each joint's residual scatter; pass 2: weighted by it.
    theta0, *_ = np.linalg.lstsq(xk, target, rcond=None)
    r0 = target - xk @ theta0
    scatter = np.array([np.sqrt(np.mean(r0[:n] ** 2)), np.sqrt(np.mean(r0[n:] ** 2))])
    scatter = np.maximum(scatter, 1e-9 + 1e-6 * np.max(scatter))
    w = np.concatenate([np.full(n, 1.0 / scatter[0]), np.full(n, 1.0 / scatter[1])])
    xw, yw = xk * w[:, None], target * w
    theta, *_ = np.linalg.lstsq(xw, yw, rcond=None)
    rw = yw - xw @ theta
    dof = 2 * n - p
    s2 = float(rw @ rw) / dof
    rho = max(_serial_correlation(rw[:n], blocks.index), _serial_correlation(rw[n:], blocks.index))
    inflation = (1.0 + rho) / (1.0 - rho)
    cov = s2 * inflation * np.linalg.inv(xw.T @ xw)
    quantile = float(stdtrit(max(dof / inflation, 1.0), 0.975))
    residual = target - xk @ theta
    resid_rms = (float(np.sqrt(np.mean(residual[:n] ** 2))),
                 float(np.sqrt(np.mean(residual[n:] ** 2))))
    priors = (prior_gravity_scale[0], prior_gravity_scale[1], prior_friction[0], 0.0,
              prior_friction[1], 0.0)
    estimates = []
    for col, (name, unit, key) in enumerate(PARAMETERS):
        if col in keep:
            k = keep.index(col)
            value, se = float(theta[k]), float(math.sqrt(cov[k, k]))
            half = quantile * se
            scale = max(abs(value), FRICTION_FLOOR if unit else 0.0)
            precise = half <= MAX_RELATIVE_HALF_WIDTH * scale
            note = "" if precise or key is None else (
                f"CI ±{100 * half / scale:.0f} %: too wide to write, file value kept")
            estimates.append(ParameterEstimate(
                name, unit, value, se, (value - half, value + half), priors[col], True, note,
                precise and key is not None))
        else:
            estimates.append(ParameterEstimate(
                name, unit, math.nan, math.nan, (math.nan, math.nan), priors[col], False,
                notes.get(col, "")))
    return Identification(tuple(estimates), n, blocks.total, duration, resid_rms, rho, sel,
                          where)


# ----- the patient-file override ------------------------------------------------------------

def override_values(ident: Identification, ranges: Mapping[str, tuple[float, float]]
                    ) -> dict[str, float]:
    """Patient-file keys → identified values to write (only what the controller's model uses:
    the gravity scales and the viscous friction, each only when precise enough,
    `ParameterEstimate.write`; Coulomb friction is reported, not written).

    `ranges` are the patient file's allowed ranges per key. A negative viscous friction whose
    interval includes 0 is written as 0; any other value outside its range is refused.
    """
    out = {}
    for e, (_name, unit, key) in zip(ident.estimates, PARAMETERS, strict=True):
        if key is None or not e.write:
            continue
        lo, hi = ranges[key]
        value = e.value
        if value < lo and e.ci[1] >= lo:
            value = lo
        if not lo <= value <= hi:
            raise IdentificationError(
                f"{ident.source}: identified {e.name} = {e.value:.4g} {unit} (95 % CI "
                f"{e.ci[0]:.4g}..{e.ci[1]:.4g}) is outside the patient file's range "
                f"[{lo:g}, {hi:g}]: check the patient's mass and height, the device's added "
                "masses, the motors' torque scale and that the patient was relaxed; no file "
                "written")
        out[key] = round(value, 4)
    return out


def patient_override_text(document: Mapping[str, Any], values: Mapping[str, float],
                          ident: Identification, header: str) -> str:
    """The patient file `document` (parsed YAML) with `values` set, as YAML text whose
    comment header says where the values come from (the whole table, Coulomb included).
    """
    import copy

    import yaml

    doc = copy.deepcopy(dict(document))
    params = doc.setdefault("/**", {}).setdefault("ros__parameters", {})
    for key, value in values.items():
        node = params
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = float(value)
    lines = [f"# {header}", "# Identified (95 % confidence intervals); the values the "
             "controller uses are written below:"]
    lines += [f"#   {line}" for line in ident.table()]
    lines += ["# Coulomb friction is reported only: the control law does not compensate it.", ""]
    return "\n".join(lines) + yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)

