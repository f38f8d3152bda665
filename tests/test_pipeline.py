"""The one-command pipeline at its smoke profile: every step runs, the report is written, a rerun skips."""

import json
from pathlib import Path

import pytest

from _smoke_run import run_smoke_pipeline, smoke_env
from lego_min import pipeline


def test_profiles_name_the_requested_sizes():
    quick, course, paper = (pipeline.PROFILES[n] for n in ("quick", "course", "paper"))
    assert set(quick.poolings) == {"detpool", "mean"} and quick.n_demos <= 20
    assert course.n_toys == 250 and course.n_demos >= 500 and set(course.poolings) == set(pipeline.POOLINGS_ALL)
    assert course.eval_objects == ("ycb16",) and course.episodes_per_object == 16
    assert paper.n_demos == 2500 and paper.policy_preset == "vit-b" and paper.policy_batch == 512
    assert paper.vit_preset == "vit-l" and paper.policy_epochs == 900
    # 900 epochs of 2500 demos x ~150 frames at batch 512
    assert pipeline.policy_steps(paper, n_frames=375_000) == 659_180
    assert pipeline.policy_steps(quick, n_frames=10) == quick.policy_steps


def test_paper_profile_demands_an_encoder_checkpoint(tmp_path):
    run = pipeline.Run("paper", tmp_path)
    with pytest.raises(ValueError, match="--encoder-init"):
        pipeline.step_pretrain(pipeline.PROFILES["paper"], run, pipeline.PipelineConfig(profile="paper"), fresh=True)
    with pytest.raises(RuntimeError, match="has not finished"):
        run.outputs("demos")


@pytest.mark.sim
@pytest.mark.slow
def test_smoke_pipeline_runs_every_step_and_resumes(tmp_path_factory):
    env = smoke_env(tmp_path_factory)
    first = run_smoke_pipeline(env)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    root = Path(env["LEGO_DATA"]) / "runs" / "smoke"
    records = {s: json.loads((root / "steps" / f"{s}.json").read_text()) for s in pipeline.STEPS}
    report = (root / "report.md").read_text()
    assert "| Ours - Det Pooling |" in report and "56.63" in report and "Where the time went" in report
    for pooling in pipeline.PROFILES["smoke"].poolings:
        info = json.loads((root / "eval" / pooling / "eval_info.json").read_text())
        assert len(info["per_episode"]) == 2 and "pc_success" in info["aggregated"]
        assert Path(records["train"]["outputs"]["checkpoints"][pooling], "model.safetensors").exists()
    assert (root / "figures" / "poolings.png").exists()

    again = run_smoke_pipeline(env)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count("skipping") == len(pipeline.STEPS)
    assert json.loads((root / "steps" / "eval.json").read_text())["finished_at"] == records["eval"]["finished_at"]
