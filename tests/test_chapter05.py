"""Chapter 5 runs as a script in quick mode: it finds (or makes) a pipeline run and prints the paper's table."""

from pathlib import Path

import pytest

from _chapter_run import run_chapter_script
from _smoke_run import smoke_env
from lego_min.paths import REPO_ROOT


@pytest.mark.sim
@pytest.mark.slow
def test_chapter05_quick_run_prints_the_table(tmp_path_factory):
    env = smoke_env(tmp_path_factory)  # shares the smoke run of test_pipeline.py when it ran first
    result = run_chapter_script("05_zero_shot.py", Path(env["LEGO_DATA"]), timeout=600, env=env, cwd=REPO_ROOT)
    out = result.stdout
    assert "8/16:  50.0%  Wilson 95% CI  28.0 -  72.0" in out
    assert "| Ours - Det Pooling |" in out and "56.63" in out and "80.00" in out
    assert "DetPool - Mean Pooling" in out
    assert "| oracle-c16 |" in out and "probe detpool" in out  # the ladder's committed rungs
    assert "trace-detpool-c16-val-exec8: demos replayed" in out  # and where the closed loop leaves the demos
    # the depth-grasp baseline beside the policies: every row of the committed paired tables, with its numbers
    import json

    for set_name in ("ycb16", "val-objects", "val-toys"):
        paired = json.loads((REPO_ROOT / "results" / "course" / "depth-grasp" / f"{set_name}-paired.json").read_text())
        assert f"{set_name}, the same trials:" in out
        for row in paired["rows"]:
            assert f"| {row['name']} | {row['policy']}/{row['trials']} ({row['pc_success']:.1f}%) |" in out
    ch05 = Path(env["LEGO_DATA"]) / "ch05"
    assert (ch05 / "sim_table.md").exists() and (ch05 / "poolings.png").exists()
