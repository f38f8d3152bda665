"""TCP actions: the Panda's inverse kinematics in numpy and the hand-pose action mode built on it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lego_min.sim.panda import PANDA_JOINT_MAX, PANDA_JOINT_MIN, panda_ik, panda_tcp_pose, panda_tcp_poses
from lego_min.errors import UserError
from lego_min.policy import PolicyRunner, WindowDataset, synthetic_features, train
from lego_min.policy.checkpoint import load_policy
from lego_min.policy.hand_poses import REST_JOINTS, REST_QUATERNION, joints_to_tcp, tcp_to_joints
import lego_min.experiments  # noqa: E402,F401  (registers the ladder's hand-pose codecs: tcp, tcp-anchored, -true)
from helpers import tiny_train_config

REST = np.asarray(REST_JOINTS)


def test_batched_forward_kinematics_is_the_single_one():
    joints = REST + np.random.default_rng(0).normal(0, 0.4, (6, 7))
    np.testing.assert_allclose(panda_tcp_poses(joints), np.stack([panda_tcp_pose(q) for q in joints]), atol=1e-12)
    with pytest.raises(ValueError, match=r"\(N, 7\)"):  # a broken contract inside lego-min
        panda_tcp_poses(np.zeros(7))


def test_ik_reaches_a_pose_from_a_nearby_seed():
    rng = np.random.default_rng(1)
    for _ in range(20):
        goal = np.clip(REST + rng.normal(0, 0.4, 7), PANDA_JOINT_MIN, PANDA_JOINT_MAX)
        joints, position_error, angle_error = panda_ik(panda_tcp_pose(goal), goal + rng.normal(0, 0.1, 7))
        assert position_error < 5e-4 and angle_error < 5e-3
        np.testing.assert_allclose(panda_tcp_pose(joints)[:3, 3], panda_tcp_pose(goal)[:3, 3], atol=5e-4)
        assert np.all(joints >= PANDA_JOINT_MIN) and np.all(joints <= PANDA_JOINT_MAX)


def test_ik_reports_a_target_out_of_reach():
    far = panda_tcp_pose(REST)
    far[:3, 3] = (2.0, 0.0, 0.5)  # two metres out: the arm reaches about 0.85 m
    _, position_error, _ = panda_ik(far, REST)
    assert position_error > 0.5


def test_tcp_actions_round_trip_a_joint_path():
    """A smooth joint path -> hand poses -> joints again, IK seeded from the path's start like the runner."""
    steps = np.linspace(0, 1, 16)[:, None]
    goal = REST + np.array([0.3, 0.4, -0.2, 0.5, 0.1, -0.3, 0.6])
    path = np.concatenate([REST + (goal - REST) * steps, np.where(steps > 0.5, -1.0, 1.0)], axis=1).astype(np.float32)
    tcp = joints_to_tcp(path)
    assert tcp.shape == (16, 8)
    np.testing.assert_allclose(np.linalg.norm(tcp[:, 3:7], axis=1), 1.0, atol=1e-5)
    assert np.all(tcp[:, 3:7] @ REST_QUATERNION > 0)  # one sign: the rest pose's side
    np.testing.assert_allclose(tcp[:, :3], panda_tcp_poses(path[:, :7])[:, :3, 3], atol=1e-6)
    back = tcp_to_joints(tcp, REST)
    np.testing.assert_allclose(back[:, 7], path[:, 7])
    np.testing.assert_allclose(panda_tcp_poses(back[:, :7]), panda_tcp_poses(path[:, :7]), atol=2e-3)  # the same hand
    # the joints may differ along the arm's redundant direction (this path turns joints at will; the demos'
    # screw-motion paths come back within 0.033 rad, benchmarks/tcp_checks.py), but they move as smoothly as the path's own joints
    assert np.abs(np.diff(back[:, :7], axis=0)).max() < 2 * np.abs(np.diff(path[:, :7], axis=0)).max()
    assert joints_to_tcp(path[None]).shape == (1, 16, 8)
    with pytest.raises(ValueError, match="8 numbers"):  # a broken contract inside lego-min, not the user's input
        joints_to_tcp(np.zeros((3, 7)))
    with pytest.raises(ValueError, match=r"\(K, 8\)"):
        tcp_to_joints(np.zeros(8), REST)


def test_tcp_policy_trains_on_hand_poses_and_the_runner_returns_joint_targets(tmp_path):
    source = synthetic_features(n_episodes=2, length=12, feature_dim=16)
    dataset = WindowDataset(source, history=4, chunk=3, codec="tcp")
    joints = WindowDataset(source, history=4, chunk=3)
    np.testing.assert_allclose(dataset.targets([5]), joints_to_tcp(joints.targets([5])), atol=1e-6)
    checkpoint = train(tiny_train_config(tmp_path, action_mode="tcp"), source=source)
    model, _, normalizer = load_policy(checkpoint)
    assert normalizer.action_mode == "tcp"
    dataset.normalizer = normalizer
    runner = PolicyRunner(checkpoint, encoder=torch.nn.Identity())
    episode = source.load_episode(source.episode_ids[0])
    got = runner.act_features(episode["features"][0], episode["state"][0])
    with torch.no_grad():
        predicted = normalizer.denormalize_action(model(*(dataset.batch([0])[k] for k in ("vision", "state")))[0].numpy())
    assert got.shape == (3, 8)
    np.testing.assert_allclose(got, tcp_to_joints(predicted, episode["state"][0][:7]), atol=1e-5)


# ---- object-anchored hand poses (lego_min.experiments.anchor) ------------------------------------------------


