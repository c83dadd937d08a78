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
