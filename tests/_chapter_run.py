"""Run a solution chapter as a plain script, the way a student runs it, for the chapter output tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from lego_min.paths import REPO_ROOT


def run_chapter_script(name: str, data_dir: Path, timeout: float, env: dict | None = None,
                       cwd: Path | None = None) -> subprocess.CompletedProcess:
    """`python solutions/<name>` in quick mode, outputs under `data_dir`; fails the test with the output's tail."""
    if env is None:
        env = {**os.environ, "LEGO_QUICK": "1", "LEGO_DATA": str(data_dir), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    result = subprocess.run([sys.executable, str(REPO_ROOT / "solutions" / name)], env=env, cwd=cwd or data_dir,
                            capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return result
