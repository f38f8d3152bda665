"""`lego-min demonstrator`: the demos' grasp choice on exactly the trials of `lego-min eval`, paired, resumed."""

import json

import numpy as np
import pytest

from helpers import make_tiny_checkpoint
from lego_min.policy.evaluation.demonstrator import summarize


def test_summary_counts_what_the_policy_keeps_and_adds():
    trials = [{"object_id": "a", "episode_ix": i, "success_first": s, "success": s or i == 3,
               "outcomes": ["ok"] if s else ["missed"]} for i, s in enumerate([True, True, False, False])]
    policy = {("a", 0): True, ("a", 1): False, ("a", 2): True, ("a", 3): False}
    summary = summarize(trials, policy)["summary"]
    assert summary["demonstrator_first"] == 2 and summary["demonstrator"] == 3
    assert summary["policy"] == 2 and summary["kept"] == 1 and summary["policy_only"] == 1
    assert summary["kept_share"] == 0.5 and summary["first_failures"] == {"missed": 2}


@pytest.mark.sim
@pytest.mark.slow
def test_the_demonstrators_trials_are_the_evaluations_trials(tmp_path, capsys):
    from lego_min.cli import main
    from lego_min.policy.evaluation import episode_plan
    from lego_min.sim.demos import make_planning_env
    from lego_min.sim.env import SceneConfig, evaluation_grid, make_env
    from lego_min.sim.objects import ObjectSpec

    checkpoint = make_tiny_checkpoint(tmp_path / "tiny")
    evaluation = tmp_path / "eval"
    common = ["--objects", "056_tennis_ball", "--episodes-per-object", "2"]
    assert main(["eval", "--checkpoint", str(checkpoint), *common, "--max-steps", "2", "--record-per-object", "0",
                 "--out", str(evaluation)]) == 0
    out = tmp_path / "demonstrator"
    argv = ["demonstrator", *common, "--grasp-choice", "rule", "--out", str(out)]
    assert main([*argv, "--pair", str(evaluation / "eval_info.json")]) == 0
    info = json.loads((out / "demonstrator_info.json").read_text())
    policy = json.loads((evaluation / "eval_info.json").read_text())["per_episode"]
    keys = ("episode_ix", "object_id", "placement", "seed", "grid_seed")
    assert [{k: t[k] for k in keys} for t in info["trials"]] == [{k: e[k] for k in keys} for e in policy]
    assert [{k: t[k] for k in keys} for t in info["trials"]] == [{k: t[k] for k in keys}
                                                                for t in episode_plan(["056_tennis_ball"], 2, 0)]
    assert [t["placement_pose"] for t in info["trials"]] == [e["placement_pose"] for e in policy]
    assert info["summary"]["trials"] == 2 and info["summary"]["policy"] == 0  # random weights lift nothing
    assert info["summary"]["demonstrator_first"] >= 1  # a ball is the easiest object there is
    # the scene the demonstrator plans in is the evaluation's: the same ball pose and arm joints after the reset
    task = info["trials"][1]
    placement = evaluation_grid(task["grid_seed"])[task["placement"]]
    poses = []
    for env in (make_planning_env(), make_env(ObjectSpec.ycb("056_tennis_ball"), SceneConfig(image_size=64))):
        env.reset(options={"object": ObjectSpec.ycb("056_tennis_ball")})
        env.reset(seed=task["seed"], options={"placement": placement})
        base = env.unwrapped
        poses.append((base.obj.pose.raw_pose[0].cpu().numpy(), base.agent.robot.get_qpos()[0].cpu().numpy()))
        env.close()
    assert np.allclose(poses[0][0], poses[1][0], atol=1e-5) and np.allclose(poses[0][1], poses[1][1], atol=1e-5)

    # a rerun resumes (nothing runs again); another choice into the same folder is refused and writes nothing
    before = (out / "trials.jsonl").read_text()
    capsys.readouterr()
    assert main(argv) == 0
    assert "2 of 2 trials already done" in capsys.readouterr().out
    assert main([*argv[:-4], "--grasp-choice", "best", "--out", str(out)]) == 2
    assert "different grasp_choice" in capsys.readouterr().err
    assert (out / "trials.jsonl").read_text() == before


def test_a_pair_over_other_trials_is_refused_before_anything_is_written(tmp_path, capsys):
    from lego_min.cli import main

    info = tmp_path / "eval_info.json"
    info.write_text(json.dumps({"per_episode": [{"object_id": "056_tennis_ball", "episode_ix": 0, "success": True}]}))
    out = tmp_path / "demonstrator"
    argv = ["demonstrator", "--objects", "056_tennis_ball", "--episodes-per-object", "2", "--out", str(out)]
    assert main([*argv, "--pair", str(info)]) == 2
    assert "lacks 1 of these 2 trials" in capsys.readouterr().err and not out.exists()
    info.write_text("{not json")
    assert main([*argv, "--pair", str(info)]) == 2
    assert "not a readable eval_info.json" in capsys.readouterr().err and not out.exists()
    assert main([*argv, "--grasp-choice", "nearest"]) == 2
    assert "choose one of" in capsys.readouterr().err and not out.exists()
