"""`lego-min course ...` and `lego-min grade N`."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Union

import tyro

from lego_min.course.build import CHAPTERS_DIR, SOLUTIONS_DIR, build_chapter, build_chapters, solution_files
from lego_min.paths import REPO_ROOT


@dataclass
class Build:
    """Generate the student chapters from solutions/."""

    out: Path = CHAPTERS_DIR
    check: bool = False
    """only check that the chapters in `out` are up to date (exit 1 if not)"""


@dataclass
class Notebook:
    """Write Jupyter notebooks (.ipynb, no outputs) from the chapters."""

    source: Literal["chapters", "solutions"] = "chapters"
    out: Path = REPO_ROOT / "notebooks"


def run_course(argv: list[str], prog: str) -> int:
    command = tyro.cli(
        Union[Annotated[Build, tyro.conf.subcommand("build")], Annotated[Notebook, tyro.conf.subcommand("notebook")]],
        args=argv,
        prog=prog,
    )
    if isinstance(command, Build):
        if command.check:
            stale = [
                s.name for s in solution_files()
                if not (command.out / s.name).exists() or (command.out / s.name).read_text() != build_chapter(s)
            ]
            if stale:
                print(f"out of date in {command.out}: {', '.join(stale)}. Run `lego-min course build`.")
                return 1
            print("chapters are up to date")
            return 0
        for path in build_chapters(SOLUTIONS_DIR, command.out):
            print(f"wrote {path}")
        return 0
    from lego_min.course.notebook import write_notebooks

    for path in write_notebooks(REPO_ROOT / command.source, command.out):
        print(f"wrote {path}")
    return 0


@dataclass
class Grade:
    """Grade a chapter's exercises (a fresh pytest process) and print the score table."""

    chapter: tyro.conf.Positional[int]
    source: Literal["chapters", "solutions"] = "chapters"
    """grade the student files (chapters/) or the reference answers (solutions/)"""
    gradescope: Path | None = None
    """also write a Gradescope-style results.json here"""


def run_grade(argv: list[str], prog: str) -> int:
    from lego_min.course.grading import run_graded_tests

    args = tyro.cli(Grade, args=argv, prog=prog)
    report = run_graded_tests(args.chapter, args.source)
    print(f"Chapter {args.chapter}\n")
    print(report.table())
    if args.gradescope:
        args.gradescope.parent.mkdir(parents=True, exist_ok=True)
        args.gradescope.write_text(json.dumps(report.gradescope(), indent=2))
        print(f"\nwrote {args.gradescope}")
    return 0
