#!/usr/bin/env python3
"""Mutation testing and branch coverage of the safety-critical modules (`./dev.sh mutants`).

"Is there a test" is not enough for the code between a model and a motor: would a test notice
if this line were wrong? For each module in `SCOPE` this seeds small faults with mutmut (a
comparison flipped, `+` for `-`, `min` for `max`, a constant nudged, a `not` dropped, ...), one
at a time, and runs the module's own unit tests (the fast layer: no processes, no VM) against
each. A mutant the tests do not notice is a *survivor*. Every survivor must either be killed by
a test that asserts behaviour, or be listed in `test/mutants-equivalent.txt` with the reason
it cannot change behaviour, one line per mutant:

    exo_ros/safety/limits.py:159: `or not max_effort > 0.0:` -> `or not max_effort >= 0.0:`: why

Entries match a survivor by path, original line and mutated line (the line number is for the
reader: an entry whose number drifted still matches, and the run says so). Branch coverage
(coverage.py, branch = true) of the same tests on the same module is measured beside it.

The table of results (mutants, killed, equivalent, unexplained, kill ratio, branch coverage per
module) is written to docs/mutation.md; the exit status is 1 when a module misses a goal
(`GOALS`) or a survivor is unexplained, which the run lists with its diff.

    python scripts/mutants.py                       # every module in SCOPE
    python scripts/mutants.py exo_ros/safety/limits.py --no-write   # one module, no docs
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Module under test → the unit tests that name it (the fast layer: no node processes, no VM).
SCOPE: dict[str, tuple[str, ...]] = {
    "exo_ros/safety/limits.py": ("test/test_safety_limits.py",),
    "exo_ros/safety/layer.py": ("test/test_safety_layer.py",),
    "exo_ros/safety/estop.py": ("test/test_safety_estop.py",),
    "exo_ros/safety/controlled_stop.py": ("test/test_safety_controlled_stop.py",),
    "exo_ros/canbus/ak_mit.py": ("test/test_canbus_codec.py",),
    "exo_ros/canbus/ak_v3.py": ("test/test_canbus_v3.py",),
    "exo_ros/canbus/driver.py": ("test/test_canbus_driver.py", "test/test_driver_safety.py"),
    "exo_ros/control/law.py": ("test/test_control_law.py",),
    "exo_ros/control/engage.py": ("test/test_control_engage.py",),
    "exo_ros/control/tick.py": ("test/test_control_tick.py",),
}
#: What each module must reach: killed / all mutants, and covered / all branches.
GOALS = {"kill_ratio": 0.95, "branch_coverage": 0.95}
EQUIVALENT_FILE = ROOT / "test" / "mutants-equivalent.txt"
REPORT_FILE = ROOT / "docs" / "mutation.md"
#: What a scratch copy needs to import the package and run its tests.
COPIED = ("exo_ros", "test", "config", "pyproject.toml", "setup.cfg")
#: mutmut's statuses that mean the tests noticed the mutant.
DETECTED = {"killed", "timeout", "caught by type check"}

_ENTRY = re.compile(r"^(?P<path>[^:\s]+):(?P<line>\d+): `(?P<before>.*?)` -> `(?P<after>.*?)`: "
                    r"(?P<why>\S.*)$")


@dataclass(frozen=True)
class Mutation:
    """One mutant as a reader sees it: where, the line before, the line after."""

    path: str
    line: int
    before: str
    after: str

    def entry(self, why: str = "WHY") -> str:
        """Its line for the equivalent list."""
        return f"{self.path}:{self.line}: `{self.before}` -> `{self.after}`: {why}"


@dataclass(frozen=True)
class Equivalent:
    """One line of the equivalent list."""

    mutation: Mutation
    why: str
    source_line: int  # its line in the list, for messages


@dataclass
class ModuleResult:
    """What one module's run found."""

    module: str
    statuses: Counter[str] = field(default_factory=Counter)
    survivors: list[Mutation] = field(default_factory=list)
    equivalent: list[Mutation] = field(default_factory=list)
    unexplained: list[tuple[Mutation, str]] = field(default_factory=list)  # with its diff
    branches: tuple[int, int] = (0, 0)  # covered, all
    lines: tuple[int, int] = (0, 0)

    @property
    def total(self) -> int:
        return sum(self.statuses.values())

    @property
    def killed(self) -> int:
        return sum(n for status, n in self.statuses.items() if status in DETECTED)

    @property
    def kill_ratio(self) -> float:
        return self.killed / self.total if self.total else 1.0

    @property
    def branch_coverage(self) -> float:
        covered, total = self.branches
        return covered / total if total else 1.0

    def misses(self) -> list[str]:
        """The goals this module misses, in words (empty: all met)."""
        out = []
        if self.kill_ratio < GOALS["kill_ratio"]:
            out.append(f"kill ratio {self.kill_ratio:.1%} < {GOALS['kill_ratio']:.0%}")
        if self.branch_coverage < GOALS["branch_coverage"]:
            out.append(f"branch coverage {self.branch_coverage:.1%} < "
                       f"{GOALS['branch_coverage']:.0%}")
        if self.unexplained:
            out.append(f"{len(self.unexplained)} survivor(s) neither killed nor listed")
        return out


