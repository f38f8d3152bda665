"""The frozen-encoder feature cache: every frame's pooled feature computed once, stored beside the dataset.

The encoder is frozen for control (as in the paper, which uses MVP's pretrained ViT-L unchanged), so a frame's
feature never changes during policy training. Computing it once per (encoder, pooling, ...) turns policy
training into reading small arrays. Layout:

    <dataset>/features/<pooling>-<key>/
        meta.json      everything the features depend on (the key is a hash of it) + shapes
        features.h5    ep_<episode_id>/{features | tokens, visible, state, action}

`key` hashes the encoder weights' digest (after loading and any pos-embed interpolation, so the same weights in
two file formats share a cache), the ViT config, pooling, patch threshold, image size, cameras, mask source and
CACHE_VERSION (bump it when the computation changes). Change any of them and a new folder is built; the old
one is left for you to delete. Episodes are added on demand, so caching a subset first and the rest later works.

Attention pooling ("attn"): its query is trained with the policy, so no fixed feature exists. We store the
encoder's output tokens instead, float16, (T, n_cams, 1+N, D) -- about 50 kB a frame at the default size,
fine at course scale; training then runs only the small AttentionPool, not the ViT. (With ViT-L at 256 px it
is 1 MB a frame: train end-to-end through the frozen encoder instead at that scale.)
"""

from __future__ import annotations

import hashlib
import json
import os
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .data import dataset_root, episode_ids, open_dataset
from .masks import DEFAULT_PATCH_THRESHOLD, GroundTruthMask, MaskSource, mask_source_from_name
from .pooling import POOLINGS, VisionEncoder
from .pretrained import load_encoder, state_dict_digest
from lego_min.errors import DatasetError, MissingNameError, UserError
from lego_min.sim.cameras import POLICY_CAMERAS  # numpy only: no ManiSkill start-up

CACHE_VERSION = 1
FEATURES_FILE = "features.h5"
META_FILE = "meta.json"


def cache_key(spec: dict) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def _group(episode_id) -> str:
    return f"ep_{episode_id}"


@dataclass
class FeatureCache:
    """A built cache folder. `load_episode(id) -> dict(features (T,n_cams,D) | tokens (T,n_cams,1+N,D),
    visible (T,n_cams) bool, state (T,8), action (T,8))`, all numpy."""

    path: Path

    def __post_init__(self):
        self.path = Path(self.path)
        meta_path = self.path / META_FILE
        if not meta_path.exists():
            raise FileNotFoundError(f"{self.path} is not a feature cache (no {META_FILE}); build one with "
                                    "`lego-min features` or build_feature_cache().")
        self.meta = json.loads(meta_path.read_text())
        self.spec = self.meta["spec"]

    def __fspath__(self) -> str:
        return str(self.path)

    @property
    def pooling(self) -> str:
        return self.spec["pooling"]

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.spec["cameras"])

    @property
    def kind(self) -> str:
        """"features" (pooled, float32) or "tokens" (output tokens for attention pooling, float16)."""
        return self.meta["kind"]

    @property
    def dim(self) -> int:
        return self.meta["dim"]

    @property
    def episode_ids(self) -> list[str]:
        if not (self.path / FEATURES_FILE).exists():
            return []
        with self._open() as f:
            return [name[3:] for name in f if f[name].attrs.get("complete", False)]

    def _open(self):
        import h5py

        try:
            return h5py.File(self.path / FEATURES_FILE, "r")
        except OSError as error:  # builds swap the file in whole, so this is damage, not a build in progress
            raise DatasetError(f"cannot read {self.path / FEATURES_FILE}: the file is damaged; rerun `lego-min features` "
                          f"(or build_feature_cache), which reports the damage and rebuilds it. ({error})") from error

    def __contains__(self, episode_id) -> bool:
        return str(episode_id) in self.episode_ids

    def missing_episodes(self) -> list[str]:
        """The episodes of the cache's demo dataset (its index.json, two folders up) that the cache lacks: a build
        cut short by a kill leaves them out, and training on the rest would go on without a word."""
        index = self.path.parent.parent / "index.json"
        if not index.exists():
            return []
        have = set(self.episode_ids)
        return [str(r["episode_id"]) for r in json.loads(index.read_text()) if str(r["episode_id"]) not in have]

    def __len__(self) -> int:
        return len(self.episode_ids)

    def load_episode(self, episode_id) -> dict[str, np.ndarray]:
        with self._open() as f:
            name = _group(episode_id)
            if name not in f or not f[name].attrs.get("complete", False):
                raise MissingNameError(f"episode {episode_id!r} is not in the cache {self.path}; run build_feature_cache "
                               "with this dataset (it adds missing episodes).")
            return {key: f[name][key][()] for key in (self.kind, "visible", "state", "action")}


