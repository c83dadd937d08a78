"""Model report: every figure is written and readable, and the Markdown carries the model's numbers.

`write_report` runs once per module (about 10 s); the other checks reuse its output or call the
cheap helpers directly.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import fields
from pathlib import Path

import pytest

from exo_ros.model import Coefficients, JointSpaceLeg, LegDynamics, LegModel
from exo_ros.model.feasibility import torque_feasibility
from exo_ros.model.linear import analyze, linearize, linearize_paper_style, modes
from exo_ros.model.simulate import simulate_rk4
from exo_ros.paper_report import (
    PAPER_EQ28,
    PAPER_ROW2_M11,
    CoefficientDynamics,
    printed_sweep,
    swing_facts,
    torque_sweep,
    write_report,
)
from exo_ros.paper_report.subjects import _feasibility_section

DURATION = 5.0  # plotted span for the test run (the report's default is the paper's 20 s)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EXPECTED_PNGS = (
    "fig05_position.png",
    "fig06_speed.png",
    "fig07_phase.png",
    "fig08_tau1_sweep.png",
    "fig09_tau2_sweep.png",
    "fig10_13_subjects.png",
    "fig14_linear_position.png",
    "fig15_linear_speed.png",
    "fig16_linear_phase.png",
    "fig17_linear_tau1.png",
    "fig18_linear_tau2.png",
    "fig19_22_subjects_linear.png",
    "fig_feasibility.png",
)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("model-report")
    path = write_report(out, 90.0, 1.90, duration=DURATION)
    return path, path.read_text(encoding="utf-8")


def _row(text: str, first_cell: str) -> str:
    """The Markdown table row whose first cell is `first_cell`."""
    for line in text.splitlines():
        if line.startswith(f"| {first_cell} |"):
            return line
    raise AssertionError(f"no table row starting with {first_cell!r}")


def test_report_path_and_pngs(report):
    path, _ = report
    assert path.name == "report.md" and path.is_file()
    for name in EXPECTED_PNGS:
        png = path.parent / name
        assert png.is_file(), name
        data = png.read_bytes()
        assert data[:8] == PNG_MAGIC, name
        width, height = struct.unpack(">II", data[16:24])  # IHDR
        assert width >= 800 and height >= 500, (name, width, height)
        assert 20_000 < len(data) < 5_000_000, (name, len(data))


def test_every_figure_embedded_and_present(report):
    path, text = report
    embedded = re.findall(r"!\[[^\]]+\]\(([^)]+)\)", text)
    assert sorted(embedded) == sorted(EXPECTED_PNGS)
    assert all((path.parent / name).is_file() for name in embedded)


def test_tables_are_well_formed_and_numbers_finite(report):
    _, text = report
    assert not re.search(r"\bnan\b|\binf\b", text, re.IGNORECASE)
    block: list[str] = []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            block.append(line)
        elif block:
            counts = {ln.count("|") for ln in block}
            assert len(counts) == 1, block[0]  # a stray "|" in a cell would break the table
            block = []


def test_eq28_rows_carry_our_coefficients_and_verdicts(report, paper_leg):
    _, text = report
    ours = paper_leg.coefficients
    names = {
        "M11_const": "M11 constant",
        "M12_const": "M12 constant",
        "M22": "M22",
        "V1_sin_th1d_th2d": "V1 · sin θ2 θ̇1θ̇2",
        "V1_sin_th2d2": "V1 · sin θ2 θ̇2²",
        "M11_cos": "M11 · cos θ2",
        "G1_cos_th1": "G1 · cos θ1",
        "G2_cos_th12": "G2 · cos(θ1+θ2)",
    }
    for field in fields(Coefficients):
        if field.name not in names:
            continue
        value, printed = getattr(ours, field.name), getattr(PAPER_EQ28, field.name)
        row = _row(text, names[field.name])
        assert f"{value:+.4f}" in row and f"{printed:+.4f}" in row
        differs = abs(value - printed) > 1e-4
        assert ("**differs**" in row) == differs, row
    # The known errata: inertia constants and both V1 terms differ, the rest match.
    assert "8 of 13 coefficients match" in text


def test_eq33_and_section4(report, paper_leg):
    _, text = report
    paper = linearize_paper_style(paper_leg, m11=PAPER_ROW2_M11)
    a21 = _row(text, "A21")
    assert f"{paper.A[1, 0]:+.4f}" in a21 and "| match |" in a21
    a44 = _row(text, "A44")
    assert f"{paper.A[3, 3]:+.4f}" in a44 and "**differs**" in a44 and "typo" in a44
    assert "O2 | 4 dp | 15/16 | (4,1)" in text  # the sign error of the printed O2 entry
    for name, lin in (("exact", linearize(paper_leg)), ("paper-style (ours)", paper)):
        an = analyze(lin)
        ranks = (
            an.controllability_rank, an.observability_rank, *an.controllability_rank_per_input,
            *an.observability_rank_per_output,
        )
        assert ranks == (4, 4, 4, 4, 4, 4)
        assert f"| {name} | " + " | ".join(map(str, ranks)) + " |" in text
        knee = next(m for m in modes(lin.A) if m.eigenvalue.imag > 0.0)
        assert f"{knee.eigenvalue.real:.4f} ± {knee.eigenvalue.imag:.4f}j" in text


def test_free_swing_facts_match_reference_and_report(report, paper_leg):
    """Reference numbers from shared/reference/paper-model-notes.md (independent derivation)."""
    _, text = report
    hanging = LegDynamics(paper_leg).equilibrium(0.0, 0.0)
    facts = swing_facts(simulate_rk4(paper_leg, 60.0), 20.0, hanging)
    assert facts.first_period == pytest.approx(1.515, abs=0.01)
    assert facts.small_period == pytest.approx(1.410, abs=0.005)
    assert facts.decay_rate == pytest.approx(0.146, abs=0.003)
    assert facts.theta_at[0] == pytest.approx(-87.41, abs=0.02)
    assert facts.settle_1deg == pytest.approx(29.4, abs=0.1)
    assert facts.settle_01deg == pytest.approx(44.9, abs=0.1)
    # The report's 60 s run gives the same settling times whatever the plotted duration.
    assert f"{facts.settle_1deg:.2f} s" in _row(text, "within 1° of (−90°, 0°) after")
    assert f"{facts.small_period:.3f} s" in _row(text, "small-amplitude period")


def test_sweeps_converge_in_report(report):
    _, text = report
    assert "22 of 22 runs converge to the analytic equilibrium" in text
    assert "**No instability at τ2 = 1.2 N·m.**" in text
    row = _row(text, "1.2")
    eq = LegDynamics(LegModel.from_anthropometrics(90.0, 1.90)).equilibrium(0.0, 1.2)
    assert f"{math.degrees(eq[0]):.3f}, {math.degrees(eq[1]):.3f}" in row


def test_coefficient_dynamics_equals_leg_dynamics(paper_leg):
    """The helper that runs the printed Eq. (28) equals the model's dynamics for our numbers."""
    ours = CoefficientDynamics(paper_leg.coefficients)
    leg = LegDynamics(paper_leg)
    for state in ((0.3, 0.7, 1.2, -2.0, 1.0, 0.5), (-1.5, 0.0, 0.0, 0.0, 0.0, 0.0),
                  (2.0, -2.5, -3.0, 4.0, -5.0, 2.0)):
        assert ours.forward(*state) == pytest.approx(leg.forward(*state), rel=1e-12, abs=1e-12)


