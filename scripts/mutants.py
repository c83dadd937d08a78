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

Each module's run records its result (mutants, killed, equivalent, unexplained, kill ratio,
branch coverage, the module's source hash, the date, the tools' versions) as one row of
docs/mutation.json, and every run regenerates the table docs/mutation.md from that file, so one
module can be rerun alone. A row whose module's source changed since its run is marked stale,
and a module of `SCOPE` without a row is marked not run. The exit status is 1 when a module run
misses a goal (`GOALS`) or a survivor is unexplained, which the run lists with its diff; with
`--check` (no mutants run) it is 1 when any row of the table misses a goal, is stale or is
missing.

    python scripts/mutants.py                       # every module in SCOPE
    python scripts/mutants.py exo_ros/safety/limits.py              # one module: its row
    python scripts/mutants.py exo_ros/safety/limits.py --no-write   # one module, nothing written
    python scripts/mutants.py --check               # the table from the rows; are all goals met?
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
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
    "exo_ros/canbus/driver.py": ("test/test_canbus_driver.py", "test/test_canbus_driver_safety.py",
                                 "test/test_driver_finish_stop.py",
                                 "test/test_cia402_driver.py"),
    "exo_ros/canbus/cia402.py": ("test/test_cia402_protocol.py", "test/test_cia402_device.py",
                                 "test/test_cia402_exo_can.py", "test/test_cia402_driver.py"),
    "exo_ros/canbus/cia402_link.py": ("test/test_cia402_link.py", "test/test_cia402_driver.py",
                                      "test/test_cia402_exo_can.py"),
    "exo_ros/canbus/supervisor.py": ("test/test_canbus_supervisor.py",
                                     "test/test_exo_slave_params.py"),
    "exo_ros/control/law.py": ("test/test_control_law.py",),
    "exo_ros/control/engage.py": ("test/test_control_engage.py",),
    "exo_ros/control/tick.py": ("test/test_control_tick.py", "test/test_control_integral.py"),
    "exo_ros/control/integral.py": ("test/test_control_integral.py",
                                    "test/test_control_time_base.py",
                                    "test/test_control_assist.py"),
    "exo_ros/control/runtime.py": ("test/test_control_runtime.py",),
}
#: What each module must reach: killed / all mutants, and covered / all branches.
GOALS = {"kill_ratio": 0.95, "branch_coverage": 0.95}
EQUIVALENT_FILE = ROOT / "test" / "mutants-equivalent.txt"
REPORT_FILE = ROOT / "docs" / "mutation.md"
#: Each module's last recorded run (the table is made from it).
RESULTS_FILE = ROOT / "docs" / "mutation.json"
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
        return goal_misses(self.kill_ratio, self.branch_coverage, len(self.unexplained))

    def row(self, source: bytes, tools: dict[str, str], date: str) -> Row:
        """Its row of the results file, for the module's source as it was run."""
        return Row(module=self.module, mutants=self.total, killed=self.killed,
                   equivalent=len(self.equivalent), unexplained=len(self.unexplained),
                   branches=self.branches, lines=self.lines, source_sha256=source_hash(source),
                   date=date, tools=tools)


def goal_misses(kill_ratio: float, branch_coverage: float, unexplained: int) -> list[str]:
    """The goals missed by these numbers, in words (empty: all met)."""
    out = []
    if kill_ratio < GOALS["kill_ratio"]:
        out.append(f"kill ratio {kill_ratio:.1%} < {GOALS['kill_ratio']:.0%}")
    if branch_coverage < GOALS["branch_coverage"]:
        out.append(f"branch coverage {branch_coverage:.1%} < {GOALS['branch_coverage']:.0%}")
    if unexplained:
        out.append(f"{unexplained} survivor(s) neither killed nor listed")
    return out


def source_hash(source: bytes) -> str:
    """What a row remembers of the module it was run on (a changed module makes it stale)."""
    return hashlib.sha256(source).hexdigest()


