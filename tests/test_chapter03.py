"""Chapter 3 runs end to end as a script in quick mode and writes its pictures and summary."""

from __future__ import annotations

import json

import pytest

from _chapter_run import run_chapter_script


@pytest.mark.slow
@pytest.mark.sim
def test_chapter03_quick_run_writes_figures(tmp_path):
    run_chapter_script("03_detpool.py", tmp_path, timeout=600)
    out = tmp_path / "ch03"
    for name in ("patch_grid.png", "attention_mask.png", "invariance.png", "mask_noise.png", "feature_pca.png",
                 "encoder/reconstruction.png", "encoder/loss.png", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["invariance_gap"]["detpool"] < 1e-4 < summary["invariance_gap"]["mean"]
    assert [row["iou"] for row in summary["mask_noise"]] == [1.0, 0.8, 0.6]
    assert summary["mask_noise"][0]["feature_cosine"] == pytest.approx(1.0, abs=1e-5)
