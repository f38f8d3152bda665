"""lego_min.vision: patch masks, DetPool invariance, checkpoint loading, MAE pretraining, feature cache."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lego_min.vision import (
    AttentionPool,
    BoxPromptMask,
    FeatureCache,
    NoisyBoxMask,
    ViT,
    ViTConfig,
    VisionEncoder,
    box_from_mask,
    box_iou,
    build_feature_cache,
    detpool_attention_mask,
    interpolate_pos_embed,
    load_encoder,
    load_pretrained,
    object_patches,
    patch_mask_from_pixels,
    perturb_box_to_iou,
)
from lego_min.vision.masks import mask_source_from_name
from lego_min.vision.synthetic import synthetic_batch
from helpers import write_demo_folder

torch.set_num_threads(1)
SMALL = ViTConfig(image_size=64, patch_size=16, width=64, depth=2, heads=2)  # 4x4 patches: fast


def pixels_of(patch_mask: np.ndarray, grid: int, patch: int) -> np.ndarray:
    """(B, N) patch mask -> (B, H, W) pixel mask of the patches' pixels."""
    m = patch_mask.reshape(len(patch_mask), grid, grid)
    return np.repeat(np.repeat(m, patch, axis=1), patch, axis=2)


# ------------------------------------------------------------------------------------------ patch masks
def test_patch_threshold_counts_pixels():
    mask = np.zeros((1, 32, 32), bool)
    mask[0, :16, :2] = True  # 32 of 256 pixels (12.5%) in patch 0
    mask[0, 16, 16] = True  # one pixel in patch 3
    assert patch_mask_from_pixels(mask, 16, threshold=0.1).tolist() == [[True, False, False, False]]
    assert patch_mask_from_pixels(mask, 16, threshold=0.2).tolist() == [[False, False, False, False]]
    assert patch_mask_from_pixels(mask, 16, threshold=0.0).tolist() == [[True, False, False, True]]  # any pixel
    mask[0, :16, 2] = True  # 48 pixels = 0.1875 exactly reaches 0.1875
    assert patch_mask_from_pixels(mask, 16, threshold=48 / 256).tolist()[0][0]
    with pytest.raises(ValueError, match="multiple of patch_size"):
        patch_mask_from_pixels(np.zeros((1, 30, 32), bool), 16)


def test_object_patches_fallbacks():
    masks = np.zeros((3, 32, 32), bool)
    masks[0, 20:22, 3:5] = True  # 4 pixels: under the threshold -> its largest patch (patch 2)
    masks[1, 0:16, 0:16] = True
    patch_mask, visible = object_patches(masks, 16, 0.1)
    assert patch_mask.tolist() == [[False, False, True, False], [True, False, False, False], [False] * 4]
    assert visible.tolist() == [True, True, False]


def test_detpool_attention_mask_structure():
    patch_mask = torch.tensor([[True, False, True, False], [False] * 4, [True] * 4])
    allowed = detpool_attention_mask(patch_mask)[:, 0]
    assert allowed.shape == (3, 5, 5)
    assert allowed.any(dim=-1).all(), "a fully masked row makes softmax NaN"
    assert allowed.diagonal(dim1=1, dim2=2).all()
    side = torch.cat([torch.ones(3, 1, dtype=torch.bool), patch_mask], dim=1)
    for b in range(3):
        for i in range(5):
            for j in range(5):
                assert allowed[b, i, j] == (side[b, i] == side[b, j])


# ------------------------------------------------------------------------------------------ DetPool
@pytest.fixture(scope="module")
def vit():
    torch.manual_seed(0)
    return ViT(ViTConfig()).eval()


@pytest.fixture(scope="module")
def scenes():
    return synthetic_batch(3, 128, seed=1)


def outside_changed(images, masks, threshold, seed=0):
    """Copy of images with every pixel outside the object's patches replaced by noise."""
    patch_mask, _ = object_patches(masks, 16, threshold)
    keep = pixels_of(patch_mask.numpy(), 8, 16)
    changed = images.copy()
    noise = np.random.default_rng(seed).integers(0, 256, images.shape, dtype=np.uint8)
    changed[~keep] = noise[~keep]
    assert (changed != images).any()
    return changed