@dataclass(frozen=True)
class Row:
    """One module's recorded run: a row of docs/mutation.json and of the table."""

    module: str
    mutants: int
    killed: int
    equivalent: int
    unexplained: int
    branches: tuple[int, int]  # covered, all
    lines: tuple[int, int]
    source_sha256: str
    date: str  # ISO date of the run
    tools: dict[str, str]  # name → version (mutmut, coverage, python)

    @property
    def kill_ratio(self) -> float:
        return self.killed / self.mutants if self.mutants else 1.0

    @property
    def branch_coverage(self) -> float:
        covered, total = self.branches
        return covered / total if total else 1.0

    def misses(self) -> list[str]:
        """The goals its run missed, in words."""
        return goal_misses(self.kill_ratio, self.branch_coverage, self.unexplained)

    def is_stale(self, source: bytes) -> bool:
        """Whether the module's source is no longer the one this row was run on."""
        return source_hash(source) != self.source_sha256

    def to_json(self) -> dict[str, object]:
        return {"mutants": self.mutants, "killed": self.killed, "equivalent": self.equivalent,
                "unexplained": self.unexplained, "kill_ratio": round(self.kill_ratio, 4),
                "branches": list(self.branches), "branch_coverage":
                round(self.branch_coverage, 4), "lines": list(self.lines),
                "source_sha256": self.source_sha256, "date": self.date, "tools": self.tools}

    @classmethod
    def from_json(cls, module: str, data: dict) -> Row:
        covered, branches = data["branches"]
        lines_covered, lines = data["lines"]
        return cls(module=module, mutants=int(data["mutants"]), killed=int(data["killed"]),
                   equivalent=int(data["equivalent"]), unexplained=int(data["unexplained"]),
                   branches=(int(covered), int(branches)),
                   lines=(int(lines_covered), int(lines)),
                   source_sha256=str(data["source_sha256"]), date=str(data["date"]),
                   tools={str(k): str(v) for k, v in data["tools"].items()})


def read_results(path: Path | None = None) -> dict[str, Row]:
    """The recorded rows by module (none yet: empty); a malformed file is an error naming it."""
    path = RESULTS_FILE if path is None else path
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return {module: Row.from_json(module, row) for module, row in data["modules"].items()}
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise SystemExit(f"{path}: not a results file ({type(exc).__name__}: {exc}); rerun "
                         "the modules or restore it from git") from None


def write_results(rows: dict[str, Row], path: Path | None = None) -> None:
    """The rows, one object per module in sorted order (a rerun changes only its own lines)."""
    path = RESULTS_FILE if path is None else path
    data = {"modules": {module: rows[module].to_json() for module in sorted(rows)}}
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n", encoding="utf-8")


def row_problems(module: str, row: Row | None, source: bytes | None) -> list[str]:
    """Why a module's row does not show its goals met now: missing, stale, or goals missed."""
    if row is None:
        return ["not run"]
    if source is None:
        return ["the module no longer exists"]
    problems = ["stale: the module changed since its run"] if row.is_stale(source) else []
    return problems + row.misses()


def read_equivalents(path: Path | None = None) -> list[Equivalent]:
    """The equivalent list; a malformed line is an error naming it."""
    path = EQUIVALENT_FILE if path is None else path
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
    """The repository's working tree (uncommitted tests included) with a mutmut section: the
    one snapshot a module's run takes its mutants, its coverage and its source hash from.
    """
    into.mkdir()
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


def run_mutants(module: str, scratch: Path, jobs: int | None = None
                ) -> tuple[Counter[str], list[tuple[Mutation, str]]]:
    """mutmut on `module` in the scratch copy (`_scratch_copy`): statuses, and each survivor
    (its line numbered in the scratch copy's source, the one the mutants were made from).
    """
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
    source = (scratch / module).read_text(encoding="utf-8")
    for name in survived:
        diff = _mutmut(["show", name], scratch)
        survivors.append((mutation_of(module, diff, source), diff))
    return statuses, survivors


