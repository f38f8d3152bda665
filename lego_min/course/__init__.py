"""The course machinery: student chapters generated from solutions, loading chapters as modules, grading."""

from lego_min.course.build import Exercise, build_chapter, build_chapters, find_exercises, solution_files
from lego_min.course.loader import load_chapter

__all__ = ["Exercise", "build_chapter", "build_chapters", "find_exercises", "load_chapter", "solution_files"]
