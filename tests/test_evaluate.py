"""Evaluation: statistics on hand cases, the episode plan and chunk schedule, one real episode, resume."""

import json
import math

import numpy as np
import pytest

from lego_min.policy import stats
from helpers import make_tiny_checkpoint
from lego_min.policy.evaluation import EvalConfig, chunk_schedule, episode_plan, stable_seed


# ---- statistics -----------------------------------------------------------------------------------------


def test_wilson_matches_hand_computed_values():
    # 8/16 at 95%: centre 0.5, half-width 1.96 * sqrt(1/64 + 1.96^2/1024) / (1 + 1.96^2/16) = 0.2200
    lo, hi = stats.wilson_interval(8, 16)
    assert lo == pytest.approx(0.2800, abs=2e-4) and hi == pytest.approx(0.7200, abs=2e-4)
    lo, hi = stats.wilson_interval(0, 16)
    assert lo == 0.0 and hi == pytest.approx(0.1936, abs=2e-4)
    lo, hi = stats.wilson_interval(16, 16)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.1936, abs=2e-4)
    # wider at higher confidence, narrower with more trials
    assert np.diff(stats.wilson_interval(8, 16, 0.99)) > np.diff(stats.wilson_interval(8, 16, 0.95))
    assert np.diff(stats.wilson_interval(80, 160)) < np.diff(stats.wilson_interval(8, 16))


def test_a_policy_the_baseline_and_the_demonstrator_end_their_trials_in_the_same_words():
    from lego_min.report import ENDINGS, ending, ending_counts

    policy = [  # a learned policy's episodes, read from their grasp trace
        {"success": True, "close_step": 40, "max_lift_m": 0.35},
        {"success": False, "close_step": None, "max_lift_m": 0.0},
        {"success": False, "close_step": 52, "max_lift_m": 0.001},
        {"success": False, "close_step": 48, "max_lift_m": 0.12},
    ]
    assert [ending(e) for e in policy] == ["lifted", "never closed", "missed", "slipped"]
    baseline = [{"success": False, "outcome": o} for o in ("no_cloud", "no_grasp", "approach_fail", "slipped")]
    assert [ending(e) for e in baseline] == ["no candidate", "no candidate", "blocked", "slipped"]
    demonstrator = [{"outcomes": []}, {"outcomes": ["plan_fail", "ok"]}, {"outcomes": ["ok"]}]  # the first execution
    assert [ending(t) for t in demonstrator] == ["no candidate", "blocked", "lifted"]
    counts = ending_counts(policy + baseline)
    assert list(counts) == list(ENDINGS) and sum(counts.values()) == 8 and counts["no candidate"] == 2
    with pytest.raises(ValueError, match="no grasp trace"):
        ending({"success": False})


@pytest.mark.parametrize("k, n", [(-1, 4), (5, 4), (0, 0)])
def test_wilson_rejects_bad_counts(k, n):
    with pytest.raises(ValueError):
        stats.wilson_interval(k, n)


def _episodes(outcomes: dict[str, list[int]]):
    return [
        {"object_id": o, "placement": j, "success": bool(s), "steps": 10, "sum_reward": None}
        for o, seq in outcomes.items()
        for j, s in enumerate(seq)
    ]


def test_aggregate_is_mean_over_objects_with_intervals_around_it():
    episodes = _episodes({"a": [1] * 4, "b": [0] * 4 + [1] * 4})  # rates 1.0 and 0.5, unequal counts
    agg = stats.aggregate(episodes)
    assert agg["pc_success"] == pytest.approx(75.0)  # mean of rates, not 8/12 = 66.7
    assert agg["pc_success_episodes"] == pytest.approx(100 * 8 / 12)
    assert agg["ci_low"] <= 75.0 <= agg["ci_high"] and agg["ci_high"] <= 100.0
    lo, hi = stats.wilson_interval(9, 12)  # round(0.75 * 12) of 12 trials
    assert (agg["ci_low"], agg["ci_high"]) == pytest.approx((100 * lo, 100 * hi))
    assert agg["ci_bootstrap_low"] <= 75.0 <= agg["ci_bootstrap_high"]
    # normal approximation: se = sqrt(0 + 0.25/8) / 2
    se = math.sqrt(0.25 / 8) / 2
    assert agg["ci_normal_low"] == pytest.approx(100 * (0.75 - 1.959964 * se), abs=1e-3)
    summary = stats.per_object_summary(episodes)
    assert summary["b"]["n_success"] == 4 and summary["b"]["pc_success"] == 50.0
    assert summary["b"]["ci_low"] == pytest.approx(100 * stats.wilson_interval(4, 8)[0])


def test_bootstrap_is_degenerate_when_every_object_is_certain():
    lo, hi = stats.bootstrap_mean_ci({"a": [1, 1, 1], "b": [0, 0]})
    assert lo == hi == 0.5