@pytest.mark.parametrize("pooling", ["detpool", "mean", "cls", "attn"])
def test_invariance_outside_object_patches(vit, scenes, pooling):
    images, masks = scenes
    encoder = VisionEncoder(vit, pooling).eval()
    with torch.no_grad():
        before = encoder(images, masks)
        after = encoder(outside_changed(images, masks, encoder.patch_threshold), masks)
    change = (before - after).abs().max().item()
    if pooling == "detpool":
        assert change < 1e-5, "DetPool must ignore everything outside the object's patches"
    else:
        assert change > 1e-2, f"{pooling} pooling sees the whole scene, so its feature should change"


def test_detpool_empty_mask_gives_zeros_not_nan(vit, scenes):
    images, masks = scenes
    masks = masks.copy()
    masks[1] = False
    encoder = VisionEncoder(vit, "detpool").eval()
    with torch.no_grad():
        out = encoder.encode(images, masks)
        alone = encoder(images[:1], masks[:1])
    assert torch.isfinite(out.features).all()
    assert out.visible.tolist() == [True, False, True]
    assert torch.equal(out.features[1], torch.zeros(vit.config.width))
    assert (out.features[0] - alone[0]).abs().max() < 1e-5, "frames in a batch must not affect each other"
    with pytest.raises(ValueError, match="needs the target object's masks"):
        encoder(images)


def test_attention_pool_trains_and_respects_key_mask():
    torch.manual_seed(0)
    pool = AttentionPool(64, heads=2)
    tokens = torch.randn(2, 5, 64, requires_grad=True)
    out = pool(tokens)
    out.sum().backward()
    assert out.shape == (2, 64) and pool.query.grad is not None
    key_mask = torch.tensor([[True, True, False, False, False]] * 2)
    changed = tokens.detach().clone()
    changed[:, 2:] += 5
    assert torch.allclose(pool(tokens.detach(), key_mask), pool(changed, key_mask), atol=1e-6)


@pytest.mark.parametrize("heads", [1, 4])
def test_attention_pool_matches_textbook_attention(heads):
    torch.manual_seed(heads)
    pool = AttentionPool(64, heads=heads)
    with torch.no_grad():  # away from the initial values, so gain, biases and query all matter
        for p in pool.parameters():
            p.add_(torch.randn_like(p) * 0.5)
    tokens = torch.randn(3, 9, 64) * 3 + 1
    key_mask = torch.rand(3, 9) > 0.4
    key_mask[:, 0] = True
    for mask in (None, key_mask):
        assert torch.allclose(pool(tokens, mask), pool.reference_forward(tokens, mask), atol=1e-4, rtol=1e-4)
    # the gradients agree too: training takes the cheap path
    fast = torch.autograd.grad(pool(tokens).square().sum(), list(pool.parameters()))
    slow = torch.autograd.grad(pool.reference_forward(tokens).square().sum(), list(pool.parameters()))
    for a, b in zip(fast, slow):
        assert torch.allclose(a, b, atol=1e-3, rtol=1e-3)


