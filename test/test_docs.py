"""The documentation that is generated from code is current."""

import subprocess
import sys

from paths import ROOT


def test_parameter_docs_are_current():
    proc = subprocess.run([sys.executable, "scripts/gen_param_docs.py", "--check"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