def test_paired_difference_counts_discordant_pairs():
    a = _episodes({"x": [1, 1, 0, 1], "y": [1, 0]})
    b = _episodes({"x": [1, 0, 0, 0], "y": [0, 1]})
    d = stats.paired_difference(a, b)
    assert d["n_pairs"] == 6 and d["a_only"] == 3 and d["b_only"] == 1
    assert d["diff"] == pytest.approx(100 * np.mean([2 / 4, 0.0]))
    with pytest.raises(ValueError, match="share no"):
        stats.paired_difference(a, _episodes({"z": [1]}))


def test_paired_difference_with_one_trial_per_object_resamples_trials():
    # the validation toys' protocol: 48 toys, one trial each; strata of one trial would give a zero-width interval
    a = _episodes({f"toy_{i}": [int(i % 3 == 0)] for i in range(48)})
    b = _episodes({f"toy_{i}": [int(i % 4 == 0)] for i in range(48)})
    d = stats.paired_difference(a, b)
    assert d["n_pairs"] == 48 and d["diff"] == pytest.approx(100 * (16 - 12) / 48)
    assert d["ci_low"] < d["diff"] < d["ci_high"] and d["ci_high"] - d["ci_low"] > 5


# ---- protocol pieces ------------------------------------------------------------------------------------


def test_the_gripper_command_can_be_snapped_to_its_sign():
    from lego_min.policy.evaluation import executed_action

    action = np.array([0.1, 0, 0, -2, 0, 2, 0.8, -0.35], np.float32)
    assert executed_action(action, False) is action  # the paper's protocol: as regressed
    snapped = executed_action(action, True)
    assert snapped[7] == -1.0 and np.array_equal(snapped[:7], action[:7]) and action[7] == np.float32(-0.35)
    assert executed_action(np.r_[action[:7], 0.02], True)[7] == 1.0


def test_chunk_schedule_replans_every_execute_steps():
    assert [chunk_schedule(t, 8) for t in (0, 7, 8, 17)] == [(0, 0), (0, 7), (1, 0), (2, 1)]
    assert [chunk_schedule(t, 1)[1] for t in range(3)] == [0, 0, 0]
    with pytest.raises(ValueError):
        chunk_schedule(0, 0)


def test_episode_plan_is_stable_per_object_and_covers_the_grid():
    plan = episode_plan(["a", "b"], 16, seed=0)
    assert [p["episode_ix"] for p in plan] == list(range(32)) and [p["trial"] for p in plan[14:18]] == [14, 15, 0, 1]
    assert sorted(p["placement"] for p in plan if p["object_id"] == "a") == list(range(16))
    # an object's trials do not depend on which other objects are evaluated
    alone = episode_plan(["b"], 16, seed=0)
    assert [p["seed"] for p in alone] == [p["seed"] for p in plan if p["object_id"] == "b"]
    assert len({p["seed"] for p in plan}) == 32
    # more than 16 trials repeat the grid with a new yaw seed
    long = episode_plan(["a"], 20, seed=0)
    assert long[16]["placement"] == 0 and long[16]["grid_seed"] != long[0]["grid_seed"]
    assert stable_seed(0, "a") == stable_seed(0, "a") != stable_seed(1, "a")


# ---- closed loop, in the simulator -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    return make_tiny_checkpoint(tmp_path_factory.mktemp("tiny"))


@pytest.mark.sim
@pytest.mark.slow
def test_robustness_options_reach_the_scene_and_the_masks(tiny_checkpoint, tmp_path, capsys):
    """The paper's robustness tests: dimmer light, distractor toys, masks from a box perturbed to an IoU."""
    from lego_min.cli import main
    from lego_min.policy.evaluation import run as evaluation_run
    from lego_min.vision.masks import NoisyBoxMask

    out = tmp_path / "robust"
    argv = ["eval", "--checkpoint", str(tiny_checkpoint), "--objects", "061_foam_brick", "--episodes-per-object", "1",
            "--max-steps", "3", "--execute-steps", "2", "--record-per-object", "0", "--out", str(out),
            "--mask-source", "noisy-box:0.6", "--lighting", "0.4", "--distractors", "1"]
    assert main(argv) == 0
    stamp = json.loads((out / "eval_config.json").read_text())["fingerprint"]
    assert (stamp["mask_source"], stamp["lighting"], stamp["distractors"]) == ("noisy-box:0.6", 0.4, 1)
    # a worker given these options builds that scene and that mask source
    settings = EvalConfig(checkpoint=tiny_checkpoint, max_steps=3, mask_source="noisy-box:0.6", lighting=0.4, distractors=1)
    worker = evaluation_run.WorkerConfig(settings, checkpoint=str(tiny_checkpoint), out=str(out))
    evaluation_run._init_worker(worker)
    env = evaluation_run._env_for("061_foam_brick")
    try:
        scene = env.unwrapped.scene_config
        assert scene.distractors == 1 and scene.ambient_light == pytest.approx(0.12) and scene.directional_light == pytest.approx(0.4)
        assert isinstance(evaluation_run._WORKER["masks"], NoisyBoxMask) and evaluation_run._WORKER["masks"].iou == 0.6
    finally:
        env.close()
        evaluation_run._WORKER.clear()
    assert main([*argv[:-6], "--mask-source", "noisy-box:0.6", "--lighting", "0.7", "--distractors", "1"]) == 2
    assert "different lighting" in capsys.readouterr().err  # another lighting is another evaluation: not resumed
    assert main([*argv[:-6], "--mask-source", "sam3"]) == 2


