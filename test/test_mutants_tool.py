"""scripts/mutants.py: the equivalent list, survivors matched to it, the goals."""

from __future__ import annotations

import importlib.util
import sys
from collections import Counter

import pytest
from paths import ROOT

_spec = importlib.util.spec_from_file_location("mutants", ROOT / "scripts" / "mutants.py")
mutants = importlib.util.module_from_spec(_spec)
sys.modules["mutants"] = mutants  # dataclasses look their module up
_spec.loader.exec_module(mutants)

DIFF = """# exo_ros.safety.limits.x_effort_bounds__mutmut_10: survived
--- exo_ros/safety/limits.py
+++ exo_ros/safety/limits.py
@@ -7,7 +7,7 @@
     if not (math.isfinite(q) and math.isfinite(qd) and math.isfinite(bias)) \\
-            or not max_effort > 0.0:
+            or not max_effort >= 0.0:
         return 0.0, 0.0, REASON_SOFT, REASON_SOFT
"""


def test_a_diff_becomes_the_line_of_the_original_file_with_before_and_after():
    source = ("def f():\n    x = 1\n\n    if q \\\n"
              "            or not max_effort > 0.0:\n        pass\n")
    m = mutants.mutation_of("exo_ros/safety/limits.py", DIFF, source)
    assert m.line == 5
    assert (m.before, m.after) == ("or not max_effort > 0.0:", "or not max_effort >= 0.0:")


def test_the_equivalent_list_round_trips_and_refuses_a_malformed_line(tmp_path):
    m = mutants.Mutation("exo_ros/x.py", 12, "a < b", "a <= b")
    path = tmp_path / "eq.txt"
    path.write_text("# comment\n\n" + m.entry("never equal: b is an integer + 0.5") + "\n")
    [entry] = mutants.read_equivalents(path)
    assert entry.mutation == m and entry.why == "never equal: b is an integer + 0.5"
    path.write_text("exo_ros/x.py:12 a < b -> a <= b\n")
    with pytest.raises(SystemExit, match=r"eq\.txt:1"):
        mutants.read_equivalents(path)


def test_survivors_are_listed_or_unexplained_and_a_drifted_line_still_matches():
    listed = mutants.Mutation("exo_ros/x.py", 10, "a < b", "a <= b")
    other = mutants.Mutation("exo_ros/x.py", 20, "c + d", "c - d")
    equivalents = [mutants.Equivalent(mutants.Mutation("exo_ros/x.py", 8, "a < b", "a <= b"),
                                      "why", 3),
                   mutants.Equivalent(mutants.Mutation("exo_ros/x.py", 30, "e", "f"), "why", 4)]
    result = mutants.ModuleResult("exo_ros/x.py", statuses=Counter(killed=98, survived=2))
    notes = mutants.explain(result, [(listed, "diff1"), (other, "diff2")], equivalents)
    assert result.equivalent == [listed] and result.unexplained == [(other, "diff2")]
    assert any("now 10 (was 8)" in n for n in notes)
    assert any(":4: no such survivor" in n for n in notes)


@pytest.mark.parametrize(("killed", "branches", "unexplained", "misses"), [
    (95, (95, 100), 0, []),
    (94, (95, 100), 0, ["kill ratio"]),
    (95, (94, 100), 0, ["branch coverage"]),
    (99, (100, 100), 1, ["survivor"]),
])
def test_the_goals_are_kill_ratio_branch_coverage_and_no_unexplained_survivor(
        killed, branches, unexplained, misses):
    result = mutants.ModuleResult("m.py", statuses=Counter(killed=killed,
                                                            survived=100 - killed))
    result.branches = branches
    result.unexplained = [(mutants.Mutation("m.py", 1, "a", "b"), "")] * unexplained
    found = result.misses()
    assert len(found) == len(misses) and all(w in f for w, f in zip(misses, found, strict=True))


def _row(module: str, source: bytes, killed: int = 96, mutants_: int = 100,
         branches: tuple[int, int] = (99, 100), unexplained: int = 0) -> object:
    return mutants.Row(module=module, mutants=mutants_, killed=killed, equivalent=4,
                       unexplained=unexplained, branches=branches, lines=(50, 50),
                       source_sha256=mutants.source_hash(source), date="2026-12-25",
                       tools={"mutmut": "3.10.0", "coverage": "7.17.3", "python": "3.11.2"})


