"""`lego-min course ...` and `lego-min grade N`."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Union

import tyro

from lego_min.course.build import CHAPTERS_DIR, SOLUTIONS_DIR, WORK_DIR, build_chapter, build_chapters, solution_files, start_work
from lego_min.paths import REPO_ROOT


@dataclass
class Build:
    """Generate the student chapters from solutions/."""

    out: Path = CHAPTERS_DIR
    check: bool = False
    """only check that the chapters in `out` are up to date (exit 1 if not)"""


@dataclass
class Start:
    """Copy the chapters into work/, your own folder: write your answers there; `lego-min grade N` grades it."""

    out: Path = WORK_DIR
    """where your copies go (git ignores work/); a file already there is yours and is never overwritten"""


@dataclass
class Notebook:
    """Write Jupyter notebooks (.ipynb, no outputs) from the chapters."""

    source: Literal["chapters", "solutions", "work"] = "chapters"
    out: Path = REPO_ROOT / "notebooks"
    force: bool = False
    """replace notebooks that already exist (they may hold your answers: without --force they are kept)"""


def run_course(argv: list[str], prog: str) -> int:
    command = tyro.cli(
        Union[Annotated[Build, tyro.conf.subcommand("build")], Annotated[Start, tyro.conf.subcommand("start")],
              Annotated[Notebook, tyro.conf.subcommand("notebook")]],
        args=argv,
        prog=prog,
    )
    if isinstance(command, Start):
        copied, kept = start_work(CHAPTERS_DIR, command.out)
        for path in copied:
            print(f"wrote {path}")
        for path in kept:
            print(f"kept {path} (your answers; delete it yourself to start that chapter over)")
        print(f"write your answers in {command.out}/NN_*.py, then `lego-min grade N` grades them")
        return 0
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

    source = WORK_DIR if command.source == "work" else REPO_ROOT / command.source
    written, kept = write_notebooks(source, command.out, overwrite=command.force)
    for path in written:
        print(f"wrote {path}")
    for path in kept:
        print(f"kept {path} (it exists and may hold your answers; --force replaces it)")
    return 0


@dataclass
class Grade:
    """Grade a chapter's exercises (a fresh pytest process) and print the score table."""

    chapter: tyro.conf.Positional[int]
    source: Literal["auto", "work", "chapters", "solutions"] = "auto"
    """auto: your copy in work/ when you have one (`lego-min course start`), else chapters/; or the reference
    answers (solutions/)"""
    gradescope: Path | None = None
    """also write a Gradescope-style results.json here"""


def run_grade(argv: list[str], prog: str) -> int:
    from lego_min.course.grading import run_graded_tests

    from lego_min.course.loader import chapter_path

    args = tyro.cli(Grade, args=argv, prog=prog)
    source = args.source
    if source == "auto":
        source = "work" if list(WORK_DIR.glob(f"{args.chapter:02d}_*.py")) else "chapters"
    if source == "work":
        from lego_min.course.notebook import sync_notebook

        script = chapter_path(args.chapter, "work")
        backup = sync_notebook(script)
        if backup is not None:
            print(f"{script.with_suffix('.ipynb').name} is newer than {script.name}: grading the notebook's answers "
                  f"(written into {script}; the script as it was is in {backup})")
    report = run_graded_tests(args.chapter, source)
    print(f"Chapter {args.chapter}: {chapter_path(args.chapter, source)}\n")
    print(report.table())
    if args.gradescope:
        args.gradescope.parent.mkdir(parents=True, exist_ok=True)
        args.gradescope.write_text(json.dumps(report.gradescope(), indent=2))
        print(f"\nwrote {args.gradescope}")
    return 0


@dataclass
class Hint:
    """Reveal the next code-level hint of an exercise; the chapter itself keeps only the idea (`## Hint:`)."""

    exercise: tyro.conf.Positional[str]
    """the exercise id, e.g. 3.2"""
    all: bool = False
    """show every code hint of the exercise at once"""


HINTS_SEEN = WORK_DIR / ".hints.json"  # how many code hints of each exercise were shown (git ignores work/)


def run_hint(argv: list[str], prog: str) -> int:
    from lego_min.course.build import code_hints
    from lego_min.course.loader import chapter_path
    from lego_min.errors import UserError

    args = tyro.cli(Hint, args=argv, prog=prog)
    number = args.exercise.split(".")[0]
    try:
        hints = code_hints(chapter_path(int(number), "solutions")).get(args.exercise) if number.isdigit() else None
    except FileNotFoundError:  # no such chapter
        hints = None
    if hints is None:
        raise UserError(f"no exercise {args.exercise!r}: give its id as in the chapter, e.g. `{prog} 3.2`")
    seen = json.loads(HINTS_SEEN.read_text()) if HINTS_SEEN.exists() else {}
    shown = len(hints) if args.all else min(len(hints), seen.get(args.exercise, 0) + 1)
    if not hints:
        print(f"Exercise {args.exercise} has no code hint: the hint in the chapter is all there is.")
        return 0
    for i, text in enumerate(hints[:shown], start=1):
        print(f"Exercise {args.exercise}, code hint {i} of {len(hints)}: {text}")
    if shown < len(hints):
        print(f"(`{prog} {args.exercise}` again for the next one)")
    seen[args.exercise] = max(shown, seen.get(args.exercise, 0))
    HINTS_SEEN.parent.mkdir(parents=True, exist_ok=True)
    HINTS_SEEN.write_text(json.dumps(seen, indent=1))
    return 0
