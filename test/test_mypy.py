"""The ROS-free core type-checks: mypy, configured in pyproject.toml ([tool.mypy]: everything
but exo_ros/nodes, the libraries without types named there), finds nothing.

Part of the suite so that `./dev.sh test`, CI and `colcon test` all run it. Its cache is
.mypy_cache in the checkout: about 10 s of CPU on a fresh clone, a few after.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest
from paths import ROOT

pytestmark = pytest.mark.linter


def mypy(*args: str) -> subprocess.CompletedProcess[str]:
    """`mypy` in the repository (its pyproject.toml) with `args`."""
    if importlib.util.find_spec("mypy") is None:
        pytest.fail("mypy is not installed: pip install -r requirements-dev.txt (pinned there)")
    return subprocess.run([sys.executable, "-m", "mypy", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=300, check=False)


def test_the_core_type_checks() -> None:
    proc = mypy()
    assert proc.returncode == 0, proc.stdout[-5000:] + proc.stderr[-2000:]
    assert "Success: no issues found" in proc.stdout


def test_a_type_error_fails(tmp_path) -> None:
    """The check can fail: a wrong use of a core type is reported with its code."""
    probe = tmp_path / "probe.py"
    probe.write_text("from exo_ros.canbus.specs import motor_spec\n\n"
                     "limit: str = motor_spec('AK70-10').t_max\n")
    proc = mypy(str(probe))
    assert proc.returncode == 1
    assert "probe.py:3: error" in proc.stdout and "[assignment]" in proc.stdout
