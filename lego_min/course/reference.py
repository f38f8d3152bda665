"""`LEGO_REFERENCE=1`: run a chapter whose exercises are not all solved, on the reference answers.

A student stuck at exercise 1.3 still wants to see the rest of chapter 1 work. `lego-min course build` puts
`@exercise("1.3")` above the function that holds each exercise in the student chapters. Normally the
decorator gives the function back untouched. With LEGO_REFERENCE=1 in the environment, a call whose body
still raises the exercise's NotImplementedError runs the same function of solutions/ instead (and says so
once on stderr); a solved exercise runs the student's own code.

Grading never uses this: `lego-min grade` and the graded tests clear LEGO_REFERENCE.
"""

from __future__ import annotations

import functools
import inspect
import os
import sys

ENV = "LEGO_REFERENCE"
_announced: set[str] = set()


def reference_mode() -> bool:
    return os.environ.get(ENV, "") not in ("", "0")


def exercise(exercise_id: str):
    """Mark the function that holds exercise `exercise_id` ("1.3"); see the module docstring."""

    def decorate(function):
        if not reference_mode():
            return function

        @functools.wraps(function)
        def with_reference(*args, **kwargs):
            try:
                return function(*args, **kwargs)
            except NotImplementedError as error:
                if not str(error).startswith(f"Exercise {exercise_id}:"):
                    raise
                if exercise_id not in _announced:
                    _announced.add(exercise_id)
                    print(f"{ENV}: exercise {exercise_id} is not solved yet; {function.__qualname__} runs the "
                          "reference answer (solutions/)", file=sys.stderr)
                return reference_function(exercise_id, function.__qualname__)(*args, **kwargs)

        return with_reference

    return decorate


@functools.lru_cache(maxsize=None)
def _solutions(chapter: int):
    from lego_min.course.loader import load_chapter

    return load_chapter(chapter, "solutions")


def reference_function(exercise_id: str, qualname: str):
    """The function `qualname` ("sample_toy", "Toy.validate") of the chapter's solution file."""
    if "<locals>" in qualname:
        raise NotImplementedError(f"Exercise {exercise_id}: {qualname} is defined inside another function, so "
                                  f"{ENV} cannot replace it; solve it to run the rest of the chapter")
    target = _solutions(int(exercise_id.split(".")[0]))
    parts = qualname.split(".")
    for part in parts[:-1]:
        target = getattr(target, part)
    found = inspect.getattr_static(target, parts[-1])
    if isinstance(found, (staticmethod, classmethod)):
        return getattr(target, parts[-1])
    return getattr(found, "__wrapped__", found)
