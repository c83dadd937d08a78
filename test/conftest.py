"""Shared fixtures (the paper's subject, paths) and the suite's plugins.

required_layers: skips of the netns, vcan and engines layers fail under CI (see there).
"""

from __future__ import annotations

import pytest
from paths import PATIENTS

from exo_ros.model import LegModel

pytest_plugins = ["required_layers"]


@pytest.fixture(scope="session")
def paper_leg() -> LegModel:
    """The paper's subject 1: 90 kg, 1.90 m, paper segment table, b = 0.3, g = 9.8."""
    return LegModel.from_anthropometrics(90.0, 1.90)


@pytest.fixture(scope="session")
def subject1_file():
    return PATIENTS / "subject1_90kg_190cm.yaml"
