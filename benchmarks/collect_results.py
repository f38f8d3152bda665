"""Copy a pipeline run's small result files into the repository's results/ folder (to be committed).

    python benchmarks/collect_results.py --run data/runs/course-best --out results/course

Copies report.md (with its figures), profile.json, the step records (what each step made and how long it
took) and every eval_info.json / eval_table.md (ycb16 under eval/, validation toys under eval-val/). Videos,
checkpoints and caches are left where they are.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

SMALL_FILES = ("eval_info.json", "eval_table.md")


def collect(run: Path, out: Path) -> list[Path]:
    copied = []

    def copy(source: Path, target: Path) -> None:
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)
        copied.append(target)

    for name in ("report.md", "profile.json"):
        if (run / name).exists():
            copy(run / name, out / name)
    for figure in (run / "figures").glob("*.png"):
        copy(figure, out / "figures" / figure.name)
    for record in (run / "steps").glob("*.json"):
        copy(record, out / "steps" / record.name)
    for folder in ("eval", "eval-val"):
        for pooling_dir in sorted((run / folder).glob("*")):
            for name in SMALL_FILES:
                if (pooling_dir / name).exists():
                    copy(pooling_dir / name, out / folder / pooling_dir.name / name)
    return copied


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if not (args.run / "steps").is_dir():
        raise SystemExit(f"{args.run} is not a pipeline run folder (no steps/): pass the folder `lego-min pipeline` wrote")
    for path in collect(args.run, args.out):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
