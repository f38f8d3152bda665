"""`lego-min pretrain` and `lego-min features`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from lego_min.sim.cameras import POLICY_CAMERAS

from .masks import DEFAULT_PATCH_THRESHOLD


def run_pretrain(argv: list[str], prog: str) -> int:
    import tyro

    from .mae import PretrainConfig, pretrain

    config = tyro.cli(PretrainConfig, args=argv, prog=prog,
                      description="MAE-pretrain the ViT on toy demo frames (or on synthetic scenes).")
    out = pretrain(config)
    print(f"checkpoint, loss curve and reconstructions in {out}")
    return 0


@dataclass
class FeaturesConfig:
    data: str  # the demo dataset folder
    encoder: str  # a `lego-min pretrain` folder, an MAE/MVP .pth or a timm state dict
    pooling: Literal["detpool", "mean", "cls", "attn"] = "detpool"  # attn stores the output tokens (float16)
    cameras: tuple[str, ...] = POLICY_CAMERAS
    patch_threshold: float = DEFAULT_PATCH_THRESHOLD
    mask_source: str = "gt"  # gt | box | grabcut | noisy-box:IOU[:seed=N]
    image_size: int = 128
    batch_size: int = 64
    device: str = "cpu"


def run_features(argv: list[str], prog: str) -> int:
    import tyro

    from .features import build_feature_cache

    config = tyro.cli(FeaturesConfig, args=argv, prog=prog,
                      description="Build the frozen-encoder feature cache beside a demo dataset.")
    cache = build_feature_cache(config.data, config.encoder, config.pooling, config.cameras, config.patch_threshold,
                                config.mask_source, config.image_size, config.batch_size, config.device)
    print(f"{len(cache)} episodes of {cache.kind} ({cache.meta['encoder_load']}) in {cache.path}")
    return 0
