"""Generate the student chapters from the solutions (nbgrader-style solution regions).

In `solutions/NN_slug.py` an exercise is a region inside a function:

    ### BEGIN SOLUTION Exercise 1.2: sample a point uniformly inside a ring's wall
    ## Hint: the idea, kept in the student's chapter.
    ## Code hint: how to write it; not in the chapter, revealed one line at a time by `lego-min hint 1.2`.
    ...the reference answer...
    ### END SOLUTION

The student version keeps the `## Hint:` lines and replaces the rest of the region with
`raise NotImplementedError("Exercise 1.2: sample a point uniformly inside a ring's wall")`.

Written questions live in markdown cells; their answers, between `# ### BEGIN ANSWER` and `# ### END ANSWER`,
stay in the solutions and become a line to write on in the student's chapter.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from lego_min.errors import UserError
from lego_min.paths import REPO_ROOT

SOLUTIONS_DIR = REPO_ROOT / "solutions"
CHAPTERS_DIR = REPO_ROOT / "chapters"

_BEGIN = re.compile(r"^(?P<indent>\s*)### BEGIN SOLUTION(?P<rest>.*)$")
_END = re.compile(r"^\s*### END SOLUTION\s*$")
_EXERCISE = re.compile(r"^\s*Exercise (?P<id>\d+\.\d+):\s*(?P<task>\S.*?)\s*$")
_HINT = re.compile(r"^\s*## Hint:")
_CODE_HINT = re.compile(r"^\s*## Code hint:\s?(?P<text>.*)$")
_ANSWER_BEGIN = re.compile(r"^#\s*### BEGIN ANSWER\s*$")
_ANSWER_END = re.compile(r"^#\s*### END ANSWER\s*$")
ANSWER_PLACEHOLDER = "# *Your answer:*\n#\n"
_CHAPTER_FILE = re.compile(r"^(?P<number>\d{2})_[a-z0-9_]+\.py$")

GENERATED_NOTICE = (
    "# GENERATED FILE: made by `lego-min course build` from solutions/{name}; do not edit it by hand.\n"
    "# Fill in the exercises (each raises NotImplementedError) and check them with `lego-min grade {number}`.\n"
)


WORK_DIR = REPO_ROOT / "work"  # the student's copies; git ignores it and no test reads it
STUDENT_NOTICE = (
    "# Your copy of chapter {number}: write your answers in this file or in the notebook of the same name beside it\n"
    "# (they are yours; nothing regenerates them). Each exercise raises NotImplementedError until you fill it in.\n"
    "# Grade it with `lego-min grade {number}` (it grades the notebook when you saved that last).\n"
)


def start_work(chapters_dir: Path = CHAPTERS_DIR, work_dir: Path = WORK_DIR) -> tuple[list[Path], list[Path]]:
    """Copy the student chapters into work_dir with the student's header, each with its notebook (paired with
    the script, see lego_min.course.notebook); (written, kept). A file already in work_dir holds the student's
    answers and is never overwritten (new chapters are added beside it)."""
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    copied, kept = [], []
    for chapter in sorted(Path(chapters_dir).glob("[0-9][0-9]_*.py")):
        target = work_dir / chapter.name
        if target.exists():
            kept.append(target)
            continue
        text = chapter.read_text(encoding="utf-8")
        notice = GENERATED_NOTICE.format(name=chapter.name, number=chapter_number(chapter))
        body = text[len(notice):] if text.startswith(notice) else text
        target.write_text(STUDENT_NOTICE.format(number=chapter_number(chapter)) + body, encoding="utf-8")
        copied.append(target)
    from lego_min.course.notebook import write_notebooks

    notebooks, _ = write_notebooks(work_dir, work_dir)  # each paired with its script; an existing one is kept
    return copied + notebooks, kept


class ChapterFormatError(UserError):
    """A solution file whose exercise markers cannot be turned into a student chapter."""


@dataclass(frozen=True)
class Exercise:
    id: str  # "1.2"
    task: str  # one line: what the student implements
    chapter: int
    line: int  # 1-based line of the BEGIN marker in the solution file

    @property
    def marker(self) -> str:
        """The pytest marker of this exercise's graded tests, e.g. 'ex1_2'."""
        return "ex" + self.id.replace(".", "_")


def chapter_number(path: Path) -> int:
    match = _CHAPTER_FILE.match(path.name)
    if not match:
        raise ChapterFormatError(f"{path}: chapter files are named NN_slug.py (e.g. 01_toys.py)")
    return int(match["number"])


def solution_files(solutions_dir: Path = SOLUTIONS_DIR) -> list[Path]:
    return sorted(p for p in Path(solutions_dir).glob("[0-9][0-9]_*.py"))


