"""The suite's Hypothesis profile (test/conftest.py): no deadline, whatever the test sets."""

import time

from hypothesis import given, settings
from hypothesis import strategies as st


def test_loaded_profile_has_no_deadline() -> None:
    assert settings.default.deadline is None
    assert settings(max_examples=5).deadline is None  # a test's own @settings inherits it


@settings(max_examples=2, database=None)
@given(st.integers())
def test_a_slow_example_is_not_a_failure(_: int) -> None:
    """An example slower than Hypothesis' default 200 ms deadline (a host freeze) passes."""
    time.sleep(0.25)
