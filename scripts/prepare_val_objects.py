"""Write the validation objects (everyday objects, neither toys nor ycb16) in ycb16's format.

    .venv/bin/python scripts/prepare_val_objects.py                  # into lego_min.paths.val_objects_dir()
    .venv/bin/python scripts/prepare_val_objects.py --wheel pybullet-3.2.7-....whl --out DIR

The meshes come from the pybullet wheel's data files (lego_min.sim.val_objects): an installed pybullet, a
folder (--source), a wheel (--wheel), or a wheel that pip downloads from the package index. Then evaluate on
them with `lego-min eval --objects val-objects` (and `val-toys`), never on ycb16 while tuning.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    from lego_min.errors import UserError
    from lego_min.paths import val_objects_dir
    from lego_min.sim.val_objects import EVERYDAY_OBJECTS, prepare_val_objects

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="default: lego_min.paths.val_objects_dir() (LEGO_VAL_OBJECTS)")
    parser.add_argument("--source", type=Path, default=None, help="a pybullet_data folder")
    parser.add_argument("--wheel", type=Path, default=None, help="a pybullet wheel (.whl)")
    parser.add_argument("--overwrite", action="store_true", help="replace a validation-object folder written before")
    args = parser.parse_args(argv)
    out = args.out or val_objects_dir()
    try:
        manifest = prepare_val_objects(out, args.source, args.wheel, args.overwrite)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"{len(EVERYDAY_OBJECTS)} validation objects in {manifest.parent} ({', '.join(o.object_id for o in EVERYDAY_OBJECTS)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