@pytest.mark.sim
@pytest.mark.slow
def test_one_evaluation_episode_end_to_end(tiny_checkpoint, tmp_path):
    from lego_min.cli import main

    out = tmp_path / "eval"
    argv = ["eval", "--checkpoint", str(tiny_checkpoint), "--objects", "011_banana", "--episodes-per-object", "1",
            "--max-steps", "6", "--execute-steps", "4", "--out", str(out), "--video-stride", "1"]
    assert main(argv) == 0  # the command line a user types
    info = json.loads((out / "eval_info.json").read_text())
    (episode,) = info["per_episode"]
    assert {"episode_ix", "object_id", "placement", "sum_reward", "max_reward", "success", "seed", "steps"} <= set(episode)
    assert episode["max_reward"] <= episode["sum_reward"] and info["aggregated"]["avg_max_reward"] is not None
    assert episode["object_id"] == "011_banana" and episode["placement"] == 0 and episode["steps"] == 6
    assert isinstance(episode["success"], bool) and not episode["success"]  # random weights do not grasp
    # where it went wrong: the gripper started ~0.3 m from the banana and the banana did not rise
    assert 0.05 < episode["min_tcp_distance_m"] < 1.0 and episode["max_lift_m"] < 0.01
    assert episode["close_step"] is None or len(episode["close_offset_m"]) == 3
    agg = info["aggregated"]
    assert agg["pc_success"] == 0.0 and agg["n_episodes"] == 1 and agg["ci_low"] == 0.0
    assert agg["ci_high"] == pytest.approx(100 * stats.wilson_interval(0, 1)[1])  # one failure says little
    assert info["config"]["execute_steps"] == 4 and info["config"]["max_steps"] == 6
    assert "011_banana" in (out / "eval_table.md").read_text()
    assert (out / info["video_paths"][0]).stat().st_size > 0 and (out / "highlights.mp4").exists()
    assert (out / "filmstrip.png").exists()


@pytest.mark.sim
@pytest.mark.slow
def test_resume_skips_finished_episodes_and_reruns_a_cut_line(tiny_checkpoint, tmp_path):
    from lego_min.policy.evaluation import EvalConfig, evaluate

    out = tmp_path / "eval"
    base = dict(checkpoint=tiny_checkpoint, objects=("056_tennis_ball",), max_steps=4, out=out, record_per_object=0)
    evaluate(EvalConfig(episodes_per_object=1, **base))
    first = (out / "episodes.jsonl").read_text().splitlines()
    assert len(first) == 1
    with (out / "episodes.jsonl").open("a") as f:
        f.write('{"episode_ix": 1, "object_id": "056_ten')  # an interruption cut this line
    info = evaluate(EvalConfig(episodes_per_object=3, workers=2, **base))  # two spawn workers for the rest
    lines = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()[1:] if line.endswith("}")]
    assert (out / "episodes.jsonl").read_text().splitlines()[0] == first[0]  # the finished one was not rerun
    assert sorted(e["episode_ix"] for e in lines) == [1, 2]
    assert [e["episode_ix"] for e in info["per_episode"]] == [0, 1, 2]
    with pytest.raises(ValueError, match="max_steps"):
        evaluate(EvalConfig(episodes_per_object=3, **{**base, "max_steps": 5}))


def test_a_retrained_policy_in_the_same_folder_does_not_resume_the_old_episodes(tmp_path):
    """Issue 10: the resume fingerprint held the checkpoint's path only, so retraining into the same folder and
    evaluating into the same --out mixed the old policy's episodes with the new one's."""
    from lego_min.policy.evaluation import CONFIG_FILE, EvalConfig, evaluate, fingerprint

    (tmp_path / "run").mkdir()
    checkpoint = make_tiny_checkpoint(tmp_path / "run")
    cfg = EvalConfig(checkpoint=checkpoint, objects=("011_banana",), out=tmp_path / "eval", max_steps=4)
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / CONFIG_FILE).write_text(json.dumps({"fingerprint": fingerprint(cfg, ["011_banana"])}))
    (tmp_path / "eval" / "episodes.jsonl").write_text('{"episode_ix": 0, "object_id": "011_banana", "success": true}\n')
    import torch
    from safetensors.torch import load_file, save_file

    weights = load_file(str(checkpoint / "model.safetensors"))  # "retrain": new weights, same folder
    save_file({k: v + 0.01 * torch.randn_like(v) for k, v in weights.items()}, str(checkpoint / "model.safetensors"))
    with pytest.raises(ValueError, match="different weights"):
        evaluate(cfg)


