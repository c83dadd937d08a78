"""Imported first by the bench scripts: exo_ros and the test helpers from this checkout.

exo_ros from the source tree when the package is not installed, and test/ on sys.path for
test/rosproc.py's Probe (the bench scripts run as ``python bench/<script>.py``, so bench/ is
already there).
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEST = ROOT / "test"

try:
    import exo_ros  # noqa: F401
except ImportError:  # a source checkout without the package installed
    sys.path.insert(0, str(ROOT))
if str(TEST) not in sys.path:
    sys.path.append(str(TEST))
