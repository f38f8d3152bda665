"""Import a chapter file (student or solution) as a module, without running its main cells."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

from lego_min.errors import UserError
from lego_min.paths import REPO_ROOT

SOURCES = ("chapters", "solutions", "work")  # work/: the student's own copies (`lego-min course start`)


def chapter_path(number: int, source: str = "chapters", root: Path = REPO_ROOT) -> Path:
    if source not in SOURCES:
        raise UserError(f"chapter source must be one of {SOURCES}, got {source!r}")
    matches = sorted((Path(root) / source).glob(f"{number:02d}_*.py"))
    if not matches:
        raise FileNotFoundError(f"no chapter {number} in {Path(root) / source}/ (expected {number:02d}_<slug>.py)")
    return matches[0]


def load_chapter(number: int, source: str = "chapters", root: Path = REPO_ROOT) -> ModuleType:
    """Load chapter `number` from chapters/, solutions/ or work/ as a fresh module.

    The module's __name__ is not "__main__", so cells guarded by `if __name__ == "__main__":` do not run.
    """
    path = chapter_path(number, source, root)
    name = f"lego_chapter_{source}_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look modules up here
    # No __pycache__ beside the chapters: chapters/ holds exactly what `lego-min course build` writes.
    dont_write, sys.dont_write_bytecode = sys.dont_write_bytecode, True
    try:
        spec.loader.exec_module(module)
    except Exception:
        sys.modules.pop(name, None)
        raise
    finally:
        sys.dont_write_bytecode = dont_write
    return module