def branch_coverage(module: str, tests: tuple[str, ...], scratch: Path
                    ) -> tuple[tuple[int, int], tuple[int, int]]:
    """(covered, all) branches and lines of `module` under `tests` (coverage.py, branch), in
    the scratch copy the mutants come from: the working tree may change during a long run.
    """
    data = scratch.parent / f"{scratch.name}.coverage"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", COVERAGE_FILE=str(data),
               PYTHONDONTWRITEBYTECODE="1")
    # `-m` puts the scratch copy first on sys.path: its package, not the editable install's.
    done = subprocess.run([sys.executable, "-m", "coverage", "run", "--branch",
                           f"--include={module}", "-m", "pytest", "-q", "-p", "no:random_order",
                           "-p", "no:cacheprovider", *tests], cwd=scratch, env=env, check=False,
                          capture_output=True, text=True)
    out = scratch.parent / f"{scratch.name}.coverage.json"
    subprocess.run([sys.executable, "-m", "coverage", "json", "-o", str(out)], cwd=scratch,
                   env=env, check=True, capture_output=True)
    files = json.loads(out.read_text())["files"]
    if module not in files:
        raise SystemExit(f"coverage: {module} of {scratch} not measured by {' '.join(tests)}:"
                         f"\n{done.stdout[-3000:]}{done.stderr[-3000:]}")
    summary = files[module]["summary"]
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


def _read_source(module: str, root: Path) -> bytes | None:
    path = root / module
    return path.read_bytes() if path.exists() else None


