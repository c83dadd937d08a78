"""Sections 1 and 2: derived parameters (Table 1) and the Eq. (28) coefficients."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import fields

from exo_ros.model.anthropometry import compute_anthropometry
from exo_ros.model.dynamics import Coefficients, LegModel
from exo_ros.paper_report.markdown import _fmt, _matches, _table
from exo_ros.paper_report.paper_values import PAPER_EQ28

_PARAM_ROWS: tuple[tuple[str, str, str, float], ...] = (
    ("ponderal index c = H/W^(1/3)", "ponderal_index", "m/kg^(1/3)", 1.0),
    ("body density ρ (Eq. 4 ×1000)", "density", "kg/m³", 1.0),
    ("shank length L1 = 0.246 H", "shank_length", "m", 1.0),
    ("foot length L2 = 0.152 H", "foot_length", "m", 1.0),
    ("shank segment mass", "shank_segment_mass", "kg", 1.0),
    ("foot segment mass", "foot_segment_mass", "kg", 1.0),
    ("link 1 mass m1 (+ exo)", "shank_mass", "kg", 1.0),
    ("link 2 mass m2 (+ exo)", "foot_mass", "kg", 1.0),
    ("link 1 CoM from knee", "shank_com", "m", 1.0),
    ("link 2 CoM from ankle", "foot_com", "m", 1.0),
    ("I_CM1 (Eq. 8)", "shank_inertia", "kg·m²", 1.0),
    ("I_CM2 (Eq. 9)", "foot_inertia", "kg·m²", 1.0),
)



def _parameters_section(subjects: Sequence[tuple[float, float]]) -> list[str]:
    anth = [compute_anthropometry(m, h) for m, h in subjects]
    header = ["quantity", "unit"] + [f"{m:g} kg, {h:.2f} m" for m, h in subjects]
    rows = []
    for label, attr, unit, scale in _PARAM_ROWS:
        digits = 1 if attr == "density" else 6
        rows.append([label, unit] + [_fmt(getattr(a, attr) * scale, digits) for a in anth])
    rows.append(
        ["shank radii (small, large)", "m"]
        + [f"{a.shank_radii[0]:.5f}, {a.shank_radii[1]:.5f}" for a in anth]
    )
    rows.append(
        ["foot radii (Table 1, from H)", "m"]
        + [f"{a.foot_radii[0]:.5f}, {a.foot_radii[1]:.5f}" for a in anth]
    )
    models = [LegModel.from_anthropometrics(m, h) for m, h in subjects]
    rows.append(
        ["knee gravity limit a = g(m1·lc1 + m2·L1)", "N·m"]
        + [_fmt(mod.coefficients.G1_cos_th1, 4) for mod in models]
    )
    rows.append(
        ["ankle gravity limit b = g·m2·lc2", "N·m"]
        + [_fmt(mod.coefficients.G2_cos_th12, 4) for mod in models]
    )
    return [
        "## 1. Derived parameters (Table 1, Eqs. 3–9)",
        "",
        "Segment table \"paper\" (Dempster 0.0465 / 0.0145, CoM at mid-length); exoskeleton "
        "0.13 kg on the shank, 0.57 + 0.13 kg on the foot; b1 = b2 = 0.3 N·m·s/rad, g = 9.8 m/s².",
        "",
        *_table(header, rows),
        "",
    ]



def _eq28_section(model: LegModel) -> tuple[list[str], dict[str, bool]]:
    c = model.coefficients
    p = PAPER_EQ28
    lump = model.mass2 * model.lc2**2
    implied_i2 = p.M22 - lump
    d_i2 = implied_i2 - model.inertia2
    implied_i1 = p.M11_const - p.M22 - model.mass1 * model.lc1**2 - model.mass2 * model.length1**2
    inertia_reason = (
        f"the printed constants imply I_CM2 = {implied_i2:.6f} kg·m² (0.0616 − m2·lc2²) vs Eq. (9)"
        f" {model.inertia2:.6f}: an unexplained extra ΔI2 = {d_i2:+.5f} kg·m² on link 2. It is "
        f"not in the paper's own Eq. (33) row 4 (B42 = 17.6830 → M22 = {1 / 17.6830:.6f}); "
        f"I_CM1 is consistent (implied {implied_i1:.5f}, ours {model.inertia1:.5f})"
    )
    reasons = {
        "M11_const": inertia_reason + f"; M11_const − M22: paper {p.M11_const - p.M22:.4f}, ours "
        f"{c.M11_const - c.M22:.4f}",
        "M12_const": inertia_reason,
        "M22": inertia_reason,
        "V1_sin_th1d_th2d": f"Lagrangian gives −m2·L1·L2 = {c.V1_sin_th1d_th2d:.4f} (= −M11_cos); "
        "the printed value is wrong",
        "V1_sin_th2d2": f"sign error (Eq. (21) V11 typo): −m2·L1·L2/2 = {c.V1_sin_th2d2:.4f}; the "
        "wrong V injects energy (see Section 4)",
    }
    names = {
        "M11_const": "M11 constant",
        "M11_cos": "M11 · cos θ2",
        "M12_const": "M12 constant",
        "M12_cos": "M12 · cos θ2",
        "M22": "M22",
        "V1_sin_th1d_th2d": "V1 · sin θ2 θ̇1θ̇2",
        "V1_sin_th2d2": "V1 · sin θ2 θ̇2²",
        "V2_sin_th1d2": "V2 · sin θ2 θ̇1²",
        "b1": "b1",
        "b2": "b2",
        "G1_cos_th1": "G1 · cos θ1",
        "G1_cos_th12": "G1 · cos(θ1+θ2)",
        "G2_cos_th12": "G2 · cos(θ1+θ2)",
    }
    rows = []
    matched: dict[str, bool] = {}
    for f in fields(Coefficients):
        ours, printed = getattr(c, f.name), getattr(p, f.name)
        decimals = 1 if f.name in ("b1", "b2") else 4
        ok = _matches(ours, printed, decimals)
        matched[f.name] = ok
        if ok:
            reason = "rounds to the printed value"
        else:
            reason = reasons.get(f.name, "unexpected difference: not explained by the errata")
        rel = (ours - printed) / abs(printed) * 100.0 if printed else math.nan
        rows.append([
            names[f.name], f"{printed:+.4f}", f"{ours:+.4f}", f"{ours:.6f}", f"{rel:+.2f} %",
            "match" if ok else "**differs**", reason,
        ])
    lines = [
        "## 2. Eq. (28) coefficients: ours vs printed (90 kg, 1.90 m)",
        "",
        *_table(
            ["coefficient", "paper", "ours (4 dp)", "ours (6 dp)", "Δ", "match", "why"], rows
        ),
        "",
        f"{sum(matched.values())} of {len(matched)} coefficients match the printed digits.",
        "",
    ]
    return lines, matched

