"""Chapter 1 end to end: run solutions/01_toys.py as a script in quick mode and check what it writes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from _chapter_run import run_chapter_script
from lego_min.toys import load_toys, toy_mesh


@pytest.mark.slow
def test_chapter01_script_writes_printable_stls_and_a_gallery(tmp_path):
    run_chapter_script("01_toys.py", tmp_path, timeout=120)
    out = tmp_path / "ch01" / "toys"
    toys = load_toys(out / "toys.json")
    assert len(toys) == 30
    report = {r["toy_id"]: r for r in json.loads((out / "print_report.json").read_text())["toys"]}
    for toy in toys[::3]:
        stl = trimesh.load(out / "stl" / f"{toy.toy_id}.stl")
        assert stl.is_watertight, toy.toy_id
        assert stl.bounds[0, 2] == pytest.approx(0.0, abs=1e-3) and np.max(stl.extents) <= 256.0 + 1e-3
        # Right size: the STL holds the toy's volume in mm^3, times the reported scale cubed.
        scale = report[toy.toy_id]["scale"]
        expected = toy_mesh(toy).volume * 1e9 * scale**3
        assert stl.volume == pytest.approx(expected, rel=2e-3), toy.toy_id
        obj = trimesh.load(out / "meshes" / f"{toy.toy_id}.obj", force="mesh")
        assert obj.volume == pytest.approx(toy_mesh(toy).volume, rel=1e-3)  # metres, for the simulator
    import matplotlib.image

    gallery = matplotlib.image.imread(out / "gallery.png")
    assert gallery.shape[0] > 300 and gallery.shape[1] > 500 and gallery[..., :3].std() > 0.05
    for name in ("ring_sampling.png", "rotations.png", "my_toys.png", "histogram.png"):
        assert (tmp_path / "ch01" / name).stat().st_size > 10_000, name
    assert "MeshCat.Viewer" in (out / "scene.html").read_text()
