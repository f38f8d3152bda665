"""Issue 23 §3: the body's layout (state, action, closing numbers) travels from the demos to the checkpoint,
and training, the runner, the evaluation, the server and the client read it there, never from a Panda constant."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lego_min.errors import UserError
from lego_min.policy import PolicyRunner, WindowDataset, load_policy, train
from lego_min.policy.actions import make_codec
from lego_min.policy.data import InMemoryFeatures
from lego_min.sim.embodiment import INSPIRE_LEFT, PANDA

from helpers import make_tiny_checkpoint, tiny_train_config


def hand_features(n_episodes=3, length=16, feature_dim=16, seed=0) -> InMemoryFeatures:
    """Episodes in the Inspire hand's layout (6 base joints, 6 drives; 12 + 12), named as a hand cache names them."""
    rng = np.random.default_rng(seed)
    episodes = {}
    for e in range(n_episodes):
        goal = rng.uniform(-0.3, 0.3, 12).astype(np.float32)
        goal[6:] = -rng.uniform(0.5, 1.5, 6)  # the drives close: 0 open, negative closed
        path = np.linspace(0, 1, length + 1)[:, None] * goal[None]
        features = np.repeat((goal @ rng.normal(size=(12, feature_dim)))[None, None], length, 0).repeat(2, 1)
        episodes[f"hand_{e}"] = {"features": features.astype(np.float32), "state": path[:-1].astype(np.float32),
                                 "action": path[1:].astype(np.float32)}
    return InMemoryFeatures(episodes, meta={"embodiment": "inspire_left"})


def test_training_records_the_body_and_normalises_its_drives_by_their_range(tmp_path):
    source = hand_features()
    checkpoint = train(tiny_train_config(tmp_path / "absolute"), source=source)
    _, config, normalizer = load_policy(checkpoint)
    assert config["embodiment"] == "inspire_left" and config["policy"]["action_dim"] == 12
    actions = np.concatenate([source.load_episode(e)["action"] for e in source.episode_ids])
    drives = actions[:, 6:]
    np.testing.assert_allclose(normalizer.action_offset[6:], (drives.max(0) + drives.min(0)) / 2, atol=1e-6)
    np.testing.assert_allclose(normalizer.action_offset[:6], actions[:, :6].mean(0), atol=1e-6)  # mean/std for the base
    runner = PolicyRunner(checkpoint, encoder=torch.nn.Identity())
    assert runner.embodiment is INSPIRE_LEFT and runner.state_dim == 12
    episode = source.load_episode("hand_0")
    assert runner.act_features(episode["features"][0], episode["state"][0]).shape == (3, 12)
    with pytest.raises(UserError, match="6 base joint positions"):
        runner.act_features(episode["features"][1], np.zeros(8))  # a Panda's state is refused, by its units


def test_a_hand_delta_is_relative_on_the_base_only():
    codec = make_codec("delta", INSPIRE_LEFT)
    chunk = np.arange(24, dtype=np.float32).reshape(1, 2, 12)
    state = np.full((1, 12), 10.0, np.float32)
    delta = codec.targets(chunk, state)
    np.testing.assert_array_equal(delta[..., :6], chunk[..., :6] - 10)
    np.testing.assert_array_equal(delta[..., 6:], chunk[..., 6:])  # the drives stay absolute, like the Panda's gripper
    np.testing.assert_array_equal(codec.decode(delta[0], state[0]), chunk[0])
    panda = make_codec("delta")  # the Panda's: its 7 joints relative, the gripper absolute
    assert panda.body is PANDA and PANDA.arm_dims == tuple(range(7))
    with pytest.raises(UserError, match="written for the Panda"):
        import lego_min.experiments  # noqa: F401  registers the hand-pose codecs

        make_codec("tcp", INSPIRE_LEFT)


def test_states_that_do_not_fit_the_named_body_are_refused():
    source = hand_features()
    source.meta = {}  # a hand's 12-number episodes in a source that names no body, so the Panda's
    with pytest.raises(UserError, match="a panda has 8 and 8"):
        WindowDataset(source, 4, 3)


def test_a_demo_folder_names_its_body(tmp_path):
    from lego_min.sim.dataset import DemoDataset

    from helpers import write_demo_folder

    folder = write_demo_folder(tmp_path / "demos")
    assert DemoDataset(folder).embodiment == "panda"  # no trajectories.json: demos from before chapter 7b
    env_info = {"env_id": "LegoPick-v1", "env_kwargs": {"control_mode": "pd_joint_pos", "embodiment": "inspire_left"}}
    (folder / "trajectories.json").write_text(json.dumps({"env_info": env_info, "episodes": []}))
    assert DemoDataset(folder).embodiment == "inspire_left"


def test_the_server_and_client_speak_the_hand_state(tmp_path):
    from lego_min.deploy import wire
    from lego_min.deploy.client import PolicyClient
    from lego_min.deploy.server import PolicySession, server_metadata
    from lego_min.policy.runner import load_policy_runner

    checkpoint = make_tiny_checkpoint(tmp_path, body="inspire_left")
    runner = load_policy_runner(checkpoint)
    meta = server_metadata(runner, checkpoint, 4, None)
    assert (meta["embodiment"], meta["state_dim"], meta["action_dim"]) == ("inspire_left", 12, 12)
    assert wire.STATE_KEY in meta["observation_keys"] and wire.JOINTS_KEY not in meta["observation_keys"]
    size = meta["image_size"]
    rng = np.random.default_rng(0)
    obs = {wire.IMAGE_KEY.format(camera=c): rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for c in ("left", "right")}
    for c in ("left", "right"):
        obs[wire.MASK_KEY.format(camera=c)] = np.ones((size, size), bool)
    session = PolicySession(runner, 4)
    with pytest.raises(wire.WireError, match="observation/state: missing"):
        session.infer({**obs, wire.JOINTS_KEY: np.zeros(7, np.float32), wire.GRIPPER_KEY: np.zeros(1, np.float32)})
    with pytest.raises(wire.WireError, match="expected 12 floats"):
        session.infer({**obs, wire.STATE_KEY: np.zeros(8, np.float32)})
    reply = session.infer({**obs, wire.STATE_KEY: np.zeros(12, np.float32)})
    assert np.shape(reply["actions"]) == (8, 12) and np.shape(reply["action"]) == (12,)

    sent = []
    client = PolicyClient.__new__(PolicyClient)  # no socket: only what infer() puts in the message is checked
    client.metadata = meta
    client._request = lambda message, timeout: sent.append(message)
    client.infer({c: obs[wire.IMAGE_KEY.format(camera=c)] for c in ("left", "right")}, np.arange(12.0))
    assert wire.JOINTS_KEY not in sent[0] and np.array_equal(sent[0][wire.STATE_KEY], np.arange(12.0, dtype=np.float32))


@pytest.mark.sim
def test_a_hand_policy_is_evaluated_with_the_hand(tmp_path):
    """`lego-min eval` builds the scene with the checkpoint's body and sends its 12 numbers unsnapped."""
    from lego_min.cli import main

    checkpoint = make_tiny_checkpoint(tmp_path / "hand", body="inspire_left")
    out = tmp_path / "eval"
    argv = ["eval", "--checkpoint", str(checkpoint), "--objects", "061_foam_brick", "--episodes-per-object", "1",
            "--max-steps", "4", "--execute-steps", "2", "--out", str(out), "--record-per-object", "0"]
    assert main(argv) == 0
    (episode,) = json.loads((out / "eval_info.json").read_text())["per_episode"]
    assert episode["steps"] == 4 and not episode["success"]  # random weights do not grasp
