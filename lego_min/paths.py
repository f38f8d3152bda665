"""Where lego-min reads its inputs and writes its outputs.

Every location can be moved with an environment variable, so a course cluster or a CI job can point the
kit elsewhere without touching code:

    LEGO_DATA   generated outputs (toys, demos, checkpoints, reports); default: <repo>/data
    LEGO_YCB    the ycb16 evaluation objects; default: <repo>/../shared/assets/ycb16
    LEGO_VAL_OBJECTS  the validation objects (neither toys nor ycb16; scripts/prepare_val_objects.py writes
                them); default: <LEGO_DATA>/val-objects
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent


# The trained course policy the repository ships (`lego-min package`; `lego-min quickstart` shows it grasping): the
# course profile's DetPool policy, rule demos and hand poses anchored on the cameras' masks (issue 39)
SHIPPED_POLICY = REPO_ROOT / "checkpoints" / "course-detpool"
# The paper's policy as the course shipped it before issue 39 (best demos, absolute joint targets): the policy a
# real robot's deploy path runs today, and the one chapter 6's committed robustness cells measured
PAPER_POLICY = REPO_ROOT / "checkpoints" / "course-detpool-paper"


def data_dir() -> Path:
    """Root folder for generated outputs (created on first use)."""
    path = Path(os.environ.get("LEGO_DATA", REPO_ROOT / "data")).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    return path


def ycb_dir() -> Path:
    """Folder holding the ycb16 objects and their manifest.json (not created: it is read-only data)."""
    return Path(os.environ.get("LEGO_YCB", REPO_ROOT.parent / "shared" / "assets" / "ycb16")).expanduser()


def val_objects_dir() -> Path:
    """Folder holding the validation objects and their manifest.json (ycb16's format); not created here."""
    if "LEGO_VAL_OBJECTS" in os.environ:
        return Path(os.environ["LEGO_VAL_OBJECTS"]).expanduser()
    return data_dir() / "val-objects"


def quick_mode() -> bool:
    """True when LEGO_QUICK is set to a true value: chapters and pipelines then run at their small sizes."""
    return os.environ.get("LEGO_QUICK", "").strip().lower() in {"1", "true", "yes", "on"}
