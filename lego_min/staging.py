"""Write a folder beside its final place and rename it there when complete, so a kill leaves no half output.

    staging = start_staging(out, "lego-min export lerobot")   # <out>.partial, marked as ours
    ... write into staging ...
    publish(staging, out)                                      # replaces out (already checked to be ours)

A `<out>.partial` left by a killed run of ours is removed and started again; a folder of that name that is not
ours is never touched.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from lego_min.errors import UserError

MARKER = ".lego-min-in-progress"


def start_staging(out: Path, command: str) -> Path:
    staging = Path(out).with_name(Path(out).name + ".partial")
    if staging.exists():
        if not (staging / MARKER).exists():
            raise UserError(f"{staging} exists and was not written by `{command}`: move it away, or pass another --out")
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    (staging / MARKER).touch()
    return staging


def publish(staging: Path, out: Path) -> Path:
    """Rename the finished staging folder to `out`, replacing what is there (the caller checked it is ours)."""
    (staging / MARKER).unlink()
    if out.exists():
        shutil.rmtree(out)
    staging.rename(out)
    return out
