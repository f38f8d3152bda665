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
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .data import dataset_root, episode_ids, open_dataset
from .masks import DEFAULT_PATCH_THRESHOLD, GroundTruthMask, MaskSource, mask_source_from_name
from .pooling import POOLINGS, VisionEncoder
from .pretrained import load_encoder, state_dict_digest

CACHE_VERSION = 1
# Mirrors lego_min.sim.POLICY_CAMERAS (not imported: that would load ManiSkill just to read two names).
POLICY_CAMERAS = ("left", "right")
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
        except OSError as error:  # HDF5 locks a file while a writer has it open
            raise OSError(f"cannot read {self.path / FEATURES_FILE}: it is being written by a running "
                          f"`lego-min features` / build_feature_cache (wait for it), or it is corrupt (delete the "
                          f"folder and rebuild). ({error})") from error

    def __contains__(self, episode_id) -> bool:
        return str(episode_id) in self.episode_ids

    def __len__(self) -> int:
        return len(self.episode_ids)

    def load_episode(self, episode_id) -> dict[str, np.ndarray]:
        with self._open() as f:
            name = _group(episode_id)
            if name not in f or not f[name].attrs.get("complete", False):
                raise KeyError(f"episode {episode_id!r} is not in the cache {self.path}; run build_feature_cache "
                               "with this dataset (it adds missing episodes).")
            return {key: f[name][key][()] for key in (self.kind, "visible", "state", "action")}


def _frame_masks(source: MaskSource, rgb: np.ndarray, gt: np.ndarray | None, episode_id, camera) -> np.ndarray:
    if isinstance(source, GroundTruthMask):
        if gt is None:
            raise ValueError(f"episode {episode_id} has no mask for camera {camera!r}; pick another mask source.")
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
    import h5py
    from tqdm.auto import tqdm

    unknown = [p for p in poolings if p not in POOLINGS]
    if unknown or not poolings:
        raise ValueError(f"unknown pooling(s) {unknown or poolings!r}; choose from {POOLINGS}.")
    source = mask_source_from_name(mask_source) if isinstance(mask_source, str) else mask_source
    ds = open_dataset(dataset, image_size=image_size or 128)
    image_size = image_size or getattr(ds, "image_size", None) or 128
    vit, report = load_encoder(encoder_checkpoint, image_size=image_size)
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
        folder.mkdir(parents=True, exist_ok=True)
        meta = {"spec": spec, "kind": "tokens" if pooling == "attn" else "features", "dim": vit.config.width,
                "tokens_per_frame": 1 + vit.config.num_patches, "encoder_checkpoint": str(encoder_checkpoint),
                "encoder_load": report.summary()}
        (folder / META_FILE).write_text(json.dumps(meta, indent=2))
        folders[pooling] = (folder, meta["kind"])

    # (encoder, poolings it serves, whether they are derived from the output tokens)
    passes = [(VisionEncoder(vit, "detpool", patch_threshold), ["detpool"], False)] if "detpool" in poolings else []
    shared = [p for p in poolings if p != "detpool"]
    if shared:
        passes.append((VisionEncoder(vit, "mean", patch_threshold), shared, True))
    lengths = {r["episode_id"]: r.get("length") for r in ds.records}
    for encoder, group, from_tokens in passes:
        encoder = encoder.to(device).eval()
        files = {p: h5py.File(folders[p][0] / FEATURES_FILE, "a") for p in group}
        try:
            def up_to_date(f, e):  # complete, and as long as the dataset says (a re-rendered dataset is recomputed)
                entry = f.get(_group(e))
                return (entry is not None and entry.attrs.get("complete", False)
                        and (lengths[e] is None or entry["state"].shape[0] == lengths[e]))

            todo = [e for e in episode_ids(ds) if not all(up_to_date(files[p], e) for p in group)]
            for episode_id in tqdm(todo, desc=f"features {'+'.join(group)}", disable=not progress or not todo):
                episode = ds.load_episode(episode_id)
                missing = [c for c in cameras if c not in episode["rgb"]]
                if missing:
                    raise KeyError(f"camera(s) {missing} not in episode {episode_id} (has {sorted(episode['rgb'])}).")
                T = len(episode["state"])
                # all cameras in one stream of frames, so every forward pass gets a full batch
                rgb = np.concatenate([np.asarray(episode["rgb"][c]) for c in cameras])
                masks = np.concatenate([_frame_masks(source, np.asarray(episode["rgb"][c]),
                                                     episode.get("mask", {}).get(c), episode_id, c) for c in cameras])
                out, visible = encode_frames(encoder, rgb, masks, batch_size, tokens=from_tokens)
                visible = visible.reshape(len(cameras), T).T
                for pooling in group:
                    values = _FROM_TOKENS[pooling](out) if from_tokens else out
                    values = values.reshape(len(cameras), T, *values.shape[1:]).swapaxes(0, 1)  # (T, n_cams, ...)
                    f, name = files[pooling], _group(episode_id)
                    if name in f:  # an interrupted or outdated earlier build
                        del f[name]
                    entry = f.create_group(name)
                    entry.create_dataset(folders[pooling][1], data=np.ascontiguousarray(values))
                    entry.create_dataset("visible", data=np.ascontiguousarray(visible))
                    entry.create_dataset("state", data=np.asarray(episode["state"], dtype=np.float32))
                    entry.create_dataset("action", data=np.asarray(episode["action"], dtype=np.float32))
                    entry.attrs["complete"] = True
        finally:
            for f in files.values():
                f.close()
    return {pooling: FeatureCache(folders[pooling][0]) for pooling in poolings}