def test_bad_inputs_have_clear_errors(vit):
    with pytest.raises(ValueError, match="unknown pooling"):
        VisionEncoder(vit, "max")
    with pytest.raises(ValueError, match="expects 128x128"):
        VisionEncoder(vit, "mean")(np.zeros((1, 64, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="multiple of patch_size"):
        ViTConfig(image_size=100)
    with pytest.raises(ValueError, match="unknown ViT preset"):
        ViTConfig.preset("vit-xxl")


# ------------------------------------------------------------------------------------------ checkpoints
def test_timm_and_mae_checkpoints_load(tmp_path):
    torch.manual_seed(0)
    source = ViT(SMALL).eval()
    state = {k: v.clone() for k, v in source.state_dict().items()}
    timm_file = tmp_path / "timm_vit.pth"
    torch.save({**state, "head.weight": torch.randn(10, 64), "head.bias": torch.zeros(10)}, timm_file)
    mae_file = tmp_path / "mae_pretrain_vit.pth"
    decoder = {"mask_token": torch.zeros(1, 1, 32), "decoder_embed.weight": torch.randn(32, 64),
               "decoder_pred.bias": torch.zeros(768)}
    torch.save({"model": {**state, **decoder}, "epoch": 799}, mae_file)

    images = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    for path, ignored in [(timm_file, {"head.weight", "head.bias"}), (mae_file, set(decoder))]:
        target = ViT(SMALL).eval()
        report = load_pretrained(target, path)
        assert set(report.ignored) == ignored
        assert len(report.loaded) == len(state)
        with torch.no_grad():
            a, b = VisionEncoder(source, "mean")(images), VisionEncoder(target, "mean")(images)
        assert torch.allclose(a, b, atol=1e-6)

    vit, report = load_encoder(mae_file)  # size inferred from the weights
    assert vit.config.width == 64 and vit.config.depth == 2 and vit.config.image_size == 64

    with pytest.raises(ValueError, match="does not fit this ViT"):
        load_pretrained(ViT(ViTConfig()), timm_file)


def test_pos_embed_interpolation(tmp_path):
    torch.manual_seed(0)
    source = ViT(ViTConfig(image_size=96, width=64, depth=1, heads=2))  # 6x6 grid
    with torch.no_grad():
        source.pos_embed.normal_()
    path = tmp_path / "vit96.pth"
    torch.save({"model": source.state_dict()}, path)
    vit, report = load_encoder(path, image_size=64)  # 4x4 grid
    assert report.pos_embed_resized == (6, 4)
    assert vit.pos_embed.shape == (1, 17, 64)
    assert torch.equal(vit.pos_embed[:, 0], source.pos_embed[:, 0]), "the CLS position must be kept"
    # a smooth table is resampled, not scrambled: a linear ramp stays (nearly) linear
    ramp = torch.linspace(0, 1, 6).repeat(6, 1).reshape(1, 36, 1).expand(1, 36, 8)
    resized = interpolate_pos_embed(torch.cat([torch.zeros(1, 1, 8), ramp], 1), 4)[0, 1:, 0].reshape(4, 4)
    assert torch.all(resized[:, 1:] > resized[:, :-1]) and torch.allclose(resized[0], resized[3])
    same = interpolate_pos_embed(source.pos_embed.data, 6)
    assert torch.equal(same, source.pos_embed.data)


# ------------------------------------------------------------------------------------------ pretraining
def test_pretrain_cli_reduces_loss_and_writes_outputs(tmp_path):
    from lego_min.vision.cli import run_pretrain

    out = tmp_path / "encoder"
    run_pretrain(["--data", "synthetic", "--out", str(out), "--steps", "30", "--batch-size", "8",
                  "--synthetic-frames", "64", "--warmup-steps", "3", "--lr", "2e-3", "--no-progress"],
                 prog="lego-min pretrain")
    for name in ("model.safetensors", "config.json", "loss.csv", "loss.png", "reconstruction.png"):
        assert (out / name).stat().st_size > 0, name
    losses = [float(r["loss"]) for r in csv.DictReader(open(out / "loss.csv"))]
    assert len(losses) == 30
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:3]), losses
    vit, report = load_encoder(out)
    assert any(k.startswith("decoder_") for k in report.ignored)
    assert json.loads((out / "config.json").read_text())["vit"]["width"] == 192
    # the same --out again refuses instead of silently replacing the encoder (issue 10); --overwrite replaces it
    digest = (out / "model.safetensors").read_bytes()
    short = ["--data", "synthetic", "--out", str(out), "--steps", "2", "--batch-size", "4", "--synthetic-frames", "8",
             "--warmup-steps", "1", "--no-progress"]
    with pytest.raises(FileExistsError, match="--overwrite"):
        run_pretrain(short, prog="lego-min pretrain")
    assert (out / "model.safetensors").read_bytes() == digest
    run_pretrain([*short, "--overwrite"], prog="lego-min pretrain")
    assert (out / "model.safetensors").read_bytes() != digest


