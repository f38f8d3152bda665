"""`lego-min toys`: sample a toy set and write its STL files, meshes, gallery and meshcat page."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro

from lego_min.errors import UserError
from lego_min.paths import data_dir


@dataclass
class ToysConfig:
    """Sample Cézanne toys and export them (chapter 1)."""

    out: Path | None = None
    """output folder (default: $LEGO_DATA/toys)"""
    set: str = "paper"
    """'paper' for the paper's 250 toys, or a number N for N toys in the paper's proportions"""
    seed: int = 0
    """set seed: the same seed gives the same toys on any machine"""
    exclude_kind: Literal["cuboid", "sphere", "cylinder", "ring"] | None = None
    """leave one primitive type out (ablation)"""
    n_primitives: tuple[int, ...] | None = None
    """keep only toys with these numbers of primitives, e.g. --n-primitives 1 2"""
    color: Literal["red", "green", "blue", "yellow"] | None = None
    """one colour for every toy (ablation)"""
    gallery_per_row: int = 8
    """toys per row of gallery.png (one row per number of primitives)"""
    scene_max: int = 25
    """toys on the meshcat page scene.html"""
    bed_mm: float = 256.0
    """printer build volume (a cube, mm): bigger toys are scaled down to fit"""
    min_wall_mm: float = 1.2
    """ring walls thinner than this after scaling are listed in print_report.json"""
    stl: bool = True
    """write the print-ready STL files and print_report.json"""


def run(argv: list[str], prog: str) -> int:
    config = tyro.cli(ToysConfig, args=argv, prog=prog)
    from lego_min.toys.assets import make_toy_assets
    from lego_min.toys.sets import count_groups, toy_set

    if config.set == "paper":
        n = None
    elif config.set.isdigit() and int(config.set) > 0:
        n = int(config.set)
    else:
        raise UserError(f"--set must be 'paper' or a positive number of toys, got {config.set!r}")
    out = config.out if config.out is not None else data_dir() / "toys"
    started = time.perf_counter()
    toys = toy_set(
        n=n, exclude_kind=config.exclude_kind, n_primitives=config.n_primitives, color=config.color, seed=config.seed
    )
    if not toys:
        raise UserError("the filters leave no toys; relax --exclude-kind / --n-primitives")
    paths = make_toy_assets(
        out, toys, gallery_max=config.gallery_per_row, scene_max=config.scene_max,
        bed_mm=config.bed_mm, min_wall_mm=config.min_wall_mm, stl=config.stl,
    )
    groups = ", ".join(f"{k}: {v}" for k, v in count_groups(toys).items() if v)
    print(f"{len(toys)} toys ({groups}) in {time.perf_counter() - started:.1f} s")
    for name, path in paths.items():
        print(f"  {name:<13} {path}")
    if "print_report" in paths:
        summary = json.loads(Path(paths["print_report"]).read_text())["summary"]
        print(
            f"  printing: {summary['n_scaled']} toys scaled to fit a {summary['bed_mm']:g} mm bed "
            f"(smallest scale {summary['min_scale']:.2f}), {summary['n_thin_walls']} with ring walls "
            f"< {summary['min_wall_mm']:g} mm, {summary['total_printed_mass_g'] / 1000:.1f} kg of PLA at 10% infill "
            f"({summary['total_mass_g'] / 1000:.0f} kg if solid)"
        )
    return 0
