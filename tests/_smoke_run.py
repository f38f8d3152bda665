"""One smoke-profile pipeline run shared by the tests of a session (the pipeline skips finished steps)."""

import os
import subprocess
import sys
from pathlib import Path

from lego_min.paths import REPO_ROOT


def smoke_env(tmp_path_factory) -> dict:
    """Environment for subprocesses that use the session's shared LEGO_DATA folder."""
    data = Path(tmp_path_factory.getbasetemp()) / "lego_data"
    data.mkdir(exist_ok=True)
    return {**os.environ, "LEGO_DATA": str(data), "OMP_NUM_THREADS": "1", "LEGO_QUICK": "1"}


def run_smoke_pipeline(env: dict, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "lego_min.cli", "pipeline", "--profile", "smoke"],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=timeout,
    )