# ------------------------------------------------------------------------------------------ feature cache
class TinyDemos:
    """A two-episode dataset with DemoDataset's interface (records, load_episode) over synthetic frames."""

    def __init__(self, root: Path, lengths=(3, 2)):
        self.dataset_dir = root
        self.image_size = 128
        self.records = [{"episode_id": i, "toy_id": f"toy{i}", "length": n} for i, n in enumerate(lengths)]
        self.episodes = {}
        for i, n in enumerate(lengths):
            rgb_l, mask_l = synthetic_batch(n, 128, seed=10 + i)
            rgb_r, mask_r = synthetic_batch(n, 128, seed=20 + i)
            mask_r[0] = False  # the object out of view in one frame
            state = np.random.default_rng(i).normal(size=(n, 8)).astype(np.float32)
            self.episodes[i] = dict(rgb={"left": rgb_l, "right": rgb_r}, mask={"left": mask_l, "right": mask_r},
                                    state=state, action=state + 0.1)
        self.loads = 0

    def load_episode(self, episode_id):
        self.loads += 1
        return self.episodes[episode_id]


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    from lego_min.vision.mae import MaskedAutoencoder, PretrainConfig, save_checkpoint

    torch.manual_seed(0)
    out = tmp_path_factory.mktemp("enc")
    save_checkpoint(out, MaskedAutoencoder(ViT()), PretrainConfig(data="synthetic"), step=0)
    return out


def test_feature_cache_matches_encoder_and_reuses(tmp_path, encoder_dir):
    ds = TinyDemos(tmp_path)
    cache = build_feature_cache(ds, encoder_dir, "detpool", progress=False)
    assert Path(cache.path).parent == tmp_path / "features"
    episode = cache.load_episode(0)
    assert episode["features"].shape == (3, 2, 192) and episode["visible"].shape == (3, 2)
    np.testing.assert_array_equal(episode["state"], ds.episodes[0]["state"])
    np.testing.assert_array_equal(episode["action"], ds.episodes[0]["action"])
    assert not episode["visible"][0, 1] and not episode["features"][0, 1].any()
    vit, _ = load_encoder(encoder_dir)
    with torch.no_grad():
        direct = VisionEncoder(vit, "detpool")(ds.episodes[0]["rgb"]["left"], ds.episodes[0]["mask"]["left"])
    np.testing.assert_allclose(episode["features"][:, 0], direct.numpy(), atol=1e-5)

    loads = ds.loads
    again = build_feature_cache(ds, encoder_dir, "detpool", progress=False)
    assert again.path == cache.path and ds.loads == loads, "an up-to-date cache must not be recomputed"
    assert sorted(again.episode_ids) == ["0", "1"]

    # episode 1 re-rendered with another length: only it is recomputed
    longer = TinyDemos(tmp_path, lengths=(3, 4))
    longer.episodes[0] = ds.episodes[0]
    build_feature_cache(longer, encoder_dir, "detpool", progress=False)
    assert longer.loads == 1 and cache.load_episode(1)["features"].shape == (4, 2, 192)


def test_a_killed_feature_build_loses_one_episode_and_a_damaged_file_is_rebuilt(tmp_path, encoder_dir, capsys):
    """Issue 10: a kill during `lego-min features` left a corrupt features.h5 that every rerun crashed on."""
    from lego_min.vision.features import FEATURES_FILE, PARTS_DIR

    ds = TinyDemos(tmp_path)
    cache = build_feature_cache(ds, encoder_dir, "detpool", progress=False)
    reference = cache.load_episode(1)["features"]
    folder = Path(cache.path)
    # a kill mid-merge or mid-write in an older version: the file is garbage; a part cut short lies beside it
    (folder / FEATURES_FILE).write_bytes(b"\x89HDF\r\n half a file")
    (folder / PARTS_DIR).mkdir(exist_ok=True)
    (folder / PARTS_DIR / "ep_000001.h5.tmp999").write_bytes(b"cut")
    from lego_min.errors import DatasetError

    with pytest.raises(DatasetError, match="rerun `lego-min features`"):
        cache.load_episode(1)
    ds.loads = 0
    again = build_feature_cache(ds, encoder_dir, "detpool", progress=False)
    assert "is damaged" in capsys.readouterr().out and ds.loads == 2  # said so, rebuilt both episodes
    np.testing.assert_allclose(again.load_episode(1)["features"], reference, atol=1e-6)
    assert not list((folder / PARTS_DIR).iterdir())  # merged, and the cut part removed
    # a kill after episode 0 was written (its part is there, the merge never ran): the rerun computes only episode 1
    from lego_min.vision.features import _write_part

    first = again.load_episode(0)
    (folder / FEATURES_FILE).unlink()
    _write_part(folder, 0, first)
    ds.loads = 0
    build_feature_cache(ds, encoder_dir, "detpool", progress=False)
    assert ds.loads == 1 and sorted(FeatureCache(folder).episode_ids) == ["0", "1"]


