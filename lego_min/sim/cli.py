"""`lego-min collect` and `lego-min render` (chapter 2)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import tyro

from lego_min.sim.cameras import POLICY_CAMERAS


@dataclass
class RenderArgs:
    """Render observations_<size>.h5 for a collected dataset by replaying its env states."""

    dataset: Path  # a folder written by `lego-min collect`
    image_size: int = 128
    cameras: tuple[str, ...] = POLICY_CAMERAS  # add "wrist" for the hand camera
    workers: int = 1
    replace: bool = False  # render every episode again, replacing observations_<size>.h5 (ours: render wrote it)


def run_collect(argv: list[str], prog: str) -> int:
    """lego-min collect --toys paper|N|toys.json --demos-per-toy 4 --workers 2 --shard 0/1 --out DIR [--render]."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from lego_min.sim.collect import CollectConfig, collect_demos

    config = tyro.cli(CollectConfig, args=argv, prog=prog)
    out = collect_demos(config)
    if not config.progress:  # with progress on, collect_demos printed the table already
        from lego_min.sim.collect import format_stats
        from lego_min.sim.recording import read_json

        print(format_stats(read_json(out / "stats.json")))
    print(f"dataset: {out}")
    return 0


def run_render(argv: list[str], prog: str) -> int:
    """lego-min render DATASET --image-size 128 [--cameras left right wrist] [--workers 2]."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from lego_min.sim.replay import render_observations

    args = tyro.cli(RenderArgs, args=argv, prog=prog)
    path = render_observations(args.dataset, image_size=args.image_size, cameras=args.cameras, workers=args.workers,
                               replace=args.replace)
    print(f"observations: {path}")
    return 0
