"""The required_layers plugin: layer skips fail under CI and are summed up locally.

Each case runs a small fake suite in-process with pytester, the environment set explicitly
(the outer run may itself be under CI=true).
"""

from __future__ import annotations

import pytest

pytest_plugins = ["pytester"]

ENV = ("CI", "EXO_REQUIRE_NETNS", "EXO_REQUIRE_VM", "EXO_REQUIRE_ENGINES")

FAKE = """
import pytest

@pytest.mark.netns
@pytest.mark.skipif(True, reason="needs an isolated network namespace: fake")
def test_process():
    pass

@pytest.fixture
def vm():
    pytest.skip("test VM unavailable: no qemu here")

@pytest.mark.vcan
def test_guest(vm):
    pass

@pytest.mark.engines
def test_engine():
    pytest.importorskip("no_such_engine_module")

def test_core():
    pass

@pytest.mark.skip(reason="an ordinary skip")
def test_other():
    pass

@pytest.mark.netns
@pytest.mark.xfail(reason="known")
def test_known():
    assert False
"""


@pytest.fixture
def suite(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> pytest.Pytester:
    for name in ENV:
        monkeypatch.delenv(name, raising=False)
    pytester.makepyfile(test_fake=FAKE)
    return pytester


def run(suite: pytest.Pytester) -> pytest.RunResult:
    return suite.runpytest_inprocess("-p", "required_layers", "-rA", "-p", "no:cacheprovider")


def test_locally_layer_skips_stand_and_are_summed_up(suite: pytest.Pytester) -> None:
    result = run(suite)
    result.assert_outcomes(passed=1, skipped=4, xfailed=1)
    assert result.ret == 0
    lines = [line for line in result.outlines if line.startswith("exo_ros: NOT RUN here")]
    assert len(lines) == 1, result.outlines
    line = lines[0]
    assert "netns: 1 tests (needs an isolated network namespace: fake)" in line
    assert "vcan: 1 tests (test VM unavailable: no qemu here)" in line
    assert "engines: 1 tests (could not import 'no_such_engine_module'" in line
    assert "ordinary" not in line


@pytest.mark.parametrize("var", ["CI", "EXO_REQUIRE_NETNS"])
def test_required_netns_skip_is_a_failure_with_the_reason(
        suite: pytest.Pytester, monkeypatch: pytest.MonkeyPatch, var: str) -> None:
    monkeypatch.setenv(var, "true" if var == "CI" else "1")
    result = run(suite)
    assert result.ret == pytest.ExitCode.TESTS_FAILED
    out = result.stdout.str()
    assert "required layer 'netns'" in out
    assert "needs an isolated network namespace: fake" in out
    outcomes = result.parseoutcomes()
    # The skipif marker is evaluated at set-up: reported as an error there.
    assert outcomes.get("errors", 0) + outcomes.get("failed", 0) >= 1
    assert outcomes.get("xfailed") == 1  # an xfail is not a skip
    if var == "CI":  # everything required: no layer test skipped
        assert outcomes.get("skipped") == 1  # the ordinary skip only
        assert "required layer 'vcan'" in out and "no qemu here" in out
        assert "required layer 'engines'" in out and "no_such_engine_module" in out
        assert "NOT RUN here" not in out
    else:  # only netns required: the others still skip, and say so
        assert outcomes.get("skipped") == 3
        assert "required layer 'vcan'" not in out
        assert "NOT RUN here" in out and "netns:" not in out.split("NOT RUN here")[1]


def test_ci_false_does_not_require(suite: pytest.Pytester,
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CI", "false")
    assert run(suite).ret == 0
