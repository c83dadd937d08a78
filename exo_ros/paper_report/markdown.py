"""Markdown formatting helpers of the report."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def _fmt(value: float, digits: int = 4) -> str:
    if value is None or not math.isfinite(value):
        return "—" if value is None or math.isnan(value) else ("∞" if value > 0 else "−∞")
    return f"{value:.{digits}f}"



def _matches(ours: float, printed: float, decimals: int) -> bool:
    """True when `ours` agrees with a printed value to ±1 in its last printed digit.

    A relative 1e-5 is also allowed: entries such as A²B are computed from inputs that are
    themselves rounded (M11 = 1.08396), which moves the last printed digit of large entries.
    """
    tol = max(10.0 ** (-decimals), 1e-5 * abs(printed))
    return abs(ours - printed) <= tol * (1.0 + 1e-9)



def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines



def _matrix_block(name: str, matrix: np.ndarray, digits: int = 4) -> list[str]:
    width = max(len(f"{v:.{digits}f}") for v in matrix.ravel()) + 1
    lines = [f"{name} ="]
    for row in matrix:
        lines.append("  [" + " ".join(f"{v:>{width}.{digits}f}" for v in row) + " ]")
    return lines



def _figure(lines: list[str], name: str, caption: str) -> None:
    lines += ["", f"![{caption}]({name})", "", f"*{caption}*", ""]

