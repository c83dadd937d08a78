"""Section 3: the linearisation at the hanging pose (Eq. 33), modes and the Section 4 ranks."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from exo_ros.model.dynamics import LegModel
from exo_ros.model.linear import (
    OUTPUT_MATRIX,
    LinearAnalysis,
    LinearModel,
    analyze,
    controllability_matrix,
    modes,
    observability_matrix,
)
from exo_ros.paper_report.markdown import _fmt, _matches, _matrix_block, _table
from exo_ros.paper_report.paper_values import (
    PAPER_CO1,
    PAPER_CO2,
    PAPER_EQ33_A,
    PAPER_EQ33_B,
    PAPER_O1,
    PAPER_O2,
    PAPER_ROW2_M11,
)

_EQ33_ENTRIES: tuple[tuple[str, str, int, int], ...] = (
    ("A21", "A", 1, 0),
    ("A22", "A", 1, 1),
    ("A23", "A", 1, 2),
    ("A41", "A", 3, 0),
    ("A43", "A", 3, 2),
    ("A44", "A", 3, 3),
    ("B21", "B", 1, 0),
    ("B42", "B", 3, 1),
)



def _mode_rows(label: str, lin_a: np.ndarray) -> list[list[str]]:
    rows = []
    pairs = [m for m in modes(lin_a) if m.eigenvalue.imag >= 0.0]
    for name, mode in zip(("knee", "ankle"), pairs, strict=True):
        lam = mode.eigenvalue
        rows.append([
            label, name, f"{lam.real:.4f} ± {abs(lam.imag):.4f}j", f"{mode.natural_frequency:.4f}",
            f"{mode.damping_ratio:.4f}", _fmt(mode.period, 4), f"{-lam.real:.4f}",
        ])
    return rows



def _compare_printed(ours: np.ndarray, printed: tuple[np.ndarray, int]) -> list[str]:
    """Entries of a printed matrix that ours does not reproduce to the printed decimals."""
    values, decimals = printed
    bad = []
    for (i, j), p in np.ndenumerate(values):
        if not _matches(float(ours[i, j]), float(p), decimals):
            bad.append(
                f"({i + 1},{j + 1}): printed {p:.{decimals}f}, ours {ours[i, j]:.{decimals}f}"
            )
    return bad


def _linear_section(
    model: LegModel, exact: LinearModel, paper: LinearModel, paper_own: LinearModel
) -> list[str]:
    """Section 3: Eq. (33) ours vs printed, the modes, the ranks and the Section 4 matrices."""
    printed_lin = LinearModel(
        PAPER_EQ33_A, PAPER_EQ33_B, OUTPUT_MATRIX.copy(), exact.x0, (0.0, 0.0), "printed"
    )
    lines = _eq33_lines(model, exact, paper, paper_own)
    analyses: list[tuple[str, LinearAnalysis]] = [
        ("exact", analyze(exact)),
        ("paper-style (ours)", analyze(paper)),
        ("paper Eq. (33) printed", analyze(printed_lin)),
    ]
    lines += _rank_lines(analyses)
    lines += _section4_lines(paper, analyses[1][1])
    return lines


def _eq33_rows(
    model: LegModel, exact: LinearModel, paper: LinearModel, paper_own: LinearModel
) -> list[list[str]]:
    """One row per printed Eq. (33) entry: printed, paper-style (two M11), exact, why."""
    c = model.coefficients
    o2_a44 = float(PAPER_O2[0][2, 3])
    rows = []
    for name, mat, i, j in _EQ33_ENTRIES:
        printed = float((PAPER_EQ33_A if mat == "A" else PAPER_EQ33_B)[i, j])
        ours = float(getattr(paper, mat)[i, j])
        own = float(getattr(paper_own, mat)[i, j])
        ex = float(getattr(exact, mat)[i, j])
        ok = _matches(ours, printed, 4)
        if ok and i == 1:
            why = (f"reproduced only with M11(0) = {PAPER_ROW2_M11} (larger I2); our M11(0) = "
                   f"{c.M11_const + c.M11_cos:.5f} gives {own:.4f}")
        elif ok:
            why = "reproduced with our M22 = I_CM2(Eq. 9) + m2·lc2²"
        elif name == "A44" and _matches(ours, o2_a44, 4):
            why = (f"printed typo: −b2/M22 = {ours:.4f}, the value the paper's own O2 uses "
                   f"({o2_a44})")
        else:
            why = "unexpected difference"
        rows.append([
            name, f"{printed:+.4f}", f"{ours:+.4f}", "match" if ok else "**differs**",
            f"{own:+.4f}", f"{ex:+.4f}", why,
        ])
    return rows


def _eq33_lines(
    model: LegModel, exact: LinearModel, paper: LinearModel, paper_own: LinearModel
) -> list[str]:
    """The Eq. (33) table, the exact and paper-style matrices and the modes."""
    flipped = [
        name for name, mat, i, j in _EQ33_ENTRIES
        if np.sign(getattr(exact, mat)[i, j]) != np.sign(getattr(paper, mat)[i, j])
    ]
    same_statics = bool(np.allclose(
        np.linalg.solve(exact.A, exact.B), np.linalg.solve(paper.A, paper.B), rtol=1e-6,
        atol=1e-9,
    ))
    rows = _eq33_rows(model, exact, paper, paper_own)
    return [
        "## 3. Linearisation at the hanging pose (Eq. 33) and Section 4",
        "",
        "The paper's Eq. (25)/(33) differentiates each equation of motion with the other joint's "
        "acceleration held fixed, i.e. it replaces M⁻¹ by diag(1/M11, 1/M22) (\"decoupled\"). "
        "`linearize_paper_style(m11=1.08396)` reproduces the printed matrix; `linearize` is the "
        "exact Jacobian of q̈ = M⁻¹(τ − V − G).",
        "",
        *_table(
            ["entry", "paper", f"paper-style, M11 = {PAPER_ROW2_M11}", "match",
             "paper-style, our M11(0)", "exact", "why"],
            rows,
        ),
        "",
        f"Exact entries with the opposite sign: {', '.join(flipped) or 'none'}; B gains "
        f"off-diagonal terms (B22 = {exact.B[1, 1]:.4f}, B41 = {exact.B[3, 0]:.4f}) because the "
        "decoupled form drops the off-diagonal of M⁻¹. Static gains −A⁻¹B are "
        f"{'identical' if same_statics else 'different'} in both, so steady states "
        f"{'agree' if same_statics else 'differ'}; the dynamics do not.",
        "",
        "```",
        *_matrix_block("A_exact", exact.A),
        *_matrix_block("B_exact", exact.B),
        "",
        *_matrix_block(f"A_paper_style (M11 = {PAPER_ROW2_M11})", paper.A),
        *_matrix_block("B_paper_style", paper.B),
        "```",
        "",
        "### Modes",
        "",
        *_table(
            ["model", "mode", "eigenvalues", "ωn [rad/s]", "ζ", "period [s]", "σ [1/s]"],
            _mode_rows("exact", exact.A)
            + _mode_rows("paper-style (ours)", paper.A)
            + _mode_rows("paper Eq. (33) printed", PAPER_EQ33_A),
        ),
        "",
    ]


def _rank_lines(analyses: Sequence[tuple[str, LinearAnalysis]]) -> list[str]:
    """Controllability and observability ranks of each linear model."""
    rank_rows = [
        [name, str(an.controllability_rank), str(an.observability_rank),
         str(an.controllability_rank_per_input[0]), str(an.controllability_rank_per_input[1]),
         str(an.observability_rank_per_output[0]), str(an.observability_rank_per_output[1])]
        for name, an in analyses
    ]
    full = all(
        r == 4
        for _, an in analyses
        for r in (an.controllability_rank, an.observability_rank,
                  *an.controllability_rank_per_input, *an.observability_rank_per_output)
    )
    return [
        "### Controllability and observability ranks (n = 4)",
        "",
        *_table(["model", "Co (4×8)", "O (8×4)", "Co1", "Co2", "O1", "O2"], rank_rows),
        "",
        "All ranks are full: the paper's conclusion (controllable and observable, also per "
        "channel) holds for the exact model too." if full else
        "**Not all ranks are full** — the paper's conclusion does not hold for every model.",
        "",
    ]


def _section4_lines(paper: LinearModel, an_paper: LinearAnalysis) -> list[str]:
    """The printed Section 4 matrices against ours, and the A44 typo they reveal."""
    checks = (
        ("Co1", an_paper.controllability_per_input[0], PAPER_CO1),
        ("Co2", an_paper.controllability_per_input[1], PAPER_CO2),
        ("O1", an_paper.observability_per_output[0], PAPER_O1),
        ("O2", an_paper.observability_per_output[1], PAPER_O2),
    )
    check_rows = []
    for name, ours, printed in checks:
        bad = _compare_printed(ours, printed)
        check_rows.append([
            name, f"{printed[1]} dp", f"{16 - len(bad)}/16",
            "; ".join(bad) if bad else "all entries reproduced",
        ])
    o2_typo = observability_matrix(PAPER_EQ33_A, OUTPUT_MATRIX[[1], :])
    o2_ours = an_paper.observability_per_output[1]
    co2_typo = controllability_matrix(PAPER_EQ33_A, PAPER_EQ33_B[:, [1]])
    return [
        "Printed Section 4 matrices vs ours (paper-style A, B with M11 = "
        f"{PAPER_ROW2_M11}, A44 = {paper.A[3, 3]:.4f}):",
        "",
        *_table(["matrix", "printed to", "entries reproduced", "mismatches"], check_rows),
        "",
        f"A44 typo: the printed O2 entries (3,4) = {PAPER_O2[0][2, 3]:.4f} and (4,4) = "
        f"{PAPER_O2[0][3, 3]:.4f} follow from A44 = {paper.A[3, 3]:.4f} (ours: "
        f"{o2_ours[2, 3]:.4f}, {o2_ours[3, 3]:.4f}); the printed A44 = {PAPER_EQ33_A[3, 3]:.4f} "
        f"would give {o2_typo[2, 3]:.4f}, {o2_typo[3, 3]:.4f} (and Co2(4,4) = "
        f"{co2_typo[3, 3]:.1f} instead of {PAPER_CO2[0][3, 3]:.1f}). The printed O2(4,1) has "
        "the wrong sign. Co (Eq. 34) must start with B, not A.",
        "",
    ]
