"""A plain Vision Transformer, in one file, with timm's parameter names.

The names (`patch_embed.proj`, `cls_token`, `pos_embed`, `blocks.N.norm1`, `blocks.N.attn.qkv`,
`blocks.N.attn.proj`, `blocks.N.norm2`, `blocks.N.mlp.fc1`, `blocks.N.mlp.fc2`, `norm`) are those of timm's
`VisionTransformer`, which MAE and MVP (the paper's encoder, Xiao et al. 2022) also use, so their checkpoints
load with `lego_min.vision.pretrained.load_pretrained` without renaming.

Every operation except attention is per token (patch embedding is a stride-16 convolution, LayerNorm and
the MLP act on one token at a time). That is what lets an attention mask make a token's output depend
only on the tokens it may attend to -- the property detection pooling relies on.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from lego_min.errors import UserError

# MAE and MVP were pretrained on ImageNet-normalised pixels; we keep the same input statistics.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class ViTConfig:
    image_size: int = 128
    patch_size: int = 16
    width: int = 192
    depth: int = 6
    heads: int = 3
    mlp_ratio: float = 4.0
    layer_norm_eps: float = 1e-6  # MAE / MVP / timm use 1e-6

    def __post_init__(self):
        if self.image_size % self.patch_size:
            raise UserError(
                f"image_size {self.image_size} is not a multiple of patch_size {self.patch_size}; "
                f"use e.g. image_size={self.image_size // self.patch_size * self.patch_size}."
            )
        if self.width % self.heads:
            raise UserError(f"width {self.width} must split evenly into {self.heads} heads.")
        if self.width % 4:
            raise UserError(f"width {self.width} must be a multiple of 4 for the 2-D sin-cos position embedding.")

    @property
    def grid(self) -> int:
        """Patches per side."""
        return self.image_size // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid**2

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ViTConfig":
        known = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        return cls(**known)

    @classmethod
    def preset(cls, name: str, image_size: int | None = None) -> "ViTConfig":
        """A named size: "tiny-128" (this course's default), "vit-s", "vit-b", "vit-l" (as in MVP)."""
        if name not in VIT_PRESETS:
            raise UserError(f"unknown ViT preset {name!r}; choose one of {sorted(VIT_PRESETS)}.")
        config = VIT_PRESETS[name]
        return config if image_size is None else replace(config, image_size=image_size)


# MVP released ViT-S and ViT-B at 224 px and ViT-L at 256 px (the paper uses MVP ViT-L).
VIT_PRESETS: dict[str, ViTConfig] = {
    "tiny-128": ViTConfig(),
    "vit-s": ViTConfig(image_size=224, width=384, depth=12, heads=6),
    "vit-b": ViTConfig(image_size=224, width=768, depth=12, heads=12),
    "vit-l": ViTConfig(image_size=256, width=1024, depth=24, heads=16),
}


def sincos_pos_embed(width: int, grid: int, cls_token: bool = True) -> torch.Tensor:
    """Fixed 2-D sin-cos position embedding like MAE's: (1 + grid*grid, width), the CLS row is zeros."""
    quarter = width // 4
    omega = 1.0 / 10000 ** (np.arange(quarter, dtype=np.float64) / quarter)
    rows, cols = np.meshgrid(np.arange(grid, dtype=np.float64), np.arange(grid, dtype=np.float64), indexing="ij")

    def embed_1d(positions):  # half of the channels for one axis: [sin | cos]
        angles = positions.reshape(-1, 1) * omega.reshape(1, -1)
        return np.concatenate([np.sin(angles), np.cos(angles)], axis=1)

    table = np.concatenate([embed_1d(rows), embed_1d(cols)], axis=1)  # patches in row-major order
    if cls_token:
        table = np.concatenate([np.zeros((1, width)), table], axis=0)
    return torch.from_numpy(table).float()


def preprocess_images(images, image_size: int | None = None) -> torch.Tensor:
    """uint8 (B,H,W,3) [numpy or torch] or float (B,3,H,W) in [0,1] -> ImageNet-normalised float (B,3,H,W)."""
    x = torch.as_tensor(images)
    if x.ndim == 3:
        x = x[None]
    if x.ndim != 4:
        raise ValueError(f"images must be (B,H,W,3) uint8 or (B,3,H,W) float, got shape {tuple(x.shape)}.")
    if x.dtype == torch.uint8:
        if x.shape[-1] != 3:
            raise ValueError(f"uint8 images must be (B,H,W,3) RGB, got shape {tuple(x.shape)}.")
        x = x.permute(0, 3, 1, 2).float() / 255.0
    elif x.is_floating_point():
        if x.shape[1] != 3:
            raise ValueError(f"float images must be (B,3,H,W) in [0,1], got shape {tuple(x.shape)}.")
        x = x.float()
    else:
        raise ValueError(f"images must be uint8 or float, got {x.dtype}.")
    if image_size is not None and tuple(x.shape[-2:]) != (image_size, image_size):
        raise UserError(  # reachable from a --image-size a user picks
            f"images are {tuple(x.shape[-2:])} but the encoder expects {image_size}x{image_size}: render at that "
            "size, or load the encoder with load_encoder(path, image_size=...) to interpolate its position embedding."
        )
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


class PatchEmbed(nn.Module):
    """A stride-p convolution: each output token sees only its own p x p pixels."""

    def __init__(self, patch_size: int, width: int):
        super().__init__()
        self.proj = nn.Conv2d(3, width, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)  # (B, N, D), patches in row-major order


class Attention(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, attn_mask: torch.Tensor | None = None) -> torch.Tensor:
        B, L, D = x.shape
        q, k, v = self.qkv(x).view(B, L, 3, self.heads, D // self.heads).permute(2, 0, 3, 1, 4)
        # attn_mask: bool (B, 1, L, L), True where query i may attend to key j (SDPA's convention).
        x = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)
        return self.proj(x.transpose(1, 2).reshape(B, L, D))


class Mlp(nn.Module):
    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(width, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    def __init__(self, width: int, heads: int, mlp_ratio: float = 4.0, eps: float = 1e-6):
        super().__init__()
        self.norm1 = nn.LayerNorm(width, eps=eps)
        self.attn = Attention(width, heads)
        self.norm2 = nn.LayerNorm(width, eps=eps)
        self.mlp = Mlp(width, int(width * mlp_ratio))

    def forward(self, x: torch.Tensor, attn_mask: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), attn_mask)
        return x + self.mlp(self.norm2(x))


class ViT(nn.Module):
    """ViT encoder: `forward(pixels, attn_mask) -> (B, 1+N, D)` LayerNormed output tokens, CLS first."""

    def __init__(self, config: ViTConfig = ViTConfig()):
        super().__init__()
        self.config = config
        D = config.width
        self.patch_embed = PatchEmbed(config.patch_size, D)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, D))
        # Fixed (not trained), as in MAE; a loaded checkpoint overwrites it with its own table.
        self.pos_embed = nn.Parameter(sincos_pos_embed(D, config.grid)[None], requires_grad=False)
        self.blocks = nn.ModuleList(
            Block(D, config.heads, config.mlp_ratio, config.layer_norm_eps) for _ in range(config.depth)
        )
        self.norm = nn.LayerNorm(D, eps=config.layer_norm_eps)
        self.apply(self._init_weights)
        nn.init.normal_(self.cls_token, std=0.02)

    @staticmethod
    def _init_weights(m: nn.Module):
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Conv2d):  # MAE initialises the patch projection like a Linear layer
            nn.init.xavier_uniform_(m.weight.view(m.weight.shape[0], -1))
            nn.init.zeros_(m.bias)

    def embed_patches(self, pixels: torch.Tensor) -> torch.Tensor:
        """Normalised pixels (B,3,H,W) -> patch tokens with position embedding (B, N, D), no CLS."""
        size = self.config.image_size
        if tuple(pixels.shape[-2:]) != (size, size):
            raise ValueError(f"ViT expects {size}x{size} images, got {tuple(pixels.shape[-2:])}.")
        return self.patch_embed(pixels) + self.pos_embed[:, 1:]

    def cls_with_pos(self, batch: int) -> torch.Tensor:
        return (self.cls_token + self.pos_embed[:, :1]).expand(batch, -1, -1)

    def run_blocks(self, tokens: torch.Tensor, attn_mask: torch.Tensor | None = None) -> torch.Tensor:
        for block in self.blocks:
            tokens = block(tokens, attn_mask)
        return self.norm(tokens)

    def forward(self, pixels: torch.Tensor, attn_mask: torch.Tensor | None = None) -> torch.Tensor:
        patches = self.embed_patches(pixels)
        tokens = torch.cat([self.cls_with_pos(len(patches)), patches], dim=1)
        return self.run_blocks(tokens, attn_mask)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def default_heads(width: int) -> int:
    """Head count of the standard ViT sizes (head dim 64), used when a checkpoint does not say."""
    return {192: 3, 384: 6, 768: 12, 1024: 16, 1280: 16}.get(width, max(1, width // 64))


def grid_of(num_tokens: int) -> int:
    grid = int(round(math.sqrt(num_tokens)))
    if grid * grid != num_tokens:
        raise UserError(f"{num_tokens} position-embedding rows do not form a square patch grid.")
    return grid
