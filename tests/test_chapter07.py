"""Chapter 7 runs as a script in quick mode: it serves a pipeline run's checkpoint and drives episodes through it."""

from pathlib import Path

import pytest

from _chapter_run import run_chapter_script
from _smoke_run import smoke_env
from lego_min.paths import REPO_ROOT


@pytest.mark.sim
@pytest.mark.slow
def test_chapter07_quick_run_serves_and_deploys(tmp_path_factory):
    env = smoke_env(tmp_path_factory)  # shares the smoke run of the other chapter and pipeline tests
    out = run_chapter_script("07_deploy.py", Path(env["LEGO_DATA"]), timeout=900, env=env, cwd=REPO_ROOT).stdout
    assert "joints survive the trip: True" in out and "after step 1: the policy reads steps [0, 0, 0, 1]" in out
    assert "the library:" in out and "a command that lowers the hand: z" in out
    assert "openpi-client got a chunk" in out and "error: observation/joint_position: expected 7 numbers" in out
    assert out.count(": served ") == 2 and "eval " in out
    for limit in ("velocity", "joint_limit", "nonfinite", "workspace"):
        assert f"{limit}:" in out, limit