@pytest.fixture
def project(tmp_path, monkeypatch):
    """A repository of two modules in SCOPE, with the results and the table in tmp_path."""
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "a.py").write_text("A = 1\n")
    (tmp_path / "pkg" / "b.py").write_text("B = 2\n")
    (tmp_path / "docs").mkdir()
    monkeypatch.setattr(mutants, "ROOT", tmp_path)
    monkeypatch.setattr(mutants, "SCOPE", {"pkg/a.py": ("test/test_a.py",),
                                           "pkg/b.py": ("test/test_b.py",)})
    monkeypatch.setattr(mutants, "RESULTS_FILE", tmp_path / "docs" / "mutation.json")
    monkeypatch.setattr(mutants, "REPORT_FILE", tmp_path / "docs" / "mutation.md")
    monkeypatch.setattr(mutants, "EQUIVALENT_FILE", tmp_path / "eq.txt")
    monkeypatch.setattr(mutants, "COPIED", ("pkg", "test"))  # what a run's scratch copy takes
    return tmp_path


def _table_row(text: str, module: str) -> str:
    [line] = [ln for ln in text.splitlines() if ln.startswith(f"| `{module}` |")]
    return line


def test_the_results_file_round_trips_one_row_per_module_in_sorted_order(project):
    rows = {"pkg/b.py": _row("pkg/b.py", b"B = 2\n"), "pkg/a.py": _row("pkg/a.py", b"A = 1\n",
                                                                       killed=90)}
    mutants.write_results(rows)
    assert mutants.read_results() == rows
    text = mutants.RESULTS_FILE.read_text()
    assert text.index('"pkg/a.py"') < text.index('"pkg/b.py"')
    assert '"kill_ratio": 0.9,' in text and '"branch_coverage": 0.99,' in text


def test_no_results_file_is_no_rows_and_a_malformed_one_is_an_error_naming_it(project):
    assert mutants.read_results() == {}
    mutants.RESULTS_FILE.write_text('{"modules": {"pkg/a.py": {"mutants": 3}}}')
    with pytest.raises(SystemExit, match=r"mutation\.json: not a results file"):
        mutants.read_results()


def test_the_table_marks_a_changed_module_stale_a_missing_row_not_run_and_a_missed_goal(
        project):
    rows = {"pkg/a.py": _row("pkg/a.py", b"A = 1\n", killed=97, branches=(95, 100))}
    text = mutants.report(rows)
    line = _table_row(text, "pkg/a.py")
    assert "| 100 | 97 | 4 | 0 | 97.0% | 95.0% (95/100) | 100.0% | 2026-12-25 | ok |" in line
    assert "`test/test_a.py`" in line
    assert "**not run**" in _table_row(text, "pkg/b.py")
    assert "mutmut 3.10.0" in text

    (project / "pkg" / "a.py").write_text("A = 2\n")  # changed since its run
    assert "**stale: the module changed since its run**" in _table_row(
        mutants.report(rows), "pkg/a.py")

    (project / "pkg" / "a.py").write_text("A = 1\n")
    rows = {"pkg/a.py": _row("pkg/a.py", b"A = 1\n", killed=94, branches=(94, 100),
                             unexplained=1)}
    state = _table_row(mutants.report(rows), "pkg/a.py").rsplit("|", 2)[-2]
    assert "kill ratio 94.0% < 95%" in state and "branch coverage 94.0% < 95%" in state
    assert "1 survivor(s) neither killed nor listed" in state


def test_a_row_of_a_module_no_longer_in_scope_is_shown_and_marked(project):
    rows = {"pkg/gone.py": _row("pkg/gone.py", b"")}
    line = _table_row(mutants.report(rows), "pkg/gone.py")
    assert "(not in SCOPE)" in line and "**not in SCOPE; the module no longer exists**" in line


def test_check_rewrites_the_table_and_fails_on_a_stale_missing_or_failing_row(project, capsys):
    rows = {"pkg/a.py": _row("pkg/a.py", b"A = 1\n")}
    mutants.write_results(rows)
    assert mutants.main(["--check"]) == 1  # b was never run
    assert "pkg/b.py: not run" in capsys.readouterr().out
    assert mutants.REPORT_FILE.read_text() == mutants.report(rows)

    rows["pkg/b.py"] = _row("pkg/b.py", b"B = 2\n")
    mutants.write_results(rows)
    assert mutants.main(["--check"]) == 0
    assert "2 of 2 modules meet the goals" in capsys.readouterr().out

    (project / "pkg" / "b.py").write_text("B = 3\n")
    assert mutants.main(["--check"]) == 1
    assert "pkg/b.py: stale" in capsys.readouterr().out

    rows["pkg/b.py"] = _row("pkg/b.py", b"B = 3\n", killed=94)
    mutants.write_results(rows)
    assert mutants.main(["--check"]) == 1
    assert "pkg/b.py: kill ratio 94.0% < 95%" in capsys.readouterr().out


