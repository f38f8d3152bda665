"""The depth-grasp baseline (`lego-min eval --policy depth-grasp`): the evaluation's trials, grasped from what the
cameras' depth shows, never from the true mesh; and its refusals."""

import json

import pytest

from lego_min.errors import UserError
from lego_min.policy.evaluation import EvalConfig, evaluate

OUTCOMES = {"ok", "no_cloud", "no_grasp", "plan_fail", "approach_fail", "lift_plan_fail", "slipped", "missed"}


def test_the_baseline_refuses_what_it_cannot_use_before_writing_anything(tmp_path):
    out = tmp_path / "eval"
    with pytest.raises(UserError, match="pass --out"):
        evaluate(EvalConfig(policy="depth-grasp"))
    with pytest.raises(UserError, match="runs no checkpoint"):
        evaluate(EvalConfig(policy="depth-grasp", checkpoint=tmp_path, out=out))
    with pytest.raises(UserError, match="--depth-grasp-choice 'nearest' is not one of"):
        evaluate(EvalConfig(policy="depth-grasp", depth_grasp_choice="nearest", out=out))
    with pytest.raises(UserError, match="--policy depth-grasp"):  # a policy evaluation without its policy
        evaluate(EvalConfig(out=out))
    assert not out.exists()


@pytest.mark.sim
@pytest.mark.slow
def test_two_objects_through_lego_min_eval_without_the_true_mesh(tmp_path, monkeypatch, capsys):
    import lego_min.sim.demos as demos
    from lego_min.cli import main

    def no_peeking(env):
        raise AssertionError("the depth-grasp baseline read the object's true mesh")

    monkeypatch.setattr(demos, "object_world_mesh", no_peeking)  # workers = 1: the trials run in this process
    out = tmp_path / "gt"
    argv = ["eval", "--policy", "depth-grasp", "--objects", "011_banana", "061_foam_brick", "--episodes-per-object",
            "1", "--out", str(out)]
    assert main(argv) == 0  # the command line a user types
    info = json.loads((out / "eval_info.json").read_text())
    assert [e["object_id"] for e in info["per_episode"]] == ["011_banana", "061_foam_brick"]
    for episode in info["per_episode"]:
        assert episode["outcome"] in OUTCOMES and isinstance(episode["success"], bool)
        assert episode["cloud_points"] > 300  # two 128-pixel cameras see a banana's worth of points
        assert episode["success"] == (episode["outcome"] == "ok")
    # both are easy for the rule from the true mesh (the demonstrator lifts them every time): from the depth too
    assert sum(e["success"] for e in info["per_episode"]) == 2 and info["aggregated"]["outcomes"] == {"ok": 2}
    assert info["fingerprint"]["policy"] == "depth-grasp" and "weights" not in info["fingerprint"]
    assert info["protocol"]["embodiment"] == "panda"
    # another grasp choice is another evaluation: not resumed into this folder
    assert main([*argv, "--depth-grasp-choice", "best"]) == 2
    assert "different grasp_choice" in capsys.readouterr().err

    # the robustness study's box prompt: the table inside the box is dropped with the plane
    boxed = tmp_path / "box"
    assert main(["eval", "--policy", "depth-grasp", "--objects", "061_foam_brick", "--episodes-per-object", "1",
                 "--mask-source", "box", "--out", str(boxed)]) == 0
    (episode,) = json.loads((boxed / "eval_info.json").read_text())["per_episode"]
    assert episode["outcome"] in OUTCOMES and episode["cloud_points"] > 300
