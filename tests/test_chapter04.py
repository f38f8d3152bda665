"""Chapter 4 runs end to end as a script in quick mode and writes its figures and a checkpoint."""

from __future__ import annotations

from pathlib import Path

import pytest

from _chapter_run import run_chapter_script


@pytest.mark.slow
def test_chapter04_quick_mode_runs_and_writes_its_outputs(tmp_path):
    result = run_chapter_script("04_policy.py", tmp_path, timeout=300)
    assert "agree with lego_min.policy" in result.stdout
    out = Path(tmp_path) / "ch04"
    for name in ("loss_curve.png", "trajectories.png", "policy/log.csv", "policy/loss.png"):
        assert (out / name).stat().st_size > 0, name
    checkpoint = out / "policy" / "checkpoints" / "last"
    assert {"config.json", "model.safetensors", "normalization.json"} <= {p.name for p in checkpoint.iterdir()}
    # the chapter's own training loop learned something: the printed loss fell
    line = next(l for l in result.stdout.splitlines() if l.startswith("300 steps"))
    first, last = (float(v) for v in line.split("loss ")[1].split(" -> "))
    assert last < first / 3