def report(rows: dict[str, Row], scope: dict[str, tuple[str, ...]] | None = None,
           root: Path | None = None) -> str:
    """docs/mutation.md from the recorded rows: the table, the goals, how each row was made.

    Every module of `scope` has a row (not run yet: says so); a row whose module changed since
    its run is marked stale, and so is any recorded module no longer in scope.
    """
    scope = SCOPE if scope is None else scope
    root = ROOT if root is None else root
    table = ["| module | unit tests | mutants | killed | equivalent (listed) | unexplained | "
             "kill ratio | branch coverage | lines | run | state |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    tools: set[str] = set()
    for module in [*scope, *sorted(set(rows) - set(scope))]:
        tests = ", ".join(f"`{t}`" for t in scope.get(module, ())) or "(not in SCOPE)"
        row = rows.get(module)
        if row is None:
            table.append(f"| `{module}` | {tests} | | | | | | | | | **not run** |")
            continue
        problems = row_problems(module, row, _read_source(module, root))
        if module not in scope:
            problems.insert(0, "not in SCOPE")
        covered, branches = row.branches
        lines_covered, lines = row.lines
        state = "ok" if not problems else "**" + "; ".join(problems) + "**"
        table.append(
            f"| `{module}` | {tests} | {row.mutants} | {row.killed} | {row.equivalent} | "
            f"{row.unexplained} | {row.kill_ratio:.1%} | {row.branch_coverage:.1%} "
            f"({covered}/{branches}) | {lines_covered / lines if lines else 1.0:.1%} | "
            f"{row.date} | {state} |")
        tools.add(", ".join(f"{name} {version}" for name, version in sorted(row.tools.items())))
    return "\n".join([
        "# Mutation testing and branch coverage of the safety-critical code", "",
        "Written by `./dev.sh mutants` (scripts/mutants.py) from the rows of docs/mutation.json; "
        "do not edit by hand. Each module's run records its own row, so a module can be rerun "
        "alone. Each mutant is one small seeded fault (mutmut's operators: comparisons, "
        "arithmetic, constants, boolean operators, `min`/`max`, returned values, ...) run "
        "against the module's own unit tests; it is *killed* when a test fails (a timeout "
        "counts: the tests noticed). A survivor is either killed by a new behavioural test or "
        "listed in `test/mutants-equivalent.txt` with the reason it cannot change behaviour. "
        "Branch coverage: coverage.py with `--branch`, the same tests, the same module. A row "
        "is *stale* when its module's source changed since the run (rerun "
        "`./dev.sh mutants MODULE`); `./dev.sh mutants --check` fails on a stale, missing or "
        "failing row.", "",
        f"Goals per module: kill ratio ≥ {GOALS['kill_ratio']:.0%} of all mutants, no "
        f"unexplained survivor, branch coverage ≥ {GOALS['branch_coverage']:.0%}.", "",
        *table, "",
        "Made with " + ("; ".join(sorted(tools)) if tools else "(no run recorded)") + ".", ""])


def tool_versions() -> dict[str, str]:
    """The versions a row is made with; a clear stop where the tools are not installed (a
    run without mutmut would otherwise count no mutant and pass)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return {"mutmut": version("mutmut"), "coverage": version("coverage"),
                "python": sys.version.split()[0]}
    except PackageNotFoundError as exc:
        raise SystemExit(f"mutants: {exc.name} is not installed: `./dev.sh mutants` installs "
                         "it (requirements-mutants.txt)") from None


def check(rows: dict[str, Row], scope: dict[str, tuple[str, ...]] | None = None,
          root: Path | None = None) -> list[str]:
    """Every module of SCOPE whose row is missing, stale or misses a goal, in words."""
    scope = SCOPE if scope is None else scope
    root = ROOT if root is None else root
    return [f"{module}: {'; '.join(problems)}" for module in scope
            if (problems := row_problems(module, rows.get(module), _read_source(module, root)))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("modules", nargs="*", help="modules of SCOPE (default: all)")
    parser.add_argument("--no-write", action="store_true",
                        help="record nothing: neither docs/mutation.json nor docs/mutation.md")
    parser.add_argument("--check", action="store_true",
                        help="run no mutants: rewrite docs/mutation.md from docs/mutation.json "
                             "and fail if a module's row is missing, stale or misses a goal")
    parser.add_argument("--keep", action="store_true", help="keep the scratch copies")
    parser.add_argument("--jobs", type=int, default=None,
                        help="mutants run at once (default: one per CPU)")
    args = parser.parse_args(argv)
    unknown = [m for m in args.modules if m not in SCOPE]
    if unknown:
        parser.error(f"not in SCOPE: {', '.join(unknown)} (scripts/mutants.py)")
    if args.check and args.modules:
        parser.error("--check runs no module: give it none")
    rows = read_results()
    if args.check:
        if not args.no_write:
            REPORT_FILE.write_text(report(rows), encoding="utf-8")
        problems = check(rows)
        for problem in problems:
            print(f"[mutants] {problem}")
        print(f"[mutants] {len(SCOPE) - len(problems)} of {len(SCOPE)} modules meet the goals")
        return 1 if problems else 0
    modules = args.modules or list(SCOPE)
    read_equivalents()  # a malformed list stops the run now, not after its mutants
    workdir = Path(tempfile.mkdtemp(prefix="exo_mutants_"))
    failed = False
    tools = tool_versions()
    try:
        for module in modules:
            tests = SCOPE[module]
            print(f"[mutants] {module} ({', '.join(tests)})", flush=True)
            # One snapshot for the mutants, the coverage and the row's source hash.
            scratch = _scratch_copy(module, tests, workdir / module.replace("/", "_"))
            source = (scratch / module).read_bytes()
            result = ModuleResult(module)
            result.statuses, survivors = run_mutants(module, scratch, args.jobs)
            result.branches, result.lines = branch_coverage(module, tests, scratch)
            # Read again now: a module's run is long, its list may be completed meanwhile.
            for note in explain(result, survivors, read_equivalents()):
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
            if not args.no_write:  # each module's row as soon as it is done
                rows = read_results()  # another run may have recorded a row meanwhile
                rows[module] = result.row(source, tools, datetime.date.today().isoformat())
                write_results(rows)
                REPORT_FILE.write_text(report(rows), encoding="utf-8")
                print(f"[mutants] recorded in {RESULTS_FILE.relative_to(ROOT)}, "
                      f"{REPORT_FILE.relative_to(ROOT)}", flush=True)
    finally:
        if args.keep:
            print(f"[mutants] scratch copies kept in {workdir}")
        else:
            shutil.rmtree(workdir, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
