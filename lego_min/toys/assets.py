"""Everything later chapters and the printer need for a toy set, written into one folder."""

from __future__ import annotations

import json
import time
from pathlib import Path

from lego_min.errors import UserError
from lego_min.toys.meshes import BED_SIZE_MM, MIN_WALL_MM, export_sim_mesh, export_stl, toy_mass_properties, toy_mesh
from lego_min.toys.pictures import gallery, scene_html
from lego_min.toys.sets import count_groups, save_toys
from lego_min.toys.toy import Toy


def make_toy_assets(
    out_dir,
    toys: list[Toy],
    gallery_max: int = 8,
    scene_max: int = 25,
    bed_mm: float = BED_SIZE_MM,
    min_wall_mm: float = MIN_WALL_MM,
    stl: bool = True,
    pictures: bool = True,
) -> dict[str, Path]:
    """Write toys.json, stl/<id>.stl (print-ready, mm), meshes/<id>.obj (simulator, m), properties.json
    (mass, inertia, bounds in the toy frame), print_report.json, gallery.png and scene.html.

    gallery_max: toys per row of the gallery (one row per number of primitives); scene_max: toys on the
    meshcat page. Returns the paths by name.
    """
    if not toys:
        raise UserError("make_toy_assets needs at least one toy")
    if gallery_max < 1 or scene_max < 1:
        raise UserError(f"gallery_max and scene_max must be at least 1, got {gallery_max} and {scene_max}")
    if not bed_mm > 0 or not min_wall_mm >= 0:
        raise UserError(f"bed_mm must be > 0 and min_wall_mm >= 0 (millimetres), got {bed_mm} and {min_wall_mm}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"toys": save_toys(toys, out / "toys.json"), "meshes": out / "meshes"}
    started = time.perf_counter()
    reports, properties = [], {}
    for toy in toys:
        mesh = toy_mesh(toy)  # the union, computed once and shared by the three writers
        export_sim_mesh(toy, paths["meshes"] / f"{toy.toy_id}.obj", mesh=mesh)
        properties[toy.toy_id] = vars(toy_mass_properties(toy, mesh=mesh))
        if stl:
            reports.append(export_stl(toy, out / "stl" / f"{toy.toy_id}.stl", bed_mm, min_wall_mm, mesh=mesh).to_dict())
    paths["properties"] = out / "properties.json"
    paths["properties"].write_text(json.dumps(properties, indent=1))
    if stl:
        paths["stl"] = out / "stl"
        paths["print_report"] = out / "print_report.json"
        summary = {
            "n_toys": len(toys),
            "groups": {str(k): v for k, v in count_groups(toys).items()},
            "bed_mm": bed_mm,
            "min_wall_mm": min_wall_mm,
            "n_scaled": sum(r["scale"] < 1.0 for r in reports),
            "min_scale": min(r["scale"] for r in reports),
            "n_thin_walls": sum(bool(r["thin_walls"]) for r in reports),
            "n_not_watertight": sum(not r["watertight"] for r in reports),
            "total_mass_g": round(sum(r["mass_g"] for r in reports), 1),
            "total_printed_mass_g": round(sum(r["printed_mass_g"] for r in reports), 1),
            "seconds": round(time.perf_counter() - started, 2),
        }
        paths["print_report"].write_text(json.dumps({"summary": summary, "toys": reports}, indent=1))
    if pictures:
        paths["gallery"] = gallery(toys, out / "gallery.png", per_group=gallery_max)
        paths["scene"] = scene_html(toys, out / "scene.html", max_toys=scene_max)
    return paths