def read_equivalents(path: Path = EQUIVALENT_FILE) -> list[Equivalent]:
    """The equivalent list; a malformed line is an error naming it."""
    out = []
    if not path.exists():
        return out
    for number, text in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not text.strip() or text.lstrip().startswith("#"):
            continue
        m = _ENTRY.match(text.strip())
        if m is None:
            raise SystemExit(f"{path}:{number}: not `path:line: `before` -> `after`: why`")
        out.append(Equivalent(Mutation(m["path"], int(m["line"]), m["before"], m["after"]),
                              m["why"], number))
    return out


def mutation_of(module: str, diff: str, source: str | None = None) -> Mutation:
    """A mutant's diff (`mutmut show`) as path, line, before and after (changed lines joined
    with " / "); the line is the first changed line's in the original file.
    """
    removed = [ln[1:].strip() for ln in diff.splitlines()
               if ln.startswith("-") and not ln.startswith("---")]
    added = [ln[1:].strip() for ln in diff.splitlines()
             if ln.startswith("+") and not ln.startswith("+++")]
    before, after = " / ".join(removed), " / ".join(added)
    text = source if source is not None else (ROOT / module).read_text(encoding="utf-8")
    first = removed[0] if removed else ""
    line = next((i for i, ln in enumerate(text.splitlines(), 1) if ln.strip() == first), 0)
    return Mutation(module, line, before, after)


def _scratch_copy(module: str, tests: tuple[str, ...], into: Path) -> Path:
    """The repository's working tree (uncommitted tests included) with a mutmut section."""
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, into / name, ignore=shutil.ignore_patterns(
                "__pycache__", "*.pyc", ".pytest_cache", ".hypothesis"))
        elif src.exists():
            shutil.copy2(src, into / name)
    section = "\n".join([
        "", "[tool.mutmut]",
        'source_paths = ["exo_ros/"]',
        'also_copy = ["config/"]',
        f"only_mutate = [{json.dumps(module)}]",
        f"pytest_add_cli_args_test_selection = {json.dumps(list(tests))}",
        'pytest_add_cli_args = ["-p", "no:random_order", "-p", "no:cacheprovider"]',
        "use_git_change_detection = false", ""])
    with (into / "pyproject.toml").open("a", encoding="utf-8") as fh:
        fh.write(section)
    return into


def _mutmut(args: list[str], cwd: Path, capture: bool = True) -> str:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    done = subprocess.run([sys.executable, "-m", "mutmut", *args], cwd=cwd, env=env,
                          text=True, capture_output=capture, check=False)
    if done.returncode not in (0, 1) and args[0] == "run":
        raise SystemExit(f"mutmut {' '.join(args)} failed ({done.returncode}) in {cwd}:\n"
                         f"{(done.stdout or '')[-3000:]}{(done.stderr or '')[-3000:]}")
    return done.stdout or ""


def run_mutants(module: str, tests: tuple[str, ...], workdir: Path, jobs: int | None = None
                ) -> tuple[Counter[str], list[tuple[Mutation, str]]]:
    """mutmut on `module` with `tests` in a scratch copy: statuses, and each survivor."""
    scratch = workdir / module.replace("/", "_")
    scratch.mkdir()
    _scratch_copy(module, tests, scratch)
    _mutmut(["run", *(["--max-children", str(jobs)] if jobs else [])], scratch)
    statuses: Counter[str] = Counter()
    survived = []
    for line in _mutmut(["results", "--all", "true"], scratch).splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if not sep or "__mutmut_" not in name:
            continue
        statuses[status] += 1
        if status not in DETECTED:
            survived.append(name)
    survivors = []
    for name in survived:
        diff = _mutmut(["show", name], scratch)
        survivors.append((mutation_of(module, diff), diff))
    return statuses, survivors


def branch_coverage(module: str, tests: tuple[str, ...], workdir: Path
                    ) -> tuple[tuple[int, int], tuple[int, int]]:
    """(covered, all) branches and lines of `module` under `tests` (coverage.py, branch)."""
    data = workdir / f"{module.replace('/', '_')}.coverage"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", COVERAGE_FILE=str(data))
    subprocess.run([sys.executable, "-m", "coverage", "run", "--branch", f"--include={module}",
                    "-m", "pytest", "-q", "-p", "no:random_order", "-p", "no:cacheprovider",
                    *tests], cwd=ROOT, env=env, check=False, capture_output=True)
    out = workdir / "coverage.json"
    subprocess.run([sys.executable, "-m", "coverage", "json", "-o", str(out)], cwd=ROOT,
                   env=env, check=True, capture_output=True)
    summary = json.loads(out.read_text())["files"][module]["summary"]
    return ((summary["covered_branches"], summary["num_branches"]),
            (summary["covered_lines"], summary["num_statements"]))