def _parse(text: str, path: Path, keep: frozenset[str] = frozenset()) -> tuple[list[Exercise], list[str]]:
    """Return the exercises of a solution file and its student version's lines (with `keep` ids solved)."""
    number = chapter_number(path)
    exercises: list[Exercise] = []
    out: list[str] = []
    region: Exercise | None = None
    indent = ""
    hints: list[str] = []
    stubs: list[tuple[int, str]] = []  # (line index in out, exercise id) of each unsolved exercise's raise
    answer_line = None
    for lineno, line in enumerate(text.splitlines(keepends=True), start=1):
        if _ANSWER_BEGIN.match(line.rstrip("\n")):
            if answer_line is not None:
                raise ChapterFormatError(f"{path}:{lineno}: BEGIN ANSWER inside the answer opened at line {answer_line}")
            answer_line = lineno
            out.append(ANSWER_PLACEHOLDER)
            continue
        if _ANSWER_END.match(line.rstrip("\n")):
            if answer_line is None:
                raise ChapterFormatError(f"{path}:{lineno}: END ANSWER without a BEGIN ANSWER")
            answer_line = None
            continue
        if answer_line is not None:
            continue  # the written answer stays in the solutions
        begin = _BEGIN.match(line.rstrip("\n"))
        if begin:
            if region is not None:
                raise ChapterFormatError(f"{path}:{lineno}: BEGIN SOLUTION inside the region opened at line {region.line}")
            header = _EXERCISE.match(begin["rest"])
            if not header:
                raise ChapterFormatError(
                    f"{path}:{lineno}: write the marker as '### BEGIN SOLUTION Exercise {number}.M: <one-line task>'"
                )
            ex_id = header["id"]
            if int(ex_id.split(".")[0]) != number:
                raise ChapterFormatError(f"{path}:{lineno}: Exercise {ex_id} is in chapter {number}; number it {number}.M")
            if any(e.id == ex_id for e in exercises):
                raise ChapterFormatError(f"{path}:{lineno}: Exercise {ex_id} is defined twice; each id is unique")
            region = Exercise(id=ex_id, task=header["task"], chapter=number, line=lineno)
            indent, hints = begin["indent"], []
            exercises.append(region)
            continue
        if _END.match(line.rstrip("\n")):
            if region is None:
                raise ChapterFormatError(f"{path}:{lineno}: END SOLUTION without a BEGIN SOLUTION")
            if region.id not in keep:
                message = f"Exercise {region.id}: {region.task}"
                out.extend(hints)
                out.append(f"{indent}raise NotImplementedError({message!r})\n")
                stubs.append((len(out) - 1, region.id))
            region = None
            continue
        if region is None or region.id in keep:
            out.append(line)
        elif _HINT.match(line):
            hints.append(line)
    if region is not None:
        raise ChapterFormatError(f"{path}:{region.line}: BEGIN SOLUTION for Exercise {region.id} is never closed")
    if answer_line is not None:
        raise ChapterFormatError(f"{path}:{answer_line}: BEGIN ANSWER is never closed (# ### END ANSWER)")
    return exercises, _mark_exercise_functions(out, stubs)


def code_hints(path: Path) -> dict[str, list[str]]:
    """{exercise id: its `## Code hint:` lines, in order} of a solution file (what `lego-min hint` reveals)."""
    hints: dict[str, list[str]] = {}
    current = None
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        begin = _BEGIN.match(line)
        if begin:
            header = _EXERCISE.match(begin["rest"])
            current = header["id"] if header else None
            if current:
                hints.setdefault(current, [])
        elif _END.match(line):
            current = None
        elif current and _CODE_HINT.match(line):
            hints[current].append(_CODE_HINT.match(line)["text"])
    return hints


_DEF = re.compile(r"^(?P<indent>\s*)(async\s+)?def\s+\w+")
REFERENCE_IMPORT = ("from lego_min.course.reference import exercise  "
                    "# LEGO_REFERENCE=1 runs the exercises you have not solved yet on the reference answers\n")


def _mark_exercise_functions(out: list[str], stubs: list[tuple[int, str]]) -> list[str]:
    """Put `@exercise("N.M")` above the function that holds each unsolved exercise (see course.reference) and
    import it once, after `from __future__` (or before the first import)."""
    out = list(out)
    marks = []
    for index, exercise_id in stubs:
        depth = len(out[index]) - len(out[index].lstrip())
        for j in range(index - 1, -1, -1):
            found = _DEF.match(out[j])
            if found and len(found["indent"]) < depth:
                marks.append((j, f'{found["indent"]}@exercise({exercise_id!r})\n'))
                break
    for j, decorator in sorted(marks, reverse=True):
        out.insert(j, decorator)
    if marks:
        future = [i for i, line in enumerate(out) if line.startswith("from __future__ import")]
        first_import = next((i for i, line in enumerate(out) if line.startswith(("import ", "from "))), 0)
        out.insert(future[-1] + 1 if future else first_import, REFERENCE_IMPORT)
    return out


def find_exercises(path: Path) -> list[Exercise]:
    path = Path(path)
    return _parse(path.read_text(encoding="utf-8"), path)[0]


def build_chapter(path: Path, keep: frozenset[str] = frozenset()) -> str:
    """The student version of one solution file, as text.

    `keep`: exercise ids left solved (a student who has done exactly these), used to check that each
    exercise's graded tests depend on that exercise alone.
    """
    path = Path(path)
    _, lines = _parse(path.read_text(encoding="utf-8"), path, frozenset(keep))
    notice = GENERATED_NOTICE.format(name=path.name, number=chapter_number(path))
    return notice + "".join(lines)


def build_chapters(solutions_dir: Path = SOLUTIONS_DIR, out_dir: Path = CHAPTERS_DIR) -> list[Path]:
    """Write chapters/NN_slug.py for every solution; returns the files written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for source in solution_files(solutions_dir):
        target = out_dir / source.name
        target.write_text(build_chapter(source), encoding="utf-8")
        written.append(target)
    return written
