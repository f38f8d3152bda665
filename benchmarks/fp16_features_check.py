"""Does training on float16 features (what scripts/paper_length_on_device.py carries to a GPU) train the same policy?

Trains the same policy twice, from the same seed and batch order, once on a feature cache and once on its float16
copy (`paper_length_on_device.py pack`). It compares the two loss curves step by step and the validation loss at
the end. It does not time anything.

    python benchmarks/fp16_features_check.py \\
        --features data/runs/course/demos/features/detpool-350603c9a554dc97 \\
        --packed .device-carry/train --val-features .device-carry/val --steps 600 \\
        --out results/ladder/fp16-features-check.json
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
from pathlib import Path

import numpy as np


def losses(folder: Path) -> tuple[list[float], float]:
    rows = list(csv.DictReader((folder / "log.csv").open()))
    return [float(r["loss"]) for r in rows], float(next(r["val_loss"] for r in reversed(rows) if r["val_loss"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--features", type=Path, required=True, help="the float32 cache")
    parser.add_argument("--packed", type=Path, required=True, help="its float16 copy")
    parser.add_argument("--val-features", type=Path, required=True, help="validation demos' cache (float16 copy)")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--preset", default="mini")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    from lego_min.policy import TrainConfig, train

    curves = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, cache in (("float32", args.features), ("float16", args.packed)):
            out = Path(tmp) / name
            train(TrainConfig(features=cache, val_features=args.val_features, out=out, preset=args.preset,
                              steps=args.steps, batch_size=args.batch_size, eval_every=args.steps, num_threads=2,
                              progress=False))
            curves[name] = losses(out)
    a, b = np.array(curves["float32"][0]), np.array(curves["float16"][0])
    relative = np.abs(a - b) / np.abs(a)
    result = {
        "what": "the same training on a feature cache and on its float16 copy (issue 20 §4's device run carries the latter)",
        "command": f"python benchmarks/fp16_features_check.py --features {args.features} --packed {args.packed} "
                   f"--val-features {args.val_features} --steps {args.steps} --out {args.out}",
        "preset": args.preset, "steps": args.steps, "batch_size": args.batch_size,
        "final_loss": {"float32": float(a[-1]), "float16": float(b[-1])},
        "val_loss": {"float32": curves["float32"][1], "float16": curves["float16"][1]},
        "loss_relative_difference": {"median": float(np.median(relative)), "max": float(relative.max()),
                                     "last_100_mean": float(relative[-100:].mean())},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