def test_bad_inputs_are_named(tmp_path):
    from lego_min.policy.evaluation import EvalConfig, evaluate, resolve_objects

    with pytest.raises(FileNotFoundError, match="lego-min train"):
        evaluate(EvalConfig(checkpoint=tmp_path))
    with pytest.raises(ValueError, match="unknown object 'no_such_thing'"):
        resolve_objects(["no_such_thing"], toys_path=tmp_path / "none.json")
    with pytest.raises(FileNotFoundError, match="lego-min toys"):
        resolve_objects(["toys"], toys_path=tmp_path / "none.json")
    assert resolve_objects(["ycb16"])[:2] == ["001_chips_can", "002_master_chef_can"]


def test_fewer_episodes_spread_over_the_grid_and_sixteen_visit_every_cell():
    from lego_min.policy.evaluation import episode_plan

    four = [e["placement"] for e in episode_plan(["a"], 4, seed=0)]
    assert sorted(c // 4 for c in four) == [0, 1, 2, 3] and sorted(c % 4 for c in four) == [0, 1, 2, 3]
    assert sorted(e["placement"] for e in episode_plan(["a"], 16, seed=0)) == list(range(16))


def test_failure_table_sorts_trials_by_how_they_ended():
    from lego_min.report import failure_table

    def trial(success, lift, close_offset):
        return {"success": success, "max_lift_m": lift, "min_tcp_distance_m": 0.01,
                "close_step": None if close_offset is None else 40, "close_offset_m": close_offset}

    episodes = [trial(True, 0.3, [0.0, 0.01, 0.0]), trial(False, 0.05, [0.03, 0.04, 0.0]),
                trial(False, 0.0, [0.0, 0.02, -0.04]), trial(False, 0.0, None)]
    row = failure_table({"detpool": {"per_episode": episodes}}).splitlines()[-1]
    assert row == "| Det Pooling | 4 | 25% | 25% | 25% | 25% | 2.0 | +0.0 |"
    assert failure_table({"mean": {"per_episode": [{"success": True}]}}) == ""  # an older eval without diagnostics


def test_a_second_evaluation_into_a_folder_being_written_is_refused(tmp_path):
    """Issue 40 §1: two writers into one --out never share it."""
    from lego_min.errors import FolderBusyError
    from lego_min.locks import FolderLock
    from lego_min.policy.evaluation import evaluate

    checkpoint = make_tiny_checkpoint(tmp_path / "run")
    out = tmp_path / "eval"
    with FolderLock(out, "lego-min eval"):  # this process holds it: flock refuses a second open file, even here
        with pytest.raises(FolderBusyError, match="is being written by"):
            evaluate(EvalConfig(checkpoint=checkpoint, objects=("056_tennis_ball",), out=out))
    assert not (out / "eval_config.json").exists() and not (out / "episodes.jsonl").exists()


def test_an_evaluation_refused_before_its_first_trial_writes_nothing(tmp_path, monkeypatch):
    """Issue 40 §2: a refused `eval` left eval_config.json and an empty episodes.jsonl, and its corrected rerun was
    then refused as "a different execute_steps". A failure in the workers before the first trial (a mask source
    the episodes cannot serve, the case of the issue) leaves no file and no folder."""
    from lego_min.errors import UserError
    from lego_min.policy.evaluation import evaluate, run

    checkpoint = make_tiny_checkpoint(tmp_path / "run")
    out = tmp_path / "eval"

    def refused(*args, **kwargs):
        raise UserError("episode 0 has no mask for camera 'left'")
        yield  # a generator, as the real one

    monkeypatch.setattr(run, "_run_all", refused)
    with pytest.raises(UserError, match="no mask"):
        evaluate(EvalConfig(checkpoint=checkpoint, objects=("056_tennis_ball",), episodes_per_object=1, out=out))
    assert not out.exists()
    out.mkdir()  # an existing folder (the user's) is kept, and stays as it was
    with pytest.raises(UserError, match="no mask"):
        evaluate(EvalConfig(checkpoint=checkpoint, objects=("056_tennis_ball",), episodes_per_object=1, out=out,
                            execute_steps=4))
    assert out.is_dir() and list(out.iterdir()) == []
