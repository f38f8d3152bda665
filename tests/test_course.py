"""The course machinery: generated chapters, exercise ids, and graded tests with teeth both ways."""

from __future__ import annotations

import textwrap

import pytest

from lego_min.course.build import ChapterFormatError, build_chapter, find_exercises, solution_files
from lego_min.course.grading import run_graded_tests
from lego_min.course.loader import load_chapter
from lego_min.course.notebook import percent_to_notebook
from lego_min.paths import REPO_ROOT

SOLUTION = textwrap.dedent(
    '''\
    # %% [markdown]
    # # A chapter

    # %%
    def area(r):
        """Area of a disc."""
        ### BEGIN SOLUTION Exercise 9.1: compute the area of a disc of radius r
        ## Hint: pi r squared.
        import math
        return math.pi * r * r
        ### END SOLUTION


    if __name__ == "__main__":
        print(area(2.0))
    '''
)


def write(tmp_path, text, name="09_demo.py"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_build_replaces_region_keeps_hints_and_indentation(tmp_path):
    student = build_chapter(write(tmp_path, SOLUTION))
    assert "GENERATED FILE" in student.splitlines()[0]
    assert "math.pi" not in student
    assert "    ## Hint: pi r squared.\n" in student
    assert "    raise NotImplementedError('Exercise 9.1: compute the area of a disc of radius r')\n" in student
    assert 'print(area(2.0))' in student
    compile(student, "student.py", "exec")


def test_find_exercises_reads_ids_and_tasks(tmp_path):
    [exercise] = find_exercises(write(tmp_path, SOLUTION))
    assert (exercise.id, exercise.marker, exercise.chapter) == ("9.1", "ex9_1", 9)
    assert exercise.task == "compute the area of a disc of radius r"


@pytest.mark.parametrize(
    "broken, complaint",
    [
        (SOLUTION.replace("    ### END SOLUTION\n", ""), "never closed"),
        (SOLUTION.replace("Exercise 9.1: compute", "Exercise 3.1: compute"), "in chapter 9"),
        (SOLUTION.replace(" Exercise 9.1: compute the area of a disc of radius r", ""), "BEGIN SOLUTION Exercise 9.M"),
        (SOLUTION.replace("### BEGIN SOLUTION Exercise 9.1: compute the area of a disc of radius r\n", ""), "without a BEGIN"),
    ],
)
def test_malformed_markers_are_named(tmp_path, broken, complaint):
    with pytest.raises(ChapterFormatError, match=complaint):
        build_chapter(write(tmp_path, broken))


def test_notebook_has_markdown_and_code_cells():
    notebook = percent_to_notebook(SOLUTION)
    kinds = [cell.cell_type for cell in notebook.cells]
    assert kinds == ["markdown", "code"]
    assert notebook.cells[0].source == "# A chapter"


def test_chapters_are_in_sync_with_solutions():
    stale = []
    for source in solution_files():
        chapter = REPO_ROOT / "chapters" / source.name
        if not chapter.exists() or chapter.read_text() != build_chapter(source):
            stale.append(source.name)
    assert not stale, f"chapters/ out of date for {stale}: run `lego-min course build` and commit"
    orphans = {p.name for p in (REPO_ROOT / "chapters").glob("[0-9][0-9]_*.py")} - {s.name for s in solution_files()}
    assert not orphans, f"chapters without a solution: {sorted(orphans)}"


def test_student_chapters_import_without_running_their_main_cells(capsys):
    import inspect

    for source in solution_files():
        module = load_chapter(int(source.name[:2]), "chapters")
        own = [f for f in vars(module).values() if inspect.isfunction(f) and f.__module__ == module.__name__]
        assert own, f"{source.name}: no functions of its own (the exercises) after import"
        assert module.__name__ != "__main__"
    assert capsys.readouterr().out == ""  # a main cell prints its results: none ran


@pytest.fixture(scope="module")
def graded_on_solutions():
    return run_graded_tests(None, "solutions")


@pytest.fixture(scope="module")
def graded_on_chapters():
    return run_graded_tests(None, "chapters")


def test_every_exercise_has_graded_tests_and_each_chapter_4_to_9_exercises(graded_on_solutions):
    graded = {r.exercise for r in graded_on_solutions.results}
    for source in solution_files():
        ids = {e.id for e in find_exercises(source)}
        assert 4 <= len(ids) <= 9, f"{source.name} has {len(ids)} exercises; a chapter has 4 to 9"
        missing = sorted(ids - graded)
        assert not missing, f"{source.name}: exercises without a graded test: {missing}"
    unknown = graded - {e.id for s in solution_files() for e in find_exercises(s)}
    assert not unknown, f"graded tests for exercises that do not exist: {sorted(unknown)}"


def test_graded_tests_give_full_marks_on_solutions(graded_on_solutions):
    report = graded_on_solutions
    assert report.results, "no graded tests ran"
    failed = [f"{r.nodeid}: {r.outcome} {r.message}" for r in report.results if not r.passed]
    assert not failed, "graded tests that do not pass on solutions/:\n" + "\n".join(failed)
    assert report.earned == report.possible > 0


def test_graded_tests_all_fail_on_untouched_chapters(graded_on_chapters, graded_on_solutions):
    report = graded_on_chapters
    assert {r.nodeid for r in report.results} == {r.nodeid for r in graded_on_solutions.results}
    toothless = [r.nodeid for r in report.results if r.outcome != "failed"]
    assert not toothless, f"graded tests that do not fail on the untouched chapters: {toothless}"
    assert report.earned == 0


ALL_EXERCISES = [(source, e) for source in solution_files() for e in find_exercises(source)]


@pytest.mark.slow
@pytest.mark.parametrize("source, exercise", ALL_EXERCISES, ids=[f"ex{e.id}" for _, e in ALL_EXERCISES])
def test_each_exercise_is_graded_on_its_own(tmp_path, source, exercise):
    """A student who has solved exactly this exercise gets its full points: no graded test leans on another
    exercise's answer (it would punish twice, and hide which exercise is wrong)."""
    (tmp_path / "chapters").mkdir()
    (tmp_path / "chapters" / source.name).write_text(build_chapter(source, keep={exercise.id}))
    report = run_graded_tests(
        exercise.chapter, "chapters", extra_args=("-m", exercise.marker, f"--chapter-root={tmp_path}")
    )
    assert report.results, f"no graded test ran for Exercise {exercise.id}"
    failed = [f"{r.nodeid}: {r.outcome} {r.message}" for r in report.results if not r.passed]
    assert not failed, f"Exercise {exercise.id} solved alone still fails:\n" + "\n".join(failed)


def test_course_start_gives_the_student_a_folder_of_their_own(tmp_path):
    """Issue 11: a student edits their own copy in work/, never a generated file, and grading reads it."""
    from lego_min.course.build import CHAPTERS_DIR, GENERATED_NOTICE, start_work
    from lego_min.course.loader import load_chapter

    copied, kept = start_work(CHAPTERS_DIR, tmp_path / "work")
    chapters = [p.stem for p in sorted(CHAPTERS_DIR.glob("[0-9][0-9]_*.py"))]
    assert [p.name for p in copied] == [c + ".py" for c in chapters] + [c + ".ipynb" for c in chapters] and not kept
    first = copied[0].read_text()
    assert first.startswith("# Your copy of chapter 1: write your answers") and "lego-min grade 1" in first.splitlines()[2]
    assert "GENERATED FILE" not in first and "do not edit" not in first
    assert first.split("\n", 3)[3] == (CHAPTERS_DIR / copied[0].name).read_text()[len(GENERATED_NOTICE.format(name=copied[0].name, number=1)):]
    copied[0].write_text(first + "\nMY_ANSWER = 42\n")  # the student works
    again, kept = start_work(CHAPTERS_DIR, tmp_path / "work")
    assert not again and copied[0] in kept and "MY_ANSWER = 42" in copied[0].read_text()  # never overwritten
    assert load_chapter(1, "work", tmp_path).MY_ANSWER == 42  # and it is what grading loads


def test_answers_written_in_the_notebook_are_graded(tmp_path):
    """Issue 11: work/ pairs each script with a notebook; the one saved last is the one graded."""
    import os

    import nbformat

    from lego_min.course.build import CHAPTERS_DIR, start_work
    from lego_min.course.loader import load_chapter
    from lego_min.course.notebook import PAIRING, sync_notebook

    start_work(CHAPTERS_DIR, tmp_path / "work")
    script = sorted((tmp_path / "work").glob("01_*.py"))[0]
    notebook_path = script.with_suffix(".ipynb")
    notebook = nbformat.read(notebook_path, as_version=4)
    assert notebook.metadata["jupytext"] == PAIRING
    assert sync_notebook(script) is None  # written together: nothing to do
    notebook.cells.append(nbformat.v4.new_code_cell("MY_NOTEBOOK_ANSWER = 7"))  # the student works in Jupyter
    nbformat.write(notebook, notebook_path)
    os.utime(notebook_path, (script.stat().st_mtime + 5,) * 2)
    before = script.read_text()
    backup = sync_notebook(script)
    assert backup.read_text() == before  # the script as it was is kept
    chapter = load_chapter(1, "work", tmp_path)
    assert chapter.MY_NOTEBOOK_ANSWER == 7 and callable(chapter.sample_point_in_ring)
    assert sync_notebook(script) is None  # now the script is the newer one


def test_grading_a_file_that_does_not_parse_shows_the_syntax_error(tmp_path):
    """It used to score 0/24 with eight failures that each named only a file and a line."""
    from lego_min.course.build import CHAPTERS_DIR, start_work
    from lego_min.course.grading import check_syntax
    from lego_min.errors import UserError

    start_work(CHAPTERS_DIR, tmp_path / "work")
    check_syntax(1, "work", tmp_path)  # the untouched copy parses
    script = sorted((tmp_path / "work").glob("01_*.py"))[0]
    script.write_text(script.read_text() + "\ndef my_answer(:\n    return 1\n")
    with pytest.raises(UserError, match="SyntaxError") as error:
        check_syntax(1, "work", tmp_path)
    assert f"{script}, line" in str(error.value) and "def my_answer(:" in str(error.value)


def test_notebook_and_script_round_trip():
    from lego_min.course.notebook import notebook_to_percent, percent_to_notebook

    for path in sorted((REPO_ROOT / "chapters").glob("[0-9][0-9]_*.py")):
        notebook = percent_to_notebook(path.read_text())
        again = percent_to_notebook(notebook_to_percent(notebook))
        assert [(c.cell_type, c.source) for c in again.cells] == [(c.cell_type, c.source) for c in notebook.cells], path.name


def test_course_notebook_keeps_existing_notebooks(tmp_path):
    from lego_min.course.notebook import write_notebooks

    written, kept = write_notebooks(REPO_ROOT / "chapters", tmp_path)
    assert written and not kept
    written[0].write_text("{my answers}")
    again, kept = write_notebooks(REPO_ROOT / "chapters", tmp_path)
    assert written[0] in kept and written[0].read_text() == "{my answers}"
    write_notebooks(REPO_ROOT / "chapters", tmp_path, overwrite=True)
    assert written[0].read_text() != "{my answers}"


def test_score_table_shows_the_whole_first_failure_and_how_to_see_more():
    from lego_min.course.grading import GradeReport, TestResult

    long = "assert [0, 0, 0, 1] == [0, 0, 1, 2]  (history of step 1 with C = 4: the expected value is at the end)"
    report = GradeReport(chapter=4, source="work", results=[
        TestResult("tests/graded/test_ch04_policy.py::test_windows_pad_the_start", "4.1", 2, "failed", long),
        TestResult("tests/graded/test_ch04_policy.py::test_normalisation_statistics", "4.2", 2, "passed"),
    ])
    table = report.table()
    assert long in table and "test_windows_pad_the_start" in table
    assert table.splitlines()[-1] == "details of one exercise: .venv/bin/python -m pytest -m ex4_1 --chapter-source work"
    assert "2/4" in table


def test_reference_mode_fills_in_unsolved_exercises_only_when_asked(monkeypatch):
    """Issue 11: LEGO_REFERENCE=1 lets a stuck student run the rest of a chapter on the reference answers."""
    import numpy as np

    from lego_min.course.loader import load_chapter

    student = load_chapter(1, "chapters")
    with pytest.raises(NotImplementedError, match="Exercise 1.3"):
        student.sample_point_in_ring(0.06, 0.018, 0.04, np.random.default_rng(0))
    monkeypatch.setenv("LEGO_REFERENCE", "1")
    helped = load_chapter(1, "chapters")
    point = helped.sample_point_in_ring(0.06, 0.018, 0.04, np.random.default_rng(0))
    reference = load_chapter(1, "solutions").sample_point_in_ring(0.06, 0.018, 0.04, np.random.default_rng(0))
    np.testing.assert_array_equal(point, reference)
    for number in (2, 3, 4, 5, 7):  # every chapter's student file loads in reference mode
        assert load_chapter(number, "chapters") is not None


@pytest.mark.slow
def test_a_stuck_student_runs_chapter_1_with_lego_reference(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "LEGO_QUICK": "1", "LEGO_DATA": str(tmp_path), "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    stuck = subprocess.run([sys.executable, str(REPO_ROOT / "chapters" / "01_toys.py")], env=env, cwd=tmp_path,
                           capture_output=True, text=True, timeout=300)
    assert stuck.returncode != 0 and "NotImplementedError: Exercise 1." in stuck.stderr
    helped = subprocess.run([sys.executable, str(REPO_ROOT / "chapters" / "01_toys.py")], env={**env, "LEGO_REFERENCE": "1"},
                            cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert helped.returncode == 0, helped.stderr[-2000:]
    assert "LEGO_REFERENCE: exercise 1.3 is not solved yet" in helped.stderr
    assert (tmp_path / "ch01" / "toys" / "gallery.png").exists()


@pytest.mark.parametrize("solution", sorted(p.name for p in (REPO_ROOT / "solutions").glob("[0-9][0-9]_*.py")))
def test_every_chapter_follows_the_template(solution):
    """Issue 11: one template: objectives, prerequisites, the exercises, 2-4 written questions with answers in the
    solutions (never in the student's chapter), and where to go further."""
    from lego_min.course.build import ANSWER_PLACEHOLDER, build_chapter

    text = (REPO_ROOT / "solutions" / solution).read_text()
    for part in ("**Objectives.**", "**Prerequisites.**", "## Questions", "**Going further.**"):
        assert part in text, f"{solution} has no {part}"
    questions = text.split("## Questions", 1)[1]
    n = questions.count("# ### BEGIN ANSWER")
    assert 2 <= n <= 4 and n == questions.count("**Q")
    student = build_chapter(REPO_ROOT / "solutions" / solution)
    assert "BEGIN ANSWER" not in student and student.count(ANSWER_PLACEHOLDER) == n
    assert "## Code hint:" not in student and "## Hint:" in student


def test_every_exercise_is_worth_three_points():
    """Issue 11: one point scale, so chapter totals compare: each exercise's graded tests add up to 3 points."""
    import collections
    import re

    for path in sorted((REPO_ROOT / "tests" / "graded").glob("test_ch*.py")):
        points = collections.Counter()
        for exercise, value in re.findall(r"@pytest.mark.(ex\d+_\d+)\s*\n@pytest.mark.points\((\d+)\)", path.read_text()):
            points[exercise] += int(value)
        assert points and set(points.values()) == {3}, f"{path.name}: {dict(points)}"
