"""The object-centric vision encoder (chapter 3): ViT, detection pooling, MAE pretraining, feature cache.

    vit.py         ViTConfig, ViT (timm parameter names, SDPA attention with a boolean mask)
    masks.py       pixel mask -> patch mask, boxes, mask sources (ground truth, box, noisy box, SAM 2)
    pooling.py     VisionEncoder with detpool / mean / cls / attn pooling, AttentionPool
    pretrained.py  load MAE / MVP / timm checkpoints, pos-embed interpolation
    mae.py         MAE-style pretraining on demo frames (`lego-min pretrain`)
    features.py    the frozen-encoder feature cache (`lego-min features`)
"""

from .features import POLICY_CAMERAS, FeatureCache, build_feature_cache, build_feature_caches
from .masks import (
    DEFAULT_PATCH_THRESHOLD,
    BoxPromptMask,
    GroundTruthMask,
    MaskSource,
    NoisyBoxMask,
    Sam2Mask,
    box_from_mask,
    box_iou,
    box_to_mask,
    object_patches,
    patch_mask_from_pixels,
    perturb_box_to_iou,
)
from .mae import MaskedAutoencoder, PretrainConfig, pretrain
from .pooling import POOLINGS, AttentionPool, VisionEncoder, detpool_attention_mask, masked_mean
from .pretrained import LoadReport, interpolate_pos_embed, load_encoder, load_pretrained, state_dict_digest
from .vit import VIT_PRESETS, ViT, ViTConfig, preprocess_images

__all__ = [
    "POLICY_CAMERAS", "FeatureCache", "build_feature_cache", "build_feature_caches",
    "DEFAULT_PATCH_THRESHOLD", "BoxPromptMask", "GroundTruthMask", "MaskSource", "NoisyBoxMask", "Sam2Mask",
    "box_from_mask", "box_iou", "box_to_mask", "object_patches", "patch_mask_from_pixels", "perturb_box_to_iou",
    "MaskedAutoencoder", "PretrainConfig", "pretrain",
    "POOLINGS", "AttentionPool", "VisionEncoder", "detpool_attention_mask", "masked_mean",
    "LoadReport", "interpolate_pos_embed", "load_encoder", "load_pretrained", "state_dict_digest",
    "VIT_PRESETS", "ViT", "ViTConfig", "preprocess_images",
]
