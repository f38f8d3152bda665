"""Chapter 4 runs end to end as a script in quick mode and writes its figures and a checkpoint."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from lego_min.paths import REPO_ROOT


@pytest.mark.slow
def test_chapter04_quick_mode_runs_and_writes_its_outputs(tmp_path):
    env = {**os.environ, "LEGO_QUICK": "1", "LEGO_DATA": str(tmp_path), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "solutions" / "04_policy.py")],
        env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr[-3000:]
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
