"""`colcon test` lints: ruff (the project's one linter, configured in pyproject.toml) is clean.

In place of ament_flake8/ament_pep257: the same `ruff check .` that `./dev.sh test` runs first,
so a lint error fails the suite however it is started (pytest, colcon test, CI).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest
from paths import ROOT

pytestmark = pytest.mark.linter


def ruff(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    """`ruff check` in the repository (its pyproject.toml) with `args`."""
    if importlib.util.find_spec("ruff") is None:
        pytest.fail("ruff is not installed: pip install -r requirements-dev.txt (pinned there)")
    return subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", *args],
                          input=stdin, capture_output=True, text=True, cwd=ROOT, timeout=120,
                          check=False)


def test_ruff_is_clean() -> None:
    proc = ruff(".")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_a_lint_error_fails() -> None:
    """The check can fail: an unused import and a print in a core module are reported, with
    the project's rules (T20 is this project's, not ruff's default)."""
    proc = ruff("--stdin-filename", "exo_ros/lint_probe.py", "-",
                stdin='"""Probe."""\n\nimport os\n\nprint("x")\n')
    assert proc.returncode == 1
    assert "F401" in proc.stdout and "T201" in proc.stdout