# A build writes each finished episode to its own small file under parts/ (atomically: a kill loses at most the
# episode in progress), and merges them into features.h5 at the end, again atomically. A rerun after a kill
# keeps the parts; a features.h5 damaged by an older build is reported and rebuilt.
PARTS_DIR = "parts"


def _complete_episodes(path: Path) -> dict[str, int]:
    """{group name: length} of the complete episodes of a features.h5 (empty if absent; a damaged one is removed)."""
    import h5py

    if not path.exists():
        return {}
    try:
        with h5py.File(path, "r") as f:
            return {name: int(f[name]["state"].shape[0]) for name in f if f[name].attrs.get("complete", False)}
    except (OSError, KeyError) as error:
        print(f"features: {path} is damaged (a build was cut short before this version wrote caches atomically): "
              f"rebuilding it ({error})")
        path.unlink()
        return {}


def _complete_parts(folder: Path) -> dict[str, int]:
    import h5py

    found = {}
    for part in sorted((folder / PARTS_DIR).glob("ep_*.h5")):
        with h5py.File(part, "r") as f:
            for name in f:
                found[name] = int(f[name]["state"].shape[0])
    return found


def _write_part(folder: Path, episode_id, data: dict[str, np.ndarray]) -> None:
    import h5py

    parts = folder / PARTS_DIR
    parts.mkdir(exist_ok=True)
    name = _group(episode_id)
    path = parts / f"ep_{name[3:]}.h5"
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with h5py.File(tmp, "w") as f:
        entry = f.create_group(name)
        for key, value in data.items():
            entry.create_dataset(key, data=np.ascontiguousarray(value))
        entry.attrs["complete"] = True
    os.replace(tmp, path)


def _merge_parts(folder: Path) -> None:
    """Fold parts/ into features.h5: a new file holding the old episodes and the parts, swapped in at once."""
    import h5py

    parts = sorted((folder / PARTS_DIR).glob("ep_*.h5")) if (folder / PARTS_DIR).exists() else []
    if not parts:
        return
    target = folder / FEATURES_FILE
    tmp = target.with_name(target.name + f".tmp{os.getpid()}")
    with h5py.File(tmp, "w") as merged:
        fresh = set()
        for part in parts:
            with h5py.File(part, "r") as f:
                for name in f:
                    f.copy(f[name], merged, name=name)
                    fresh.add(name)
        if target.exists():
            with h5py.File(target, "r") as old:
                for name in old:
                    if name not in fresh and old[name].attrs.get("complete", False):
                        old.copy(old[name], merged, name=name)
    os.replace(tmp, target)
    for part in parts:
        part.unlink()
    for leftover in (folder / PARTS_DIR).glob("*.tmp*"):  # a part cut short by a kill
        leftover.unlink()


def _frame_masks(source: MaskSource, rgb: np.ndarray, gt: np.ndarray | None, episode_id, camera) -> np.ndarray:
    if isinstance(source, GroundTruthMask):
        if gt is None:
            raise UserError(f"episode {episode_id} has no ground-truth mask for camera {camera!r} (every mask source "
                            "reads it, the box prompt included): render the observations again with their masks "
                            "(`lego-min render DATASET --image-size SIZE --replace`)")
        return np.asarray(gt, dtype=bool)
    return np.stack([source(rgb[t], gt_mask=None if gt is None else gt[t],
                            frame_key=zlib.crc32(f"{episode_id}/{camera}/{t}".encode())) for t in range(len(rgb))])


