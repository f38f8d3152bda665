"""lego_min.policy: shapes, masking, the loss, windows, normalisation, training, checkpoints, the runner."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from lego_min.policy import (
    CheckpointMismatchError,
    LegoPolicy,
    Normalizer,
    PolicyConfig,
    PolicyRunner,
    TrainConfig,
    WindowDataset,
    chunked_l1_loss,
    from_delta,
    load_policy,
    policy_config_from_preset,
    synthetic_features,
    to_delta,
    train,
    warmup_cosine,
    window_indices,
)

from lego_min.errors import UserError
from lego_min.policy.train import windows_tensors

from helpers import TINY, tiny_train_config  # noqa: E402


@pytest.fixture(autouse=True)
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def losses(out: Path) -> list[float]:
    with open(out / "log.csv") as f:
        return [float(row["loss"]) for row in csv.DictReader(f)]


# --- model ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("causal", [False, True])
def test_policy_maps_history_to_chunk(causal):
    config = PolicyConfig(**{**TINY.__dict__, "causal": causal})
    model = LegoPolicy(config)
    out = model(torch.randn(5, 4, 2, 16), torch.randn(5, 4, 8))
    assert out.shape == (5, 3, 8)
    assert torch.isfinite(out).all()


def test_policy_rejects_wrong_shapes_with_a_clear_message():
    model = LegoPolicy(TINY)
    with pytest.raises(ValueError, match=r"\(B, C, 2, 16\)"):
        model(torch.randn(2, 4, 2, 15), torch.randn(2, 4, 8))
    with pytest.raises(ValueError, match="state"):
        model(torch.randn(2, 4, 2, 16), torch.randn(2, 5, 8))


def test_policy_reads_only_its_history_and_the_last_token_sees_every_step():
    model = LegoPolicy(TINY).eval()
    vision, state = torch.randn(1, 4, 2, 16), torch.randn(1, 4, 8)
    base = model(vision, state)
    changed = vision.clone()
    changed[0, 0] = torch.randn(2, 16)  # the oldest step of the history
    assert not torch.allclose(model(changed, state), base)


def test_vit_b_preset_has_the_papers_size():
    config = policy_config_from_preset("vit-b", feature_dim=192)
    from lego_min.policy.model import Block

    assert (config.width, config.depth, config.heads) == (768, 12, 12)
    blocks = config.depth * sum(p.numel() for p in Block(config).parameters())  # one block, not 86M weights
    assert 84e6 < blocks < 86e6  # 12 ViT-B blocks, 7.08M each (paper: 86M)


def test_policy_from_tokens_uses_trained_attention_pools():
    pytest.importorskip("lego_min.vision")
    config = PolicyConfig(**{**TINY.__dict__, "input_kind": "tokens"})
    model = LegoPolicy(config)
    assert len(model.pools) == 2  # one per camera
    out = model(torch.randn(3, 4, 2, 5, 16), torch.randn(3, 4, 8))
    assert out.shape == (3, 3, 8)
    out.abs().sum().backward()
    assert model.pools[0].query.grad is not None and model.pools[0].query.grad.abs().sum() > 0
    shared = LegoPolicy(PolicyConfig(**{**config.__dict__, "attn_pool_per_camera": False}))
    assert len(shared.pools) == 1


# --- loss and windows ------------------------------------------------------------------------------------


def test_chunked_l1_loss_on_a_hand_computed_case():
    pred = torch.tensor([[[1.0, 2.0], [3.0, 4.0], [9.0, 9.0]]])  # (B=1, K=3, A=2)
    target = torch.tensor([[[0.0, 0.0], [3.0, 2.0], [0.0, 0.0]]])
    mask = torch.tensor([[True, True, False]])
    # valid errors: |1|+|2|+|0|+|2| = 5 over 2 steps x 2 dims
    assert chunked_l1_loss(pred, target, mask).item() == pytest.approx(5 / 4)
    # masked steps do not count, whatever they hold
    pred[0, 2] = 1000.0
    assert chunked_l1_loss(pred, target, mask).item() == pytest.approx(5 / 4)
    assert chunked_l1_loss(pred, target, torch.ones(1, 3, dtype=torch.bool)).item() == pytest.approx(
        (5 + 2000 - 0) / 6
    )


def test_window_indices_pad_the_start_and_repeat_the_end():
    history, chunk, valid = window_indices(length=5, t=1, history=4, chunk=3)
    assert history.tolist() == [0, 0, 0, 1]
    assert chunk.tolist() == [1, 2, 3] and valid.all()
    history, chunk, valid = window_indices(length=5, t=4, history=4, chunk=3)
    assert history.tolist() == [1, 2, 3, 4]
    assert chunk.tolist() == [4, 4, 4]
    assert valid.tolist() == [True, False, False]
    with pytest.raises(IndexError):
        window_indices(length=5, t=5, history=4, chunk=3)


def test_window_dataset_batches_follow_the_episode():
    source = synthetic_features(n_episodes=2, length=12, feature_dim=16)
    dataset = WindowDataset(source, history=4, chunk=3)
    lengths = [len(source.load_episode(e)["state"]) for e in source.episode_ids]
    assert len(dataset) == sum(lengths)
    dataset.fit_normalizer()
    first = source.load_episode(source.episode_ids[0])
    batch = dataset.batch([0, lengths[0] - 1])
    assert batch["vision"].shape == (2, 4, 2, 16) and batch["state"].shape == (2, 4, 8)
    assert batch["action"].shape == (2, 3, 8) and batch["mask"].shape == (2, 3)
    np.testing.assert_allclose(batch["vision"][0, 0], first["features"][0])  # start padded with frame 0
    np.testing.assert_allclose(batch["vision"][0, -1], first["features"][0])
    assert batch["mask"][1].tolist() == [True, False, False]  # last step of episode 0: chunk runs past its end
    end = dataset.normalizer.denormalize_action(batch["action"][1].numpy())
    np.testing.assert_allclose(end, np.repeat(first["action"][-1:], 3, axis=0), atol=1e-5)


# --- normalisation --------------------------------------------------------------------------------------


def test_normalizer_mean_std_on_joints_minmax_on_gripper():
    rng = np.random.default_rng(0)
    states = rng.normal(1.0, 2.0, size=(1000, 8)).astype(np.float32)
    states[:, 7] = rng.choice([0.0, 0.08], size=1000)
    states[:, 6] = 0.5  # a joint that never moves
    norm = Normalizer.fit(states, states)
    z = norm.normalize_state(states)
    np.testing.assert_allclose(z[:, :6].mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(z[:, :6].std(0), 1, atol=1e-4)
    assert z[:, 7].min() == pytest.approx(-1) and z[:, 7].max() == pytest.approx(1)
    assert np.isfinite(z[:, 6]).all() and np.abs(z[:, 6]).max() < 1e-3
    np.testing.assert_allclose(norm.denormalize_action(norm.normalize_action(states)), states, atol=1e-5)
    again = Normalizer.from_dict(json.loads(json.dumps(norm.to_dict())))
    np.testing.assert_array_equal(again.state_scale, norm.state_scale)


def test_delta_actions_keep_the_gripper_absolute_and_invert():
    actions = np.arange(2 * 8, dtype=np.float32).reshape(2, 8)
    state = np.full(8, 10.0, dtype=np.float32)
    delta = to_delta(actions, state)
    np.testing.assert_allclose(delta[:, :7], actions[:, :7] - 10)
    np.testing.assert_allclose(delta[:, 7], actions[:, 7])
    np.testing.assert_allclose(from_delta(delta, state), actions)


def test_warmup_then_cosine_schedule():
    assert warmup_cosine(0, 100, 10) == pytest.approx(0.1)
    assert warmup_cosine(9, 100, 10) == pytest.approx(1.0)
    assert warmup_cosine(55, 100, 10) == pytest.approx(0.5)
    assert warmup_cosine(100, 100, 10) == pytest.approx(0.0)
    assert warmup_cosine(100, 100, 10, min_ratio=0.1) == pytest.approx(0.1)


# --- training, checkpoints -------------------------------------------------------------------------------


def test_tiny_dataset_overfits_tenfold(tmp_path):
    source = synthetic_features(n_episodes=2, length=24, feature_dim=32)
    policy = PolicyConfig(width=64, depth=2, heads=2, history=4, chunk=4)
    train(tiny_train_config(tmp_path, steps=300, lr=2e-3, policy=policy), source=source)
    curve = losses(tmp_path)
    assert len(curve) == 300
    assert np.mean(curve[-10:]) < np.mean(curve[:5]) / 10
    assert (tmp_path / "loss.png").stat().st_size > 0


def test_history_noise_perturbs_the_past_states_only():
    from lego_min.policy.train import noisy_history

    torch.manual_seed(0)
    state = torch.zeros(5, 4, 8)
    noisy = noisy_history(state, 0.5)
    assert torch.equal(noisy[:, -1], state[:, -1])  # the current step stays what the robot reports
    assert noisy[:, :-1].abs().min() > 0 and 0.3 < noisy[:, :-1].std().item() < 0.7
    assert torch.equal(state, torch.zeros(5, 4, 8))  # the batch itself is left alone


@pytest.mark.parametrize("noise", [dict(history_noise=0.2), dict(state_noise=0.05)])
def test_a_noise_option_changes_training_and_stays_seeded(tmp_path, noise):
    source = synthetic_features(n_episodes=3, length=16, feature_dim=16)
    train(tiny_train_config(tmp_path / "plain"), source=source)
    train(tiny_train_config(tmp_path / "a", **noise), source=source)
    train(tiny_train_config(tmp_path / "b", **noise), source=source)
    assert losses(tmp_path / "a") == losses(tmp_path / "b")
    assert losses(tmp_path / "a") != losses(tmp_path / "plain")


def test_state_noise_is_radians_on_the_joints_of_every_step():
    from lego_min.policy.normalize import Normalizer
    from lego_min.policy.train import joint_noise_std, noisy_joints
    from lego_min.sim.embodiment import PANDA

    scale = np.array([0.5, 1, 2, 1, 1, 1, 1, 0.04, 3.0], np.float32)  # 7 joints, the gripper, one codec-appended number
    normalizer = Normalizer(np.zeros(9, np.float32), scale, np.zeros(8, np.float32), np.ones(8, np.float32))
    std = joint_noise_std(normalizer, PANDA, 0.005)
    assert torch.allclose(std[:7], torch.tensor(0.005 / scale[:7]))  # radians converted into normalised units
    assert std[7] == 0 and std[8] == 0  # neither the gripper's opening nor an appended number

    torch.manual_seed(0)
    state = torch.zeros(4000, 3, 9)
    noisy = noisy_joints(state, std)
    assert (noisy[:, -1, :7] != 0).all()  # the current step too: it is what the robot reports, noise and all
    assert torch.equal(noisy[..., 7:], state[..., 7:])
    measured = (noisy[..., :7] * torch.tensor(scale[:7])).std().item()  # back in radians
    assert 0.0045 < measured < 0.0055
    assert torch.equal(state, torch.zeros(4000, 3, 9))  # the batch itself is left alone


def test_a_negative_state_noise_is_refused(tmp_path):
    source = synthetic_features(n_episodes=3, length=16, feature_dim=16)
    with pytest.raises(UserError, match="--state-noise"):
        train(tiny_train_config(tmp_path / "negative", state_noise=-0.1), source=source)
    assert not (tmp_path / "negative").exists()


def test_windows_on_device_draws_the_same_batches(tmp_path):
    # the GPU option only moves where the windows live: the run must be the one without it, loss for loss
    source = synthetic_features(n_episodes=3, length=16, feature_dim=16)
    train(tiny_train_config(tmp_path / "gathered"), source=source)
    train(tiny_train_config(tmp_path / "resident", windows_on_device=True), source=source)
    assert losses(tmp_path / "resident") == losses(tmp_path / "gathered")
    dataset = WindowDataset(source, 4, 4, episode_ids=source.episode_ids)
    dataset.fit_normalizer()
    resident = windows_tensors(dataset, "cpu", chunk=5)  # several chunks, glued back in index order
    picked = np.array([7, 0, len(dataset) - 1])
    for key, value in dataset.batch(picked).items():
        assert torch.equal(resident[key][torch.from_numpy(picked)], value)


def test_same_seed_same_losses_other_seed_other_losses(tmp_path):
    source = synthetic_features(n_episodes=3, length=16, feature_dim=16)
    train(tiny_train_config(tmp_path / "a", seed=1), source=source)
    train(tiny_train_config(tmp_path / "b", seed=1), source=source)
    train(tiny_train_config(tmp_path / "c", seed=2), source=source)
    assert losses(tmp_path / "a") == losses(tmp_path / "b")
    assert losses(tmp_path / "a") != losses(tmp_path / "c")


def test_checkpoint_has_lerobot_files_and_loads(tmp_path):
    source = synthetic_features(n_episodes=3, length=16, feature_dim=16)
    checkpoint = train(tiny_train_config(tmp_path), source=source)
    for name in ("config.json", "model.safetensors", "normalization.json", "training_state.pt"):
        assert (checkpoint / name).exists(), name
    assert (tmp_path / "checkpoints" / "last").resolve() == checkpoint.resolve()
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["policy"]["feature_dim"] == 16 and config["train"]["lr"] == 5e-4
    assert config["features"]["cameras"] == ["left", "right"]
    model, _, normalizer = load_policy(checkpoint)
    assert isinstance(model, LegoPolicy) and normalizer.action_mode == "absolute"
    with pytest.raises(FileExistsError, match="--resume"):
        train(tiny_train_config(tmp_path), source=source)


def test_resume_continues_exactly_where_the_run_stopped(tmp_path):
    source = synthetic_features(n_episodes=3, length=16, feature_dim=16)
    train(tiny_train_config(tmp_path / "full", save_every=15), source=source)
    half = tmp_path / "full" / "checkpoints" / "000015"
    assert half.exists()
    train(tiny_train_config(tmp_path / "resumed", resume_from=half), source=source)
    full, resumed = losses(tmp_path / "full"), losses(tmp_path / "resumed")
    assert len(resumed) == 30
    np.testing.assert_allclose(resumed, full, rtol=1e-6)
    # a run stopped by its clock (--stop-after-s; loading alone outlasts 1 ms) saves the step it stopped at,
    # and --resume finishes it as if it had never stopped
    stopped = train(tiny_train_config(tmp_path / "stopped", stop_after_s=1e-3), source=source)
    assert int(stopped.name) == 1
    train(tiny_train_config(tmp_path / "stopped", resume=True), source=source)
    np.testing.assert_allclose(losses(tmp_path / "stopped"), full, rtol=1e-6)
    # --resume continues <out>/checkpoints/last: at the last step already, it only re-saves
    train(tiny_train_config(tmp_path / "resumed", resume=True), source=source)
    assert len(losses(tmp_path / "resumed")) == 30
    with pytest.raises(ValueError, match="beyond --steps 10"):
        train(tiny_train_config(tmp_path / "resumed", resume=True, steps=10), source=source)


def test_mismatched_checkpoints_name_what_differs(tmp_path):
    source = synthetic_features(n_episodes=2, length=16, feature_dim=16)
    checkpoint = train(tiny_train_config(tmp_path / "run"), source=source)
    with pytest.raises(CheckpointMismatchError, match="feature_dim=16.*feature_dim=32"):
        load_policy(checkpoint, feature_dim=32)
    with pytest.raises(CheckpointMismatchError, match="width"):
        train(tiny_train_config(tmp_path / "run", resume=True, policy=PolicyConfig(**{**TINY.__dict__, "width": 64})), source=source)

    weights = load_file(str(checkpoint / "model.safetensors"))
    del weights["head.bias"]
    save_file(weights, str(checkpoint / "model.safetensors"))
    with pytest.raises(CheckpointMismatchError, match=r"missing keys \['head.bias'\]"):
        load_policy(checkpoint)

    config = json.loads((checkpoint / "config.json").read_text())
    config["policy"]["chunk"] = 5
    (checkpoint / "config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointMismatchError, match=r"head.weight: \(24, 32\) in checkpoint vs \(40, 32\)"):
        load_policy(checkpoint)
    config["policy"]["n_experts"] = 3
    (checkpoint / "config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointMismatchError, match="n_experts"):
        load_policy(checkpoint)
    with pytest.raises(FileNotFoundError, match="not a policy checkpoint"):
        load_policy(tmp_path)


def test_a_checkpoint_told_it_reads_other_features_than_it_was_trained_on_is_refused(tmp_path):
    """Issue 40 §4: a DetPool policy whose config.json was edited to `cls` ran on CLS features and wrote a table."""
    from helpers import make_tiny_checkpoint

    checkpoint = make_tiny_checkpoint(tmp_path / "run")
    cache = tmp_path / "demos" / "features" / "detpool-0123456789abcdef"  # where training read its features
    cache.mkdir(parents=True)
    spec = {"pooling": "detpool", "patch_threshold": 0.1, "image_size": 64, "cameras": ["left", "right"], "mask_source": "gt"}
    (cache / "meta.json").write_text(json.dumps({"spec": spec}))
    config = json.loads((checkpoint / "config.json").read_text())
    config["features"] |= {**spec, "cache": str(cache)}
    (checkpoint / "config.json").write_text(json.dumps(config))
    PolicyRunner(checkpoint)  # as trained: it loads
    for edit, expect in (({"pooling": "cls"}, "says pooling 'cls', but the policy was trained on the 'detpool' features"),
                         ({"mask_source": "box"}, "mask_source 'box' \\(trained on 'gt'\\)")):
        (checkpoint / "config.json").write_text(json.dumps({**config, "features": {**config["features"], **edit}}))
        with pytest.raises(CheckpointMismatchError, match=expect):
            PolicyRunner(checkpoint)
    (cache / "meta.json").unlink()  # a package on another machine: its cache stayed behind, the name still speaks
    (checkpoint / "config.json").write_text(json.dumps({**config, "features": {**config["features"], "pooling": "mean"}}))
    with pytest.raises(CheckpointMismatchError, match="trained on the 'detpool' features"):
        PolicyRunner(checkpoint)


# --- runner ----------------------------------------------------------------------------------------------


def test_runner_pads_history_like_training_windows(tmp_path):
    source = synthetic_features(n_episodes=2, length=12, feature_dim=16)
    checkpoint = train(tiny_train_config(tmp_path, action_mode="delta"), source=source)
    model, _, normalizer = load_policy(checkpoint)
    dataset = WindowDataset(source, history=4, chunk=3, codec="delta")
    dataset.normalizer = normalizer
    runner = PolicyRunner(checkpoint, encoder=torch.nn.Identity())  # features are given, the encoder is unused
    episode = source.load_episode(source.episode_ids[0])
    for t in range(6):  # the first steps are padded, later ones slide the window
        got = runner.act_features(episode["features"][t], episode["state"][t])
        with torch.no_grad():
            batch = dataset.batch([t])
            expected = normalizer.denormalize_action(model(batch["vision"], batch["state"])[0].numpy())
        expected = from_delta(expected, episode["state"][t])  # delta chunk -> absolute
        assert got.shape == (3, 8)
        np.testing.assert_allclose(got, expected, atol=1e-5)
    runner.reset()
    np.testing.assert_allclose(
        runner.act_features(episode["features"][5], episode["state"][5]),
        PolicyRunner(checkpoint, encoder=torch.nn.Identity()).act_features(episode["features"][5], episode["state"][5]),
    )
    with pytest.raises(ValueError, match="state must be"):
        runner.act_features(episode["features"][0], np.zeros(7))


def test_runner_refuses_a_checkpoint_without_an_encoder(tmp_path):
    checkpoint = train(tiny_train_config(tmp_path), source=synthetic_features(n_episodes=2, length=12, feature_dim=16))
    with pytest.raises(ValueError, match="encoder"):
        PolicyRunner(checkpoint)


# --- with the real vision pipeline: feature cache -> training -> runner on images ------------------------------


class FramesDataset:
    """A demo dataset held in memory (DemoDataset's `records` + `load_episode`): synthetic table-top frames
    from lego_min.vision.synthetic and the joint trajectories of synthetic_features."""

    def __init__(self, root: Path, n_episodes: int = 2, length: int = 8, size: int = 32):
        from lego_min.vision.synthetic import synthetic_scene

        self.dataset_dir, self.image_size = root, size
        trajectories = synthetic_features(n_episodes=n_episodes, length=length, feature_dim=4)
        self.records, self.episodes = [], {}
        for i, eid in enumerate(trajectories.episode_ids):
            ep = trajectories.load_episode(eid)
            T = len(ep["state"])
            scenes = {cam: synthetic_scene(10 * i + c, size) for c, cam in enumerate(("left", "right"))}
            self.episodes[i] = {
                "rgb": {cam: np.repeat(rgb[None], T, axis=0) for cam, (rgb, _) in scenes.items()},
                "mask": {cam: np.repeat(mask[None], T, axis=0) for cam, (_, mask) in scenes.items()},
                "state": ep["state"],
                "action": ep["action"],
            }
            self.records.append({"episode_id": i, "toy_id": f"toy_{i}", "length": T})

    def load_episode(self, episode_id):
        return self.episodes[int(episode_id)]


@pytest.mark.parametrize("pooling", ["detpool", "attn"])
def test_trains_from_a_feature_cache_and_acts_on_images(tmp_path, pooling):
    vision = pytest.importorskip("lego_min.vision")
    torch.manual_seed(0)
    vit = vision.ViT(vision.ViTConfig(image_size=32, patch_size=16, width=64, depth=1, heads=1))
    torch.save(vit.state_dict(), tmp_path / "vit.pth")
    dataset = FramesDataset(tmp_path / "demos")
    cache = vision.build_feature_cache(dataset, tmp_path / "vit.pth", pooling=pooling, progress=False)

    policy = PolicyConfig(width=32, depth=1, heads=2, history=4, chunk=3)
    checkpoint = train(tiny_train_config(tmp_path / "policy", features=cache.path, steps=5, policy=policy))
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["features"]["pooling"] == pooling and config["features"]["encoder_checkpoint"].endswith("vit.pth")
    assert config["policy"]["input_kind"] == ("tokens" if pooling == "attn" else "features")
    assert config["policy"]["feature_dim"] == 64

    runner = PolicyRunner(checkpoint)  # rebuilds the frozen encoder from config.json
    episode = dataset.load_episode(0)
    rgb = {cam: frames[0] for cam, frames in episode["rgb"].items()}
    mask = {cam: frames[0] for cam, frames in episode["mask"].items()}
    chunk = runner.act(rgb, mask, episode["state"][0])
    assert chunk.shape == (3, 8) and np.isfinite(chunk).all()
    # the same step through the cached features gives the same chunk: runner and training agree
    cached = cache.load_episode(0)[("tokens" if pooling == "attn" else "features")][0]
    runner.reset()
    np.testing.assert_allclose(runner.act_features(cached.astype(np.float32), episode["state"][0]), chunk, atol=2e-2)
    with pytest.raises(KeyError, match="right"):
        runner.act({"left": rgb["left"]}, mask, episode["state"][0])

    other = vision.VisionEncoder(vision.ViT(vision.ViTConfig(image_size=32, patch_size=16, width=64, depth=1, heads=1)))
    with pytest.raises(CheckpointMismatchError, match="weights differ"):
        PolicyRunner(checkpoint, encoder=other)
    if pooling == "detpool":  # same weights, other pooling: the features would not be the trained ones
        same_weights = vision.VisionEncoder(vision.load_encoder(tmp_path / "vit.pth")[0], pooling="mean")
        with pytest.raises(CheckpointMismatchError, match="pools with 'mean'"):
            PolicyRunner(checkpoint, encoder=same_weights)


def test_held_out_episodes_are_logged_and_never_trained_on(tmp_path):
    source = synthetic_features(n_episodes=4, length=16, feature_dim=16)
    train(tiny_train_config(tmp_path, val_episodes=1, eval_every=10), source=source)
    with open(tmp_path / "log.csv") as f:
        rows = list(csv.DictReader(f))
    evaluated = [int(r["step"]) for r in rows if r["val_loss"]]
    assert evaluated == [10, 20, 30] and all(float(r["val_loss"]) > 0 for r in rows if r["val_loss"])
    config = json.loads((tmp_path / "checkpoints" / "last" / "config.json").read_text())
    assert config["train"]["val_episodes"] == 1
    normalizer = load_policy(tmp_path / "checkpoints" / "last")[2]
    trained = WindowDataset(source, 4, 3, episode_ids=source.episode_ids[:-1]).fit_normalizer()
    np.testing.assert_allclose(normalizer.state_offset, trained.state_offset)  # statistics without the held-out one
    with pytest.raises(ValueError, match="val_episodes"):
        train(tiny_train_config(tmp_path / "bad", val_episodes=4), source=source)


@pytest.mark.slow
def test_torchrun_ddp_keeps_ranks_in_step_and_only_rank0_writes(tmp_path):
    """Two CPU processes (Gloo) share each batch; the averaged gradients keep their weights identical."""
    script = Path(__file__).with_name("_ddp_train.py")
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29533",
               str(script), str(tmp_path)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300,
                            env=dict(os.environ, OMP_NUM_THREADS="1"), cwd=Path(__file__).parents[1])
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    assert (tmp_path / "rank0.sha").read_text() == (tmp_path / "rank1.sha").read_text()
    log = (tmp_path / "policy" / "log.csv").read_text().splitlines()
    assert len(log) == 1 + 6  # one row per step, written once (by rank 0)
    assert sorted(p.name for p in (tmp_path / "policy" / "checkpoints").iterdir()) == ["000006", "last"]
    assert result.stdout.count("training LegoPolicy") == 1 and "2 processes" in result.stdout


def test_overwrite_deletes_the_old_checkpoints_only_after_every_check_passed(tmp_path):
    """Issue 10: `--lr -1 --overwrite` used to delete the existing checkpoints before refusing the option."""
    source = synthetic_features(n_episodes=2, length=16, feature_dim=16)
    train(tiny_train_config(tmp_path, save_every=10), source=source)
    before = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert len(before) >= 3
    for bad, message in ((dict(lr=-1.0), "--lr must be positive"), (dict(grad_clip=0.0), "--grad-clip"),
                         (dict(val_features=tmp_path / "no_such_cache"), "no_such_cache")):
        with pytest.raises((ValueError, FileNotFoundError), match=message):
            train(tiny_train_config(tmp_path, overwrite=True, **bad), source=source)
        assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == before  # nothing lost
    train(tiny_train_config(tmp_path, overwrite=True, steps=5), source=source)  # a good overwrite replaces them
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["000005", "last"]


def test_episodes_every_trains_on_a_subset_of_the_demos(tmp_path):
    source = synthetic_features(n_episodes=4, length=16, feature_dim=16)
    train(tiny_train_config(tmp_path / "half", episodes_every=2, steps=2), source=source)
    config = json.loads((tmp_path / "half" / "checkpoints" / "last" / "config.json").read_text())
    assert config["train"]["episodes_every"] == 2
    from lego_min.policy.train import every_nth_episode

    assert every_nth_episode(["0", "1", "2", "3", "10", "11"], 2) == ["0", "2", "10"]  # toy i's first demo: 2i
    assert every_nth_episode(["a", "b", "c"], 2) == ["a", "c"]
    with pytest.raises(ValueError, match="--episodes-every"):
        train(tiny_train_config(tmp_path / "bad", episodes_every=0), source=source)


def test_a_second_train_into_a_folder_being_trained_is_refused_and_deletes_nothing(tmp_path):
    """Issue 40 §1: two `lego-min train` on one --out both ran and mixed their checkpoints; `--overwrite`
    deleted the first run's while it was still training."""
    import multiprocessing as mp

    from lego_min.errors import FolderBusyError
    from lego_min.locks import FolderLock

    source = synthetic_features(n_episodes=2, length=16, feature_dim=16)
    train(tiny_train_config(tmp_path, save_every=10), source=source)
    before = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    started, release = mp.get_context("fork").Event(), mp.get_context("fork").Event()

    def hold() -> None:  # another process in the middle of its run: it holds the folder's lock
        with FolderLock(tmp_path, "lego-min train"):
            started.set()
            release.wait(30)

    holder = mp.get_context("fork").Process(target=hold)
    holder.start()
    try:
        assert started.wait(30)
        for extra in ({}, {"overwrite": True}, {"resume": True}):
            with pytest.raises(FolderBusyError, match=r"is being written by pid \d+"):
                train(tiny_train_config(tmp_path, **extra), source=source)
            assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == before  # nothing removed
    finally:
        release.set()
        holder.join(30)
    train(tiny_train_config(tmp_path, overwrite=True, steps=5), source=source)  # free again: the overwrite runs
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["000005", "last"]
