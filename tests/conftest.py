"""Shared test set-up: chapter loading for graded tests, exercise markers, and grade recording."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from lego_min.course.build import find_exercises, solution_files
from lego_min.course.loader import SOURCES, load_chapter as _load_chapter
from lego_min.paths import REPO_ROOT
from lego_min.rendering import configure_vulkan

configure_vulkan()
# Tests grade the code as written: an unsolved exercise must fail, never borrow the reference answer.
os.environ.pop("LEGO_REFERENCE", None)


def pytest_addoption(parser):
    parser.addoption(
        "--chapter-source",
        choices=SOURCES,
        default=os.environ.get("LEGO_CHAPTER_SOURCE", "chapters"),
        help="load chapters for graded tests from chapters/ (students, default) or solutions/ (reference)",
    )
    parser.addoption("--grade-json", default=None, help="write every graded test's outcome to this JSON file")
    parser.addoption("--chapter-root", default=str(REPO_ROOT),
                     help="folder holding chapters/ and solutions/ (default: this repository)")


def pytest_configure(config):
    # One id per exercise everywhere: the markers exN_M are exactly the exercises found in solutions/.
    config.addinivalue_line("markers", "graded: a graded exercise test (added automatically)")
    for path in solution_files():
        for exercise in find_exercises(path):
            config.addinivalue_line("markers", f"{exercise.marker}: Exercise {exercise.id}: {exercise.task}")
    config._lego_grades = []


def _exercise_markers(item) -> list[str]:
    return [m.name for m in item.iter_markers() if m.name.startswith("ex") and m.name[2:].replace("_", "").isdigit()]


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    for item in items:
        exercises = _exercise_markers(item)
        if not exercises:
            continue
        points = list(item.iter_markers("points"))
        if len(exercises) != 1 or len(points) != 1:
            raise pytest.UsageError(
                f"{item.nodeid}: a graded test needs exactly one exN_M marker and one points(n) marker "
                f"(found {exercises or 'no exercise'} and {len(points)} points markers)"
            )
        item.add_marker(pytest.mark.graded)


def _first_line(report) -> str:
    if report.passed:
        return ""
    crash = getattr(report.longrepr, "reprcrash", None)
    text = crash.message if crash is not None else str(report.longrepr)
    return " ".join(text.strip().splitlines()[:1])[:300]


def pytest_runtest_logreport(report):
    item_info = _GRADED_ITEMS.get(report.nodeid)
    if item_info is None:
        return
    # A test counts once: the call phase, or the set-up phase when set-up failed or skipped.
    if report.when == "call" or (report.when == "setup" and not report.passed):
        outcome = "error" if report.when == "setup" and report.failed else report.outcome
        _RESULTS.append({**item_info, "outcome": outcome, "message": _first_line(report)})


_GRADED_ITEMS: dict[str, dict] = {}
_RESULTS: list[dict] = []


def pytest_itemcollected(item):
    exercises = _exercise_markers(item)
    points = list(item.iter_markers("points"))
    if exercises and points:
        _GRADED_ITEMS[item.nodeid] = {
            "nodeid": item.nodeid,
            "exercise": exercises[0][2:].replace("_", "."),
            "points": float(points[0].args[0]),
        }


def pytest_sessionfinish(session):
    path = session.config.getoption("--grade-json")
    if path:
        Path(path).write_text(json.dumps({"results": _RESULTS}, indent=2))


@pytest.fixture(scope="session")
def chapter_source(request) -> str:
    return request.config.getoption("--chapter-source")


@pytest.fixture(scope="session")
def load_chapter(chapter_source, request):
    """`load_chapter(n)` -> the chapter-n module from chapters/ or solutions/ (per --chapter-source)."""
    root = Path(request.config.getoption("--chapter-root"))
    cache = {}

    def load(number: int):
        if number not in cache:
            cache[number] = _load_chapter(number, chapter_source, root)
        return cache[number]

    return load