@torch.inference_mode()
def encode_frames(encoder: VisionEncoder, rgb: np.ndarray, masks: np.ndarray, batch_size: int = 64,
                  tokens: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Frames (M,H,W,3) uint8 + masks (M,H,W) -> (features (M,D) or output tokens (M,1+N,D), visible), float32."""
    outputs, visible = [], []
    for start in range(0, len(rgb), batch_size):
        images, m = rgb[start:start + batch_size], masks[start:start + batch_size]
        if tokens:
            outputs.append(encoder.tokens(images, m).float().cpu().numpy())
            visible.append(m.reshape(len(m), -1).any(axis=1))
        else:
            out = encoder.encode(images, m)
            outputs.append(out.features.float().cpu().numpy())
            visible.append(out.visible.cpu().numpy())
    return np.concatenate(outputs), np.concatenate(visible)


# The full-attention poolings read the same unrestricted ViT pass, so one forward per frame serves all three;
# DetPool needs its own pass under the object attention mask.
_FROM_TOKENS = {
    "mean": lambda tokens: tokens[:, 1:].mean(axis=1),  # as VisionEncoder.pool(..., "mean")
    "cls": lambda tokens: tokens[:, 0],
    "attn": lambda tokens: tokens.astype(np.float16),  # the query is trained with the policy: keep the tokens
}


def build_feature_cache(dataset, encoder_checkpoint, pooling: str = "detpool", cameras=POLICY_CAMERAS,
                        patch_threshold: float = DEFAULT_PATCH_THRESHOLD, mask_source: str | MaskSource = "gt",
                        image_size: int | None = None, batch_size: int = 64, device: str = "cpu",
                        progress: bool = True) -> FeatureCache:
    """Compute (or complete) the cache of `dataset` (DemoDataset or folder) for this encoder and pooling.

    `encoder_checkpoint`: a `lego-min pretrain` folder, an MAE/MVP `.pth` or a timm state dict.
    Returns the FeatureCache (usable as a path: `os.fspath(cache)` is its folder).
    """
    return build_feature_caches(dataset, encoder_checkpoint, (pooling,), cameras, patch_threshold, mask_source,
                                image_size, batch_size, device, progress)[pooling]


def build_feature_caches(dataset, encoder_checkpoint, poolings=POOLINGS, cameras=POLICY_CAMERAS,
                         patch_threshold: float = DEFAULT_PATCH_THRESHOLD, mask_source: str | MaskSource = "gt",
                         image_size: int | None = None, batch_size: int = 64, device: str = "cpu",
                         progress: bool = True) -> dict[str, FeatureCache]:
    """`build_feature_cache` for several poolings at once -> {pooling: FeatureCache}.

    Each cache is the one `build_feature_cache(..., pooling)` builds (same key, same values), but mean, CLS and
    attention pooling share one ViT pass per frame, so all four poolings cost two passes instead of four.
    """
    unknown = [p for p in poolings if p not in POOLINGS]
    if unknown or not poolings:
        raise UserError(f"unknown pooling(s) {unknown or poolings!r}; choose from {POOLINGS}.")
    source = mask_source_from_name(mask_source) if isinstance(mask_source, str) else mask_source
    ds = open_dataset(dataset, image_size=image_size or 128)
    image_size = image_size or getattr(ds, "image_size", None) or 128
    vit, report = load_encoder(encoder_checkpoint, image_size=image_size)
    body = getattr(ds, "embodiment", "panda")  # whose states and actions the caches hold: training reads it from meta
    folders = {}
    for pooling in poolings:
        spec = {
            "version": CACHE_VERSION,
            "encoder_digest": state_dict_digest(vit),
            "vit": vit.config.to_dict(),
            "pooling": pooling,
            # the threshold and mask source change only the detpool computation, but are kept for every pooling
            # so one spelling of the spec always gives one key
            "patch_threshold": patch_threshold,
            "image_size": image_size,
            "cameras": list(cameras),
            "mask_source": source.name,
        }
        folder = dataset_root(ds) / "features" / f"{pooling}-{cache_key(spec)}"
        meta = {"spec": spec, "kind": "tokens" if pooling == "attn" else "features", "dim": vit.config.width,
                "tokens_per_frame": 1 + vit.config.num_patches, "encoder_checkpoint": str(encoder_checkpoint),
                "encoder_load": report.summary(), "embodiment": body}
        folders[pooling] = (folder, meta["kind"], meta)  # written with its first episode: a refused build leaves none

    # (encoder, poolings it serves, whether they are derived from the output tokens)
    passes = [(VisionEncoder(vit, "detpool", patch_threshold), ["detpool"], False)] if "detpool" in poolings else []
    shared = [p for p in poolings if p != "detpool"]
    if shared:
        passes.append((VisionEncoder(vit, "mean", patch_threshold), shared, True))
    from lego_min.locks import FolderLock

    with FolderLock(dataset_root(ds), "feature build"):  # one build per dataset at a time
        _build_passes(ds, passes, folders, cameras, source, batch_size, device, progress)
        for pooling in poolings:
            _start_cache(*folders[pooling][::2])  # a dataset of no episodes still gets its (empty) cache
            _merge_parts(folders[pooling][0])
    return {pooling: FeatureCache(folders[pooling][0]) for pooling in poolings}


def _start_cache(folder: Path, meta: dict) -> None:
    """The cache's folder and meta.json (this build's: the encoder's path may have moved), before its first episode
    is written."""
    text = json.dumps(meta, indent=2)
    path = folder / META_FILE
    if not path.exists() or path.read_text() != text:
        folder.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def _build_passes(ds, passes, folders, cameras, source, batch_size, device, progress) -> None:
    from tqdm.auto import tqdm

    lengths = {r["episode_id"]: r.get("length") for r in ds.records}
    started: set[str] = set()
    for encoder, group, from_tokens in passes:
        encoder = encoder.to(device).eval()
        # what is already done: complete episodes of the merged file, and parts a cut-short build left
        done = {p: {**_complete_episodes(folders[p][0] / FEATURES_FILE), **_complete_parts(folders[p][0])} for p in group}

        def up_to_date(pooling, e):  # complete, and as long as the dataset says (a re-rendered dataset is recomputed)
            length = done[pooling].get(_group(e))
            return length is not None and (lengths[e] is None or length == lengths[e])

        todo = [e for e in episode_ids(ds) if not all(up_to_date(p, e) for p in group)]
        for episode_id in tqdm(todo, desc=f"features {'+'.join(group)}", disable=not progress or not todo):
            episode = ds.load_episode(episode_id)
            missing = [c for c in cameras if c not in episode["rgb"]]
            if missing:
                raise UserError(f"--cameras: {missing} not in episode {episode_id} of {dataset_root(ds)} (it has "
                                 f"{sorted(episode['rgb'])}); pick from those, or render the dataset with that camera")
            T = len(episode["state"])
            # all cameras in one stream of frames, so every forward pass gets a full batch
            rgb = np.concatenate([np.asarray(episode["rgb"][c]) for c in cameras])
            masks = np.concatenate([_frame_masks(source, np.asarray(episode["rgb"][c]),
                                                 episode.get("mask", {}).get(c), episode_id, c) for c in cameras])
            out, visible = encode_frames(encoder, rgb, masks, batch_size, tokens=from_tokens)
            visible = visible.reshape(len(cameras), T).T
            for pooling in group:
                if pooling not in started:  # once per build, before the cache's first episode
                    _start_cache(folders[pooling][0], folders[pooling][2])
                    started.add(pooling)
                values = _FROM_TOKENS[pooling](out) if from_tokens else out
                values = values.reshape(len(cameras), T, *values.shape[1:]).swapaxes(0, 1)  # (T, n_cams, ...)
                _write_part(folders[pooling][0], episode_id, {
                    folders[pooling][1]: values, "visible": visible,
                    "state": np.asarray(episode["state"], dtype=np.float32), "action": np.asarray(episode["action"], dtype=np.float32)})
