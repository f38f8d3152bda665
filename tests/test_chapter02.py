"""Chapter 2 end to end: the quick run of solutions/02_demos.py writes a dataset DemoDataset reads."""

from __future__ import annotations


import numpy as np
import pytest

from _chapter_run import run_chapter_script


@pytest.mark.sim
@pytest.mark.slow
def test_chapter02_quick_run_writes_a_readable_dataset(tmp_path):
    result = run_chapter_script("02_demos.py", tmp_path, timeout=300)
    assert "width 4.0 cm" in result.stdout and "width 6.0 cm" in result.stdout  # exercise 2.4 on a box
    out = tmp_path / "ch02"
    from lego_min.sim.dataset import DemoDataset

    ds = DemoDataset(out / "demos", image_size=64)
    assert len(ds) >= 3, result.stdout[-2000:]
    episode = ds.load_episode(ds.episode_ids[-1])
    T = ds.records[-1]["length"]
    assert episode["rgb"]["left"].shape == (T, 64, 64, 3) and episode["rgb"]["right"].dtype == np.uint8
    assert episode["mask"]["left"].any() and episode["action"].shape == (T, 8)
    for name in ("cameras.png", "grasp_candidates.png", "demo_strip.png", "placements.png"):
        assert (out / name).stat().st_size > 2_000, name
    assert any((out / f"demos.{ext}").exists() for ext in ("mp4", "gif"))
