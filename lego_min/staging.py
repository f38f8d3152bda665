"""Write a folder beside its final place and rename it there when complete, so a kill leaves no half output.

    with staged(out, "lego-min export lerobot") as staging:   # <out>.partial, marked as ours
        ... write into staging ...
        publish(staging, out)                                   # replaces out (already checked to be ours)

One writer per `out` for the whole block (a lock beside it): a second run is refused instead of removing the first's
staging folder or its published output. A `<out>.partial` left by a killed run of ours is removed and started
again; one that is not ours is never touched; an error inside the block removes the staging folder.
"""

from __future__ import annotations

import contextlib
import shutil
from pathlib import Path

from lego_min.errors import UserError
from lego_min.locks import FolderLock

MARKER = ".lego-min-in-progress"


@contextlib.contextmanager
def staged(out: Path, command: str):
    out = Path(out)
    with FolderLock(out.parent, command, file_name=f".{out.name}.lock"):
        staging = out.with_name(out.name + ".partial")
        if staging.exists():
            if not (staging / MARKER).exists():
                raise UserError(f"{staging} exists and was not written by `{command}`: move it away, or pass another --out")
            shutil.rmtree(staging)  # ours, and nobody holds the lock: a killed run's
        staging.mkdir(parents=True)
        (staging / MARKER).touch()
        try:
            yield staging
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)  # ours: nothing half-written stays beside the output
            raise


def publish(staging: Path, out: Path) -> Path:
    """Rename the finished staging folder to `out`, replacing what is there (the caller checked it is ours)."""
    (staging / MARKER).unlink()
    if out.exists():
        shutil.rmtree(out)
    staging.rename(out)
    return out