def explain(result: ModuleResult, survivors: list[tuple[Mutation, str]],
            equivalents: list[Equivalent]) -> list[str]:
    """Sort survivors into listed (equivalent) and unexplained; notes on drifted lines."""
    notes = []
    pool = [e for e in equivalents if e.mutation.path == result.module]
    for mutation, diff in survivors:
        match = next((e for e in pool if (e.mutation.before, e.mutation.after) == (
            mutation.before, mutation.after) and e.mutation.line == mutation.line), None)
        match = match or next((e for e in pool if (e.mutation.before, e.mutation.after) == (
            mutation.before, mutation.after)), None)
        result.survivors.append(mutation)
        if match is None:
            result.unexplained.append((mutation, diff))
            continue
        pool.remove(match)
        result.equivalent.append(mutation)
        if match.mutation.line != mutation.line:
            notes.append(f"{EQUIVALENT_FILE.name}:{match.source_line}: the line is now "
                         f"{mutation.line} (was {match.mutation.line})")
    notes += [f"{EQUIVALENT_FILE.name}:{e.source_line}: no such survivor any more (killed, or "
              "the code changed): remove the entry" for e in pool]
    return notes


def report(results: list[ModuleResult]) -> str:
    """docs/mutation.md: the table, the goals, how it was made."""
    rows = ["| module | unit tests | mutants | killed | equivalent (listed) | unexplained | "
            "kill ratio | branch coverage | lines |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        covered, branches = r.branches
        lines_covered, lines = r.lines
        rows.append(
            f"| `{r.module}` | {', '.join(f'`{t}`' for t in SCOPE[r.module])} | {r.total} | "
            f"{r.killed} | {len(r.equivalent)} | {len(r.unexplained)} | {r.kill_ratio:.1%} | "
            f"{r.branch_coverage:.1%} ({covered}/{branches}) | "
            f"{lines_covered / lines if lines else 1.0:.1%} |")
    from importlib.metadata import version

    tool = f"mutmut {version('mutmut')}, coverage {version('coverage')}"
    return "\n".join([
        "# Mutation testing and branch coverage of the safety-critical code", "",
        "Written by `./dev.sh mutants` (scripts/mutants.py); do not edit by hand. Each mutant is "
        "one small seeded fault (mutmut's operators: comparisons, arithmetic, constants, boolean "
        "operators, `min`/`max`, returned values, ...) run against the module's own unit tests; "
        "it is *killed* when a test fails (a timeout counts: the tests noticed). A survivor is "
        "either killed by a new behavioural test or listed in `test/mutants-equivalent.txt` "
        "with the reason it cannot change behaviour. Branch coverage: coverage.py with "
        "`--branch`, the same tests, the same module.", "",
        f"Goals per module: kill ratio ≥ {GOALS['kill_ratio']:.0%} of all mutants, no "
        f"unexplained survivor, branch coverage ≥ {GOALS['branch_coverage']:.0%}.", "",
        *rows, "",
        f"Made {datetime.date.today().isoformat()} with {tool}, Python "
        f"{sys.version.split()[0]}.", ""])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("modules", nargs="*", help="modules of SCOPE (default: all)")
    parser.add_argument("--no-write", action="store_true", help="do not rewrite docs/mutation.md")
    parser.add_argument("--keep", action="store_true", help="keep the scratch copies")
    parser.add_argument("--jobs", type=int, default=None,
                        help="mutants run at once (default: one per CPU)")
    args = parser.parse_args(argv)
    unknown = [m for m in args.modules if m not in SCOPE]
    if unknown:
        parser.error(f"not in SCOPE: {', '.join(unknown)} (scripts/mutants.py)")
    modules = args.modules or list(SCOPE)
    equivalents = read_equivalents()
    workdir = Path(tempfile.mkdtemp(prefix="exo_mutants_"))
    results, failed = [], False
    try:
        for module in modules:
            tests = SCOPE[module]
            print(f"[mutants] {module} ({', '.join(tests)})", flush=True)
            result = ModuleResult(module)
            result.statuses, survivors = run_mutants(module, tests, workdir, args.jobs)
            result.branches, result.lines = branch_coverage(module, tests, workdir)
            for note in explain(result, survivors, equivalents):
                print(f"  note: {note}")
            for mutation, diff in result.unexplained:
                print(f"  UNEXPLAINED {mutation.entry()}\n" + "".join(
                    f"    {ln}\n" for ln in diff.splitlines()))
            misses = result.misses()
            failed |= bool(misses)
            print(f"  {result.total} mutants, {result.killed} killed, {len(result.equivalent)} "
                  f"equivalent, {len(result.unexplained)} unexplained; kill ratio "
                  f"{result.kill_ratio:.1%}, branch coverage {result.branch_coverage:.1%}"
                  + (f"  MISSES: {'; '.join(misses)}" if misses else "  ok"), flush=True)
            results.append(result)
    finally:
        if args.keep:
            print(f"[mutants] scratch copies kept in {workdir}")
        else:
            shutil.rmtree(workdir, ignore_errors=True)
    if not args.no_write and not args.modules:
        REPORT_FILE.write_text(report(results), encoding="utf-8")
        print(f"[mutants] wrote {REPORT_FILE.relative_to(ROOT)}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
