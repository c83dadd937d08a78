"""Shared fixtures (the paper's subject, paths) and the suite's plugins.

required_layers: skips of the netns, vcan and engines layers fail under CI (see there).
rosproc: a node the harness stopped that exited badly fails the test at its teardown.

Hypothesis runs with the profile "exo": no per-example deadline and no too_slow health check.
No property here is about timing, and the shared host freezes for 0.1–1 s now and then, which
the default 200 ms deadline reports as flaky "unreliable timings". Timing itself is tested with
explicit clocks and bounds, not with Hypothesis' deadline.
"""

from __future__ import annotations

import os
import tempfile

import pytest
from hypothesis import HealthCheck, settings
from paths import PATIENTS

from exo_ros.model import LegModel

pytest_plugins = ["required_layers", "rosproc"]

settings.register_profile("exo", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("exo")

# can_driver records its last clean-shutdown pose beside the device file; the tests drive it
# with the repository's config/exoskeleton.yaml, so the suite's pose files go to a directory of
# its own (inherited by every node process and the test VM), never into the source tree.
os.environ.setdefault("EXO_ROS_POSE_DIR", tempfile.mkdtemp(prefix="exo_ros_pose_"))


@pytest.fixture(scope="session")
def paper_leg() -> LegModel:
    """The paper's subject 1: 90 kg, 1.90 m, paper segment table, b = 0.3, g = 9.8."""
    return LegModel.from_anthropometrics(90.0, 1.90)


@pytest.fixture(scope="session")
def subject1_file():
    return PATIENTS / "subject1_90kg_190cm.yaml"
