"""Paths the tests share (not in conftest.py: test/vm has one too, and `conftest` is ambiguous)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PATIENTS = ROOT / "config" / "patients"