def _fake_run(monkeypatch, statuses: Counter, survivors: list) -> None:
    monkeypatch.setattr(mutants, "run_mutants", lambda module, scratch, jobs:
                        (statuses, survivors))
    monkeypatch.setattr(mutants, "branch_coverage", lambda module, tests, scratch:
                        ((48, 50), (100, 100)))
    _fake_tools(monkeypatch)


def _fake_tools(monkeypatch) -> None:
    monkeypatch.setattr(mutants, "tool_versions", lambda: {"mutmut": "3.10.0",
                                                           "coverage": "7.17.3",
                                                           "python": "3.11.7"})


def test_a_module_run_records_its_row_keeps_the_others_and_regenerates_the_table(
        project, monkeypatch):
    other = _row("pkg/b.py", b"B = 2\n")
    mutants.write_results({"pkg/b.py": other})
    listed = mutants.Mutation("pkg/a.py", 1, "A = 1", "A = 2")
    (project / "eq.txt").write_text(listed.entry("never read") + "\n")
    _fake_run(monkeypatch, Counter(killed=19, survived=1), [(listed, "diff")])

    assert mutants.main(["pkg/a.py", "--jobs", "1"]) == 0
    rows = mutants.read_results()
    assert rows["pkg/b.py"] == other
    row = rows["pkg/a.py"]
    assert (row.mutants, row.killed, row.equivalent, row.unexplained) == (20, 19, 1, 0)
    assert row.branches == (48, 50) and row.lines == (100, 100)
    assert row.source_sha256 == mutants.source_hash(b"A = 1\n")
    assert set(row.tools) == {"mutmut", "coverage", "python"}
    assert mutants.REPORT_FILE.read_text() == mutants.report(rows)
    assert "| 20 | 19 | 1 | 0 | 95.0% | 96.0% (48/50) |" in _table_row(
        mutants.REPORT_FILE.read_text(), "pkg/a.py")


def test_a_run_that_misses_a_goal_fails_and_still_records_it_unless_told_not_to(
        project, monkeypatch):
    _fake_run(monkeypatch, Counter(killed=18, survived=2), [])
    assert mutants.main(["pkg/a.py", "--no-write"]) == 1
    assert not mutants.RESULTS_FILE.exists() and not mutants.REPORT_FILE.exists()
    assert mutants.main(["pkg/a.py"]) == 1
    assert mutants.read_results()["pkg/a.py"].killed == 18
    assert "kill ratio 90.0% < 95%" in mutants.REPORT_FILE.read_text()


def test_check_takes_no_module_and_an_unknown_module_is_refused(project):
    with pytest.raises(SystemExit):
        mutants.main(["--check", "pkg/a.py"])
    with pytest.raises(SystemExit):
        mutants.main(["pkg/c.py"])


def test_a_run_without_mutmut_installed_stops_with_the_remedy(monkeypatch) -> None:
    """Not a pass with no mutants counted: one line saying how to install the tools."""
    import importlib.metadata

    def missing(name: str) -> str:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", missing)
    with pytest.raises(SystemExit, match=r"mutmut is not installed: `./dev.sh mutants`"):
        mutants.tool_versions()


BRANCHY = "def f(x):\n    if x:\n        return 1\n    return 2\n"


def test_branch_coverage_and_the_hash_come_from_the_copy_the_mutants_were_made_from(
        project, monkeypatch):
    """A module edited in the working tree during its (long) run does not lend the row its
    coverage: the tests run on the run's scratch copy, as the mutants did.
    """
    (project / "pkg" / "a.py").write_text(BRANCHY)
    (project / "test").mkdir()
    (project / "test" / "test_a.py").write_text(
        "from pkg.a import f\n\n\ndef test_f():\n    assert f(True) == 1\n")

    def edited_during_the_run(*args):
        (project / "pkg" / "a.py").write_text("def f(x):\n    return 1\n")  # no branch
        return Counter(killed=20), []

    monkeypatch.setattr(mutants, "run_mutants", edited_during_the_run)
    _fake_tools(monkeypatch)
    assert mutants.main(["pkg/a.py"]) == 1  # one of the copy's two branches: 50 %
    row = mutants.read_results()["pkg/a.py"]
    assert row.branches == (1, 2) and row.lines == (3, 4)
    assert row.source_sha256 == mutants.source_hash(BRANCHY.encode())
