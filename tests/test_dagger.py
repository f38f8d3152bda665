"""DAgger with the planner as the expert (lego_min.experiments.dagger): where it takes over, what it stores, how it trains."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lego_min.errors import UserError
from lego_min.sim.demos import FAILURE_REASONS
from lego_min.experiments.dagger import (
    DaggerConfig,
    DaggerSource,
    TrajectoryStates,
    collect_dagger,
    labelled_from,
    panda_state_from_env_states,
    takeover_steps,
)
from lego_min.policy.data import InMemoryFeatures, WindowDataset
from lego_min.policy.normalize import Normalizer


def test_takeover_steps_always_include_the_step_before_closing():
    rng = np.random.default_rng(0)
    steps = takeover_steps(n_steps=80, close_step=41, count=3, min_prefix=4, rng=rng)
    assert steps[-1] == 40 and len(steps) == 3 and all(4 <= s < 40 for s in steps[:-1])
    assert takeover_steps(80, None, 1, 4, rng) == [79]  # never closed: the last step it reached
    assert takeover_steps(3, 2, 5, 4, rng) == [1]  # a short rollout: only the step before closing
    assert takeover_steps(0, None, 2, 4, rng) == []
    approach = takeover_steps(n_steps=80, close_step=41, count=3, min_prefix=4, rng=rng, at_close=False)
    assert len(approach) == 3 and all(4 <= s < 40 for s in approach)  # never the step before closing
    assert takeover_steps(3, 2, 2, 4, rng, at_close=False) == [1]  # nothing earlier to draw from: that step after all


def _episode(T: int, offset: float) -> dict:
    return {"features": np.full((T, 1, 4), offset, np.float32), "state": np.full((T, 8), offset, np.float32),
            "action": np.arange(T, dtype=np.float32)[:, None].repeat(8, 1)}


def test_windows_of_a_dagger_episode_start_at_its_first_expert_step():
    demos = InMemoryFeatures({"0": _episode(10, 0.0)})
    dagger = InMemoryFeatures({"0": _episode(12, 1.0)})
    source = DaggerSource([demos, dagger], [{}, {"0": 5}])
    assert source.episode_ids == ["0:0", "1:0"]  # the same id in two datasets stays two episodes
    dataset = WindowDataset(source, history=4, chunk=3)
    assert len(dataset) == 10 + (12 - 5)
    # the first DAgger window: targets from step 5 on, history reaching back into the policy's own steps
    first = 10
    assert dataset.actions[dataset.chunk_rows[first]][:, 0].tolist() == [5.0, 6.0, 7.0]
    assert (dataset.history_rows[first] - 10).tolist() == [2, 3, 4, 5]
    with pytest.raises(UserError, match="labelled_from"):
        WindowDataset(DaggerSource([dagger], [{"0": 12}]), history=4, chunk=3)


def test_the_action_statistics_leave_out_the_policys_own_steps():
    # the policy's steps before labelled_from are history, never targets: only the expert's actions are fitted
    policy_steps = np.full((6, 8), 100.0, np.float32)
    expert_steps = np.linspace(-1, 1, 6, dtype=np.float32)[:, None].repeat(8, 1)
    episode = {"features": np.zeros((12, 1, 4), np.float32), "state": np.zeros((12, 8), np.float32),
               "action": np.concatenate([policy_steps, expert_steps])}
    normalizer = WindowDataset(DaggerSource([InMemoryFeatures({"0": episode})], [{"0": 6}]), 4, 3).fit_normalizer()
    expert = Normalizer.fit(episode["state"], expert_steps)
    np.testing.assert_allclose(normalizer.action_offset, expert.action_offset, atol=1e-6)
    np.testing.assert_allclose(normalizer.action_scale, expert.action_scale, atol=1e-6)


def test_policy_state_from_env_states_reads_the_arm_joints_and_finger_opening():
    qpos = np.arange(9, dtype=np.float32) / 10
    row = np.concatenate([np.zeros(13, np.float32), qpos, np.zeros(9, np.float32)])
    states = panda_state_from_env_states({"actors": {}, "articulations": {"panda": np.stack([row, row])}})
    np.testing.assert_allclose(states[0], [0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7 + 0.8], rtol=1e-6)
    with pytest.raises(ValueError, match="one articulation"):
        panda_state_from_env_states({"articulations": {}})


def test_a_checkpoint_folder_is_required_before_anything_is_written(tmp_path):
    with pytest.raises(UserError, match="not a policy checkpoint"):
        collect_dagger(DaggerConfig(checkpoint=tmp_path / "nothing", demos=tmp_path, out=tmp_path / "dagger"))
    assert not (tmp_path / "dagger").exists()


@pytest.fixture(scope="module")
def oracle_on_one_cuboid(tmp_path_factory):
    """One cuboid's real demo (rendered) and an oracle policy trained briefly on it."""
    from helpers import tiny_train_config

    from lego_min.policy import train
    from lego_min.policy.oracle import OracleFeatures
    from lego_min.sim.collect import CollectConfig, collect_demos
    from lego_min.toys import Primitive, Toy, save_toys

    root = tmp_path_factory.mktemp("dagger")
    toys = save_toys([Toy(toy_id="cube_0", seed=0, color="red",
                          primitives=[Primitive("cuboid", {"length": 0.05, "width": 0.04, "height": 0.05})])], root / "toys.json")
    demos = collect_demos(CollectConfig(out=root / "demos", toys=str(toys), demos_per_toy=1, workers=1, render=True, progress=False))
    source = OracleFeatures(TrajectoryStates(demos))
    checkpoint = train(tiny_train_config(root / "policy", oracle=True, steps=20), source=source)
    return demos, checkpoint