def test_printed_eq28_runs_away_where_ours_settles(paper_leg):
    """The paper's "unstable after 1.2 N·m" is reproduced only by its printed (wrong) V."""
    assert printed_sweep(paper_leg, [(0.0, 1.2)], 20.0)[0].ran_away
    run = torque_sweep(paper_leg, [(0.0, 1.2)], 20.0)[0]
    assert not run.ran_away and run.equilibrium is not None


def test_feasibility_knee_not_held_with_paper_motors(report, paper_leg):
    _, text = report
    knee, _ = torque_feasibility(
        JointSpaceLeg(paper_leg), (0.0, math.radians(120.0)),
        (math.radians(-40.0), math.radians(20.0)), (15.0, 15.0), samples=241,
    )
    assert not knee.feasible and knee.infeasible_ranges[0][0] == 0.0
    hi = math.degrees(knee.infeasible_ranges[0][1])
    assert f"knee **cannot be held** over knee flexion 0.0°…{hi:.1f}°" in text
    stronger = torque_feasibility(
        JointSpaceLeg(paper_leg), (0.0, math.radians(120.0)),
        (math.radians(-40.0), math.radians(20.0)), (25.0, 25.0), samples=61,
    )
    verdict = "\n".join(_feasibility_section([("90 kg", *stronger)], 25.0))
    assert "can be held everywhere" in verdict
