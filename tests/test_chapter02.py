"""Chapter 2 end to end: the quick run of solutions/02_demos.py writes a dataset DemoDataset reads."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from lego_min.paths import REPO_ROOT


@pytest.mark.sim
@pytest.mark.slow
def test_chapter02_quick_run_writes_a_readable_dataset(tmp_path):
    env = {**os.environ, "LEGO_QUICK": "1", "LEGO_DATA": str(tmp_path), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "solutions" / "02_demos.py")],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    assert "matches lego_min.sim.evaluation_grid: True" in result.stdout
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