@pytest.mark.sim
@pytest.mark.slow
def test_trajectory_states_are_the_rendered_observations_states(oracle_on_one_cuboid):
    import h5py

    demos, _ = oracle_on_one_cuboid
    source = TrajectoryStates(demos)
    with h5py.File(demos / "observations_128.h5") as handle:
        for episode_id in source.episode_ids:
            episode = source.load_episode(episode_id)
            np.testing.assert_array_equal(episode["state"], handle[f"traj_{episode_id}"]["state"][()])
            np.testing.assert_array_equal(episode["action"], handle[f"traj_{episode_id}"]["action"][()])


@pytest.mark.sim
@pytest.mark.slow
def test_dagger_episodes_are_the_policys_steps_then_the_planners(oracle_on_one_cuboid, tmp_path):
    demos, checkpoint = oracle_on_one_cuboid
    config = DaggerConfig(checkpoint=checkpoint, demos=demos, out=tmp_path / "round1", rollouts=2, takeovers=2,
                          execute_steps=2, max_steps=24, workers=1, close_here=True)  # the test policy's chunk is 3 steps
    out = collect_dagger(config)
    rollouts = [json.loads(p.read_text()) for p in sorted((out / "rollouts").glob("r_*.json"))]
    assert len(rollouts) == 2 and all(1 <= len(r["takeover_steps"]) <= 2 for r in rollouts)
    stats = json.loads((out / "stats.json").read_text())
    assert stats["labelled_episodes"] == sum(sum(r["expert_success"]) for r in rollouts) >= 1, rollouts
    # close here (the untrained policy's hand is nowhere near a grasp) or else the planner, from a clean state
    assert {r for s in rollouts for r in s["expert_reasons"]} <= {"ok", "closed_here", "no_grasp", *FAILURE_REASONS}
    assert stats["closed_here"] == sum(r == "closed_here" for s in rollouts for r in s["expert_reasons"])
    labels = labelled_from(out)
    records = json.loads((out / "trajectories.json").read_text())["episodes"]
    for record in records:
        s = labels[str(record["episode_id"])]
        assert record["success"] and 0 <= s < record["length"] and record["env_kwargs"]["obj"]["object_id"] == "cube_0"
        state = TrajectoryStates(out).load_episode(record["episode_id"])["state"]
        # the expert starts from the state the policy reached: no jump in the arm across the takeover (the
        # untrained policy itself may jump: its first targets lie far from the rest pose)
        steps = np.abs(np.diff(state[:, :7], axis=0)).max(axis=1)
        assert steps[max(0, s - 1): s + 2].max() < 0.1, (s, steps[max(0, s - 1): s + 2])
    # resumed: nothing runs again; other settings into the same folder are refused
    assert collect_dagger(config) == out and json.loads((out / "stats.json").read_text())["labelled_episodes"] == stats["labelled_episodes"]
    with pytest.raises(UserError, match="other settings"):
        collect_dagger(DaggerConfig(checkpoint=checkpoint, demos=demos, out=out, rollouts=3, execute_steps=2, max_steps=24,
                                    workers=1, close_here=True))
    # demos + DAgger data train together, the DAgger windows from their first expert step
    from lego_min.policy.oracle import OracleFeatures

    joined = DaggerSource([OracleFeatures(TrajectoryStates(demos)), OracleFeatures(TrajectoryStates(out))], [{}, labels])
    dataset = WindowDataset(joined, history=4, chunk=3)
    n_demo = sum(r["length"] for r in json.loads((demos / "trajectories.json").read_text())["episodes"])
    assert len(dataset) == n_demo + sum(r["length"] - labels[str(r["episode_id"])] for r in records)


