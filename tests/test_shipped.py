"""The policy the repository ships (checkpoints/course-detpool): it loads anywhere and it grasps."""

from __future__ import annotations

import json

import pytest

from lego_min.paths import REPO_ROOT, SHIPPED_POLICY
from lego_min.quickstart import OBJECTS

MAX_PACKAGE_MB = 15


def test_the_shipped_policy_is_a_small_self_contained_package():
    from lego_min.policy.runner import load_policy_runner

    files = [p for p in SHIPPED_POLICY.rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in files) < MAX_PACKAGE_MB * 1e6
    config = json.loads((SHIPPED_POLICY / "config.json").read_text())
    assert config["features"]["encoder_checkpoint"] == "encoder" and config["features"]["pooling"] == "detpool"
    runner = load_policy_runner(SHIPPED_POLICY)  # the digest check inside: the encoder is the one it was trained on
    assert runner.policy_config.history == 16 and runner.policy_config.chunk == 16
    # the course profile's recipe (issue 39): hand poses anchored on the target's masks, measured on ycb16
    assert runner.codec.name == "tcp-anchored-mask" and config["train"]["action_mode"] == "tcp-anchored-mask"
    # its ycb16 grid is the course table (results/course/; outside the package, which its float32 encoder fills)
    ycb16 = json.loads((REPO_ROOT / "results" / "course" / "eval" / "detpool" / "eval_info.json").read_text())
    assert len(ycb16["per_episode"]) == 256 and ycb16["fingerprint"]["weights"] == runner_weights(SHIPPED_POLICY)
    quickstart = json.loads((SHIPPED_POLICY / "quickstart_eval_info.json").read_text())
    assert {e["object_id"] for e in quickstart["per_episode"]} == set(OBJECTS)


def runner_weights(checkpoint) -> str:
    from lego_min.policy.checkpoint import weights_digest

    return weights_digest(checkpoint)


def test_the_papers_policy_beside_it_predicts_joint_targets_and_keeps_its_table():
    """The policy the course shipped before issue 39 (best demos, the paper's absolute joint targets): what a real
    robot's deploy path runs today, with its ycb16 grid."""
    from lego_min.paths import PAPER_POLICY
    from lego_min.policy.runner import load_policy_runner

    runner = load_policy_runner(PAPER_POLICY)
    assert runner.codec.name == "absolute" and not runner.codec.needs_simulator_cameras
    ycb16 = json.loads((PAPER_POLICY / "eval_info_ycb16.json").read_text())
    assert len(ycb16["per_episode"]) == 256 and sum(e["success"] for e in ycb16["per_episode"]) == 60


@pytest.mark.sim
@pytest.mark.slow
def test_the_shipped_policy_grasps_a_quickstart_trial(tmp_path):
    """Rerun the quickstart trials that succeeded when the policy was shipped (the first of each object that
    did, at most three trials): at least one must succeed again."""
    from lego_min.quickstart import QuickstartConfig, run_quickstart

    recorded = json.loads((SHIPPED_POLICY / "quickstart_eval_info.json").read_text())["per_episode"]
    first_ix = {}
    for episode in recorded:  # an object's trials are consecutive episodes, its first trial the lowest index
        first_ix[episode["object_id"]] = min(first_ix.get(episode["object_id"], episode["episode_ix"]), episode["episode_ix"])
    first_success = {}
    for episode in recorded:
        if episode["success"]:
            first_success.setdefault(episode["object_id"], episode["episode_ix"] - first_ix[episode["object_id"]])
    assert first_success, "the shipped policy's own quickstart grasped nothing"
    chosen = sorted(first_success.items(), key=lambda item: item[1])[:3]
    grasped = 0
    for object_id, trial in chosen:
        info = run_quickstart(QuickstartConfig(objects=(object_id,), episodes_per_object=trial + 1, workers=1,
                                               out=tmp_path / object_id))
        grasped += bool(info["per_episode"][trial]["success"])
    assert grasped >= 1


ANCHORED_POLICY = SHIPPED_POLICY.parent / "course-detpool-anchored"


def test_the_anchored_policy_beside_it_is_small_and_names_its_action_frame():
    """Issue 39: the recipe beyond the paper (rule demos, hand poses relative to the masks' triangulated anchor) ships
    beside the paper's policy, with its ycb16 table."""
    import numpy as np

    from lego_min.policy.runner import load_policy_runner

    files = [p for p in ANCHORED_POLICY.rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in files) < MAX_PACKAGE_MB * 1e6
    runner = load_policy_runner(ANCHORED_POLICY)
    assert runner.codec.name == "tcp-anchored-mask" and runner.state_dim == 8
    info = json.loads((ANCHORED_POLICY / "eval_info.json").read_text())
    assert len(info["per_episode"]) == 256 and info["config"]["objects"] == ["ycb16"]
    runner.reset()
    assert runner.codec.anchor is None  # each episode takes its own anchor from its first masks
    masks = {c: np.zeros((128, 128), bool) for c in runner.cameras}
    for c in masks:
        masks[c][60:70, 60:70] = True
    rgb = {c: np.zeros((128, 128, 3), np.uint8) for c in runner.cameras}
    chunk = runner.act(rgb, masks, np.zeros(8, np.float32))
    assert chunk.shape == (16, 8) and np.all(np.isfinite(chunk)) and runner.codec.anchor is not None