def test_anchor_probe_recovers_a_linear_position_code():
    from lego_min.experiments.anchor import AnchorProbe, cross_fitted

    rng = np.random.default_rng(0)
    positions = rng.uniform(-0.2, 0.2, (80, 3))
    features = positions @ rng.normal(size=(3, 12)) + 0.001 * rng.normal(size=(80, 12))
    probe = AnchorProbe.fit(features, positions, ridge=1e-3)
    np.testing.assert_allclose(probe.predict(features[:5]), positions[:5], atol=0.005)
    again = AnchorProbe.from_dict(json.loads(json.dumps(probe.to_dict())))
    np.testing.assert_allclose(again.predict(features[0]), probe.predict(features[0]))
    held_out = cross_fitted(features, positions)
    assert np.abs(held_out - positions).max() < 0.02  # each fold predicted by a probe that never saw it
    with pytest.raises(UserError, match="matching"):
        AnchorProbe.fit(features[:3], positions[:2])
    with pytest.raises(UserError, match="at least 3 training demos"):
        cross_fitted(features[:2], positions[:2])


def test_anchored_dataset_is_relative_to_the_object():
    from lego_min.experiments.anchor import AnchoredCodec
    from lego_min.policy.anchored_actions import anchored_states

    source = synthetic_features(n_episodes=2, length=12, feature_dim=16)
    anchors = {e: np.array([0.5, 0.0, 0.1]) for e in source.episode_ids}
    codec = AnchoredCodec()
    codec.set_anchors(source, anchors)
    dataset = WindowDataset(source, history=4, chunk=3, codec=codec)
    plain = WindowDataset(source, history=4, chunk=3, codec="tcp")
    np.testing.assert_allclose(dataset.targets([5])[..., :3] + anchors[source.episode_ids[0]], plain.targets([5])[..., :3], atol=1e-5)
    np.testing.assert_allclose(dataset.targets([5])[..., 3:], plain.targets([5])[..., 3:])
    assert dataset.states.shape[1] == 11
    state = source.load_episode(source.episode_ids[0])["state"][:1]
    np.testing.assert_allclose(anchored_states(state, anchors[source.episode_ids[0]])[0, 8:],
                               panda_tcp_poses(state[:, :7])[0, :3, 3] - anchors[source.episode_ids[0]], atol=1e-6)
    with pytest.raises(UserError, match="anchor"):
        WindowDataset(source, history=4, chunk=3, codec="tcp-anchored")  # not fitted: no episode has an anchor


def test_anchored_policy_estimates_the_anchor_once_per_episode(tmp_path):
    from lego_min.experiments.anchor import AnchoredCodec
    from lego_min.policy.anchored_actions import shift_positions

    source = synthetic_features(n_episodes=6, length=12, feature_dim=16)
    checkpoint = train(tiny_train_config(tmp_path, action_mode="tcp-anchored", val_episodes=1), source=source)
    model, config, normalizer = load_policy(checkpoint)
    assert normalizer.action_mode == "tcp-anchored" and model.config.state_dim == 11
    assert config["action_codec"]["module"] == "lego_min.experiments.anchor"
    probe = AnchoredCodec.from_config(config).probe
    runner = PolicyRunner(checkpoint, encoder=torch.nn.Identity())
    assert runner.state_dim == 8
    episode = source.load_episode(source.episode_ids[0])
    got = runner.act_features(episode["features"][0], episode["state"][0])
    anchor = probe.predict(episode["features"][0].reshape(-1))
    np.testing.assert_allclose(runner.codec.anchor, anchor)
    codec = AnchoredCodec(probe)
    codec.set_anchors(source, {source.episode_ids[0]: anchor})
    dataset = WindowDataset(source, history=4, chunk=3, codec=codec, episode_ids=source.episode_ids[:1])
    dataset.normalizer = normalizer
    with torch.no_grad():
        predicted = normalizer.denormalize_action(model(*(dataset.batch([0])[k] for k in ("vision", "state")))[0].numpy())
    np.testing.assert_allclose(got, tcp_to_joints(shift_positions(predicted, anchor), episode["state"][0][:7]), atol=1e-4)
    runner.act_features(episode["features"][3], episode["state"][3])
    np.testing.assert_allclose(runner.codec.anchor, anchor)  # the first frame's estimate holds for the episode
    runner.reset()
    assert runner.codec.anchor is None


def test_the_true_anchor_is_the_object_the_oracle_encodes():
    from lego_min.experiments.anchor import TrueAnchoredCodec, oracle_com
    from lego_min.policy.actions import make_codec
    from lego_min.policy.oracle import encode_state_vector
    from lego_min.sim.env import ROBOT_BASE_XYZ

    values = np.array([0.031, -0.072, 0.043, 0.05, 0.06, 0.02, 0.3, 0.1])
    vision = encode_state_vector(values, 4)[None]  # one stand-in camera
    np.testing.assert_allclose(oracle_com(vision, 4), values[:3], atol=1e-6)
    codec = make_codec("tcp-anchored-true")
    codec = type(codec).from_config({"action_codec": json.loads(json.dumps(TrueAnchoredCodec(4).to_dict()))})
    assert codec.octaves == 4
    codec.start_episode()
    state = np.zeros(8, np.float32)
    policy_state = codec.policy_state(state, torch.as_tensor(vision))
    np.testing.assert_allclose(codec.anchor, values[:3] - np.asarray(ROBOT_BASE_XYZ), atol=1e-6)
    np.testing.assert_allclose(policy_state[8:], panda_tcp_poses(state[None, :7])[0, :3, 3] - codec.anchor, atol=1e-5)