def test_the_near_expert_descends_from_where_the_hand_is_and_prefers_the_grasp_it_is_turned_to():
    from lego_min.experiments.dagger import nearest_grasps
    from lego_min.sim.demos import MIN_PREGRASP_DISTANCE, pregrasp_distance_from
    from lego_min.sim.grasps import Grasp

    down = np.array([0.0, 0.0, -1.0])
    top_down = Grasp(center=np.array([0.0, 0.0, 0.02]), closing=np.array([0.0, 1.0, 0.0]), approach=down, width=0.04)
    pose = top_down.matrix()
    assert pregrasp_distance_from([0.01, 0.0, 0.05], pose, 0.08) == pytest.approx(0.03)  # 3 cm above: descend 3 cm
    assert pregrasp_distance_from([0.0, 0.0, 0.30], pose, 0.08) == 0.08  # far above: a demo's pre-grasp
    assert pregrasp_distance_from([0.0, 0.0, 0.0], pose, 0.08) == MIN_PREGRASP_DISTANCE  # below the grasp

    turned = Grasp(center=np.array([0.0, 0.0, 0.02]), closing=np.array([1.0, 0.0, 0.0]), approach=down, width=0.04)
    flipped = Grasp(center=np.array([0.0, 0.0, 0.02]), closing=np.array([0.0, -1.0, 0.0]), approach=down, width=0.04)
    beside = Grasp(center=np.array([0.06, 0.0, 0.02]), closing=np.array([0.0, 1.0, 0.0]), approach=down, width=0.04)
    hand = top_down.matrix()
    hand[2, 3] = 0.05
    ordered = nearest_grasps([beside, turned, flipped], hand)
    assert ordered[0] is flipped  # the same jaw turned half a turn: no wrist turn at all
    assert ordered[-1] is turned  # a quarter turn of the wrist costs 7.9 cm, more than the 6 cm to `beside`


def test_rollouts_keep_to_the_resting_poses_the_toys_demos_lie_in(tmp_path):
    from lego_min.experiments.dagger import rollout_tasks

    def record(toy, pose):
        return {"toy_id": toy, "n_primitives": 1, "env_kwargs": {"obj": {"name": toy}},
                "reset_kwargs": {"seed": 0, "options": {"placement": {"x": 0, "y": 0, "yaw": 0, "pose_index": pose}}}}

    episodes = [record("toy_a", 2), record("toy_a", 0), record("toy_b", 1)]
    (tmp_path / "trajectories.json").write_text(json.dumps({"env_info": {}, "episodes": episodes}))
    tasks = rollout_tasks(DaggerConfig(checkpoint=tmp_path, demos=tmp_path, out=tmp_path / "out", rollouts=3))
    assert [(t["toy_id"], t["pose_indices"]) for t in tasks] == [("toy_a", [0, 2]), ("toy_b", [1]), ("toy_a", [0, 2])]