def test_two_feature_builds_into_one_dataset_are_refused(tmp_path, encoder_dir):
    import subprocess
    import sys

    from lego_min.locks import FolderBusyError, FolderLock

    ds = TinyDemos(tmp_path)
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from lego_min.locks import FolderLock\n"
                               "with FolderLock(sys.argv[1], 'feature build'):\n print('held', flush=True); time.sleep(30)",
                               str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderBusyError, match=f"pid {holder.pid}"):
            build_feature_cache(ds, encoder_dir, "detpool", progress=False)
    finally:
        holder.kill()
        holder.wait()
    build_feature_cache(ds, encoder_dir, "detpool", progress=False)  # the kernel freed the dead holder's lock
    with FolderLock(tmp_path, "feature build"):
        pass


def test_pool_workers_die_with_their_parent(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    script = ("import multiprocessing as mp, os, sys, time\n"
              "from lego_min.locks import die_with_parent\n"
              "def work(_):\n    time.sleep(60)\n"
              "if __name__ == '__main__':\n"
              "    pool = mp.get_context('spawn').Pool(2, initializer=die_with_parent, initargs=(os.getpid(),))\n"
              "    pool.map_async(work, range(2))\n    time.sleep(3)\n"
              "    print(' '.join(str(p.pid) for p in pool._pool), flush=True)\n    time.sleep(60)\n")
    (tmp_path / "parent.py").write_text(script)
    parent = subprocess.Popen([sys.executable, str(tmp_path / "parent.py")], stdout=subprocess.PIPE, text=True)
    workers = [int(p) for p in parent.stdout.readline().split()]
    assert len(workers) == 2
    parent.send_signal(signal.SIGKILL)  # as a preempted job is killed
    parent.wait()
    deadline = time.monotonic() + 10
    alive = workers
    while alive and time.monotonic() < deadline:
        alive = [p for p in workers if os.path.exists(f"/proc/{p}") and "Z" not in open(f"/proc/{p}/stat").read().split()[2]]
        time.sleep(0.2)
    assert not alive, f"workers {alive} outlived their parent"


def test_feature_cache_key_changes_rebuild(tmp_path, encoder_dir):
    ds = TinyDemos(tmp_path, lengths=(2,))
    base = build_feature_cache(ds, encoder_dir, "detpool", progress=False)
    other_threshold = build_feature_cache(ds, encoder_dir, "detpool", patch_threshold=0.3, progress=False)
    mean = build_feature_cache(ds, encoder_dir, "mean", progress=False)
    noisy = build_feature_cache(ds, encoder_dir, "detpool", mask_source="noisy-box:0.6", progress=False)
    attn = build_feature_cache(ds, encoder_dir, "attn", cameras=("left",), progress=False)
    # other weights, same everything else
    from lego_min.vision.mae import MaskedAutoencoder, PretrainConfig, save_checkpoint

    torch.manual_seed(1)
    save_checkpoint(tmp_path / "enc2", MaskedAutoencoder(ViT()), PretrainConfig(data="synthetic"), step=0)
    other_weights = build_feature_cache(ds, tmp_path / "enc2", "detpool", progress=False)
    folders = {c.path for c in (base, other_threshold, mean, noisy, attn, other_weights)}
    assert len(folders) == 6
    assert attn.kind == "tokens" and attn.load_episode(0)["tokens"].shape == (2, 1, 65, 192)
    assert attn.load_episode(0)["tokens"].dtype == np.float16
    assert not np.allclose(base.load_episode(0)["features"], other_weights.load_episode(0)["features"])
    assert not np.allclose(base.load_episode(0)["features"], noisy.load_episode(0)["features"])
    with pytest.raises(KeyError, match="not in the cache"):
        base.load_episode(7)
    with pytest.raises(FileNotFoundError, match="not a feature cache"):
        FeatureCache(tmp_path)


# ------------------------------------------------------------------------------------------ mask sources
@pytest.mark.parametrize("target", [1.0, 0.8, 0.6])
def test_box_perturbed_to_exact_iou(target):
    box = np.array([30.0, 40.0, 70.0, 90.0])
    for seed in range(5):
        noisy = perturb_box_to_iou(box, target, np.random.default_rng(seed), image_size=(128, 128))
        assert abs(box_iou(box, noisy) - target) < 1e-6
        assert noisy[0] >= 0 and noisy[1] >= 0 and noisy[2] <= 128 and noisy[3] <= 128
    draws = {tuple(perturb_box_to_iou(box, 0.8, np.random.default_rng(s)).round(3)) for s in range(4)}
    assert len(draws) == 4, "the direction must be random across seeds"


def test_mask_sources():
    rgb, masks = synthetic_batch(1, 128, seed=3)
    gt = masks[0]
    box = box_from_mask(gt)
    from_box = BoxPromptMask("box")(rgb[0], gt_mask=gt)
    assert from_box[gt].all() and box_iou(box_from_mask(from_box), box) == 1.0
    grabcut = BoxPromptMask("grabcut")(rgb[0], gt_mask=gt)
    assert grabcut.sum() <= from_box.sum() and (grabcut & gt).sum() > 0.5 * gt.sum()
    noisy = NoisyBoxMask(iou=0.6, seed=0)
    a, b = noisy(rgb[0], gt_mask=gt, frame_key=5), noisy(rgb[0], gt_mask=gt, frame_key=5)
    assert np.array_equal(a, b), "per-frame noise must be reproducible"
    assert abs(box_iou(box_from_mask(a), box) - 0.6) < 0.05  # rasterised to whole pixels
    assert not NoisyBoxMask(0.6)(rgb[0], gt_mask=np.zeros_like(gt)).any()
    assert mask_source_from_name("noisy-box:0.8:seed=3") == NoisyBoxMask(0.8, 3)
    with pytest.raises(ValueError, match="unknown mask source"):
        mask_source_from_name("sam3")


# ------------------------------------------------------------------------------------------ on-disk demos + CLI
def test_cli_on_a_demo_folder(tmp_path, encoder_dir):
    from lego_min.sim.dataset import DemoDataset
    from lego_min.vision.cli import run_features, run_pretrain
    from lego_min.vision.mae import load_training_frames, PretrainConfig

    demos = write_demo_folder(tmp_path / "demos")
    frames = load_training_frames(PretrainConfig(data=str(demos), frame_stride=1))
    assert frames.shape == (15, 128, 128, 3)  # 5 steps x 3 cameras
    run_pretrain(["--data", str(demos), "--out", str(tmp_path / "enc"), "--steps", "2", "--batch-size", "4",
                  "--no-progress"], prog="lego-min pretrain")
    assert (tmp_path / "enc" / "model.safetensors").exists()
    run_features(["--data", str(demos), "--encoder", str(encoder_dir), "--pooling", "cls"], prog="lego-min features")
    [folder] = (demos / "features").iterdir()
    cache = FeatureCache(folder)
    assert cache.pooling == "cls" and cache.cameras == ("left", "right")
    ds = DemoDataset(demos)
    for record in ds.records:
        episode = cache.load_episode(record["episode_id"])
        assert episode["features"].shape == (record["length"], 2, 192)
        np.testing.assert_array_equal(episode["action"], ds.load_episode(record["episode_id"])["action"])


def test_unknown_encoder_weights_are_an_error_and_init_from_pth(tmp_path):
    from lego_min.vision.mae import PretrainConfig, build_model

    state = ViT(SMALL).state_dict()
    with pytest.raises(ValueError, match="does not implement"):
        load_pretrained(ViT(SMALL), {**state, "blocks.0.ls1.gamma": torch.ones(64)})
    path = tmp_path / "mvp_like.pth"
    torch.save({"model": state}, path)
    mae, note = build_model(PretrainConfig(data="synthetic", init=str(path), image_size=128))
    assert mae.vit.config.width == 64 and mae.vit.config.grid == 8 and "interpolated 4x4 -> 8x8" in note


def test_pos_embed_without_cls_row_loads():
    source = ViT(SMALL)
    state = dict(source.state_dict())
    state["pos_embed"] = state["pos_embed"][:, 1:].clone()  # timm no_embed_class layout: (1, N, D)
    target = ViT(SMALL)
    load_pretrained(target, state)
    assert torch.equal(target.pos_embed[:, 1:], source.pos_embed[:, 1:]) and not target.pos_embed[:, 0].any()


def test_freeze_keeps_only_the_attention_pool_trainable():
    encoder = VisionEncoder(ViT(SMALL), "attn").freeze()
    trainable = {n for n, p in encoder.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith("attention_pool.") for n in trainable) and not encoder.training


def test_all_poolings_at_once_equal_one_at_a_time_with_two_vit_passes(tmp_path, encoder_dir):
    from lego_min.vision import build_feature_caches

    together_ds = TinyDemos(tmp_path / "together")
    together = build_feature_caches(together_ds, encoder_dir, ("detpool", "mean", "cls", "attn"), progress=False)
    assert together_ds.loads == 2 * len(together_ds.episodes), "detpool pass + one shared full-attention pass"
    for pooling, cache in together.items():
        alone = build_feature_cache(TinyDemos(tmp_path / pooling), encoder_dir, pooling, progress=False)
        assert Path(alone.path).name == Path(cache.path).name, "same key as the one-pooling build"
        for episode_id in ("0", "1"):
            a, b = alone.load_episode(episode_id), cache.load_episode(episode_id)
            np.testing.assert_allclose(a[cache.kind].astype(np.float32), b[cache.kind].astype(np.float32), atol=1e-5)
            np.testing.assert_array_equal(a["visible"], b["visible"])
    tokens = together["attn"].load_episode("0")["tokens"].astype(np.float32)
    np.testing.assert_allclose(together["cls"].load_episode("0")["features"], tokens[:, :, 0], atol=2e-2)


def test_training_refuses_a_feature_cache_cut_short(tmp_path, encoder_dir):
    """A `lego-min features` run killed half-way leaves a cache of fewer episodes than its dataset: training on it
    used to go on without a word."""
    from lego_min.errors import UserError
    from lego_min.policy import TrainConfig, train

    demos = write_demo_folder(tmp_path / "demos")
    cache = build_feature_cache(demos, encoder_dir, "detpool")
    assert cache.missing_episodes() == []
    index = json.loads((demos / "index.json").read_text())
    (demos / "index.json").write_text(json.dumps(index + [{**index[0], "episode_id": 7}]))  # one the cache lacks
    assert cache.missing_episodes() == ["7"]
    with pytest.raises(UserError, match="holds 2 of its dataset's 3 episodes"):
        train(TrainConfig(features=cache.path, out=tmp_path / "policy", steps=1, progress=False))


def test_a_refused_feature_build_leaves_no_cache_behind(tmp_path, encoder_dir):
    """Issue 40 §2: a refused `features` left its cache folder and meta.json; now the first episode writes them."""
    import h5py

    from lego_min.errors import UserError

    demos = write_demo_folder(tmp_path / "demos")
    with h5py.File(demos / "observations_128.h5", "a") as handle:
        for name in list(handle):
            del handle[f"{name}/mask/left"]  # observations rendered without their masks
    with pytest.raises(UserError, match="no ground-truth mask for camera 'left'.*--replace"):
        build_feature_cache(demos, encoder_dir, "detpool")
    assert not (demos / "features").exists()
    assert sorted(p.name for p in demos.iterdir()) == ["index.json", "observations_128.h5"]
