"""Grade a chapter: run its graded tests in a fresh process and print a score table.

The graded tests live in tests/graded/test_chNN_*.py. Each carries one `exN_M` marker (the exercise) and
one `points(n)` marker. tests/conftest.py records every test's outcome into a JSON file given by
`--grade-json`; this module turns that file into a table and, on request, a Gradescope results.json.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from lego_min.errors import UserError
from lego_min.paths import REPO_ROOT

GRADED_DIR = REPO_ROOT / "tests" / "graded"


@dataclass
class TestResult:
    nodeid: str
    exercise: str  # "1.2"
    points: float
    outcome: str  # "passed", "failed", "skipped", "error"
    message: str = ""  # the failing assertion, one line

    @property
    def passed(self) -> bool:
        return self.outcome == "passed"


@dataclass
class GradeReport:
    chapter: int | None
    source: str
    results: list[TestResult] = field(default_factory=list)

    @property
    def earned(self) -> float:
        return sum(r.points for r in self.results if r.passed)

    @property
    def possible(self) -> float:
        return sum(r.points for r in self.results)

    def table(self) -> str:
        """The per-exercise score table."""
        by_exercise: dict[str, list[TestResult]] = {}
        for result in self.results:
            by_exercise.setdefault(result.exercise, []).append(result)
        rows = [f"{'exercise':<10} {'points':>9}  {'result':<6}  first failure", "-" * 78]
        failing = []
        for exercise in sorted(by_exercise, key=lambda e: tuple(int(x) for x in e.split("."))):
            results = by_exercise[exercise]
            earned = sum(r.points for r in results if r.passed)
            possible = sum(r.points for r in results)
            failures = [r for r in results if not r.passed]
            status = "pass" if not failures else "FAIL"
            rows.append(f"{exercise:<10} {earned:>4g}/{possible:<4g}  {status:<6}  "
                        + (failures[0].nodeid.split("::")[-1] if failures else ""))
            if failures:  # the whole message, on its own lines: the expected value is usually at its end
                rows += [f"{'':<29}{line}" for line in failures[0].message.splitlines() or [""]]
                failing.append(exercise)
        rows.append("-" * 78)
        rows.append(f"{'total':<10} {self.earned:>4g}/{self.possible:<4g}  ({self.source}/)")
        if failing:
            marker = "ex" + failing[0].replace(".", "_")
            rows.append(f"details of one exercise: .venv/bin/python -m pytest -m {marker} --chapter-source {self.source}")
        return "\n".join(rows)

    def gradescope(self) -> dict:
        """Gradescope's autograder results.json format."""
        return {
            "score": self.earned,
            "tests": [
                {
                    "name": f"Exercise {r.exercise}: {r.nodeid.split('::')[-1]}",
                    "score": r.points if r.passed else 0.0,
                    "max_score": r.points,
                    "status": "passed" if r.passed else "failed",
                    "output": r.message,
                }
                for r in self.results
            ],
        }


def graded_test_files(chapter: int | None) -> list[Path]:
    pattern = "test_ch*.py" if chapter is None else f"test_ch{chapter:02d}_*.py"
    files = sorted(GRADED_DIR.glob(pattern))
    if not files:
        raise FileNotFoundError(f"no graded tests for chapter {chapter} in {GRADED_DIR} (expected {pattern})")
    return files


def check_syntax(chapter: int | None, source: str, root: Path = REPO_ROOT) -> None:
    """A chapter file that does not parse fails every one of its tests with only a file and a line: say so first,
    with the offending line, as Python would."""
    from lego_min.course.loader import chapter_path

    numbers = [chapter] if chapter is not None else sorted({int(p.name[7:9]) for p in graded_test_files(None)})
    for number in numbers:
        try:
            path = chapter_path(number, source, root)
        except FileNotFoundError:
            continue  # the graded tests say which chapter file is missing
        try:
            compile(path.read_text(), str(path), "exec")
        except SyntaxError as error:
            line = (error.text or "").rstrip("\n")
            pointer = " " * max((error.offset or 1) - 1, 0) + "^"
            raise UserError(f"{path}, line {error.lineno}: SyntaxError: {error.msg}\n    {line}\n    {pointer}\n"
                            "fix it, then grade again (no exercise can be graded while the file does not parse)") from None


def run_graded_tests(chapter: int | None, source: str = "chapters", extra_args: tuple[str, ...] = ()) -> GradeReport:
    """Run the graded tests of one chapter (or all, chapter=None) against chapters/ or solutions/."""
    files = graded_test_files(chapter)
    check_syntax(chapter, source)
    with tempfile.TemporaryDirectory() as tmp:
        report_path = Path(tmp) / "grade.json"
        command = [
            sys.executable, "-m", "pytest", *map(str, files), "-q", "-p", "no:cacheprovider",
            f"--chapter-source={source}", f"--grade-json={report_path}", *extra_args,
        ]
        # grading scores the student's code: LEGO_REFERENCE must not fill in unsolved exercises
        env = {k: v for k, v in os.environ.items() if k != "LEGO_REFERENCE"}
        completed = subprocess.run(command, cwd=REPO_ROOT, capture_output=True, text=True, env=env)
        if not report_path.exists():
            raise RuntimeError(
                f"the graded tests did not run (pytest exit {completed.returncode}):\n"
                f"{completed.stdout[-3000:]}\n{completed.stderr[-3000:]}"
            )
        raw = json.loads(report_path.read_text())
    return GradeReport(chapter=chapter, source=source, results=[TestResult(**r) for r in raw["results"]])
