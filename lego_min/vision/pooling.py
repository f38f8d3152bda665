"""Detection pooling and the baselines behind one interface, `VisionEncoder`.

DetPool (paper Sec. 3.3): an attention mask stops all attention between object and non-object patch tokens,
and the feature is the mean of the object patch tokens at the output. Who may attend to whom (True = may):

    query \\ key     CLS   object   non-object
    CLS              yes   yes      no
    object           yes   yes      no
    non-object       no    no       yes

The CLS token joins the object side, so it too is a function of the object patches only (and `cls` read from a
DetPool pass would be object-centric); object tokens may read it because it carries nothing else. Non-object
tokens only see each other: they are discarded, but they must attend to something (a fully masked row makes
softmax NaN) and every token always attends to itself, so no row is ever empty.

Fallbacks (see masks.object_patches): an object under the patch threshold keeps its largest-fraction patch; an
object with no mask pixel (out of view, occluded) gives the zero vector and `visible=False`, never NaN.

Baselines, which the paper finds generalise worse: "mean" (mean of all patch tokens), "cls" (the CLS token),
"attn" (`AttentionPool`, a learned query over all output tokens, trained with the policy). None of them
restricts attention inside the ViT.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .masks import DEFAULT_PATCH_THRESHOLD, object_patches
from .vit import ViT, preprocess_images

from lego_min.errors import UserError

POOLINGS = ("detpool", "mean", "cls", "attn")


def detpool_attention_mask(patch_mask: torch.Tensor) -> torch.Tensor:
    """bool (B, N) object patches -> bool (B, 1, 1+N, 1+N) SDPA mask (True = query row may attend key column)."""
    B = patch_mask.shape[0]
    cls = torch.ones(B, 1, dtype=torch.bool, device=patch_mask.device)
    side = torch.cat([cls, patch_mask.bool()], dim=1)  # True = object side (CLS included)
    allowed = side[:, :, None] == side[:, None, :]  # same side <=> may attend; the diagonal is always True
    return allowed[:, None]


def masked_mean(tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of tokens (B, N, D) where mask (B, N) is True; zeros for a row with no True entry."""
    weights = mask.to(tokens.dtype)[..., None]
    return (tokens * weights).sum(dim=1) / weights.sum(dim=1).clamp(min=1.0)


class AttentionPool(nn.Module):
    """One learned query attending over output tokens (B, L, D) -> (B, D). Trained with the policy.

    It is multi-head attention of one query q over the LayerNormed tokens n_i, computed in an order that is
    ~D times cheaper. With one query, the keys and values need never be formed:
        score_ih = q_h . (W_kh n_i + b_kh) = n_i . (W_kh^T q_h) + const     (the const cancels in the softmax)
        out_h    = sum_i a_ih (W_vh n_i + b_vh) = W_vh (sum_i a_ih n_i) + b_vh   (the weights a_ih sum to 1)
    and n_i = g * xhat_i + b (the LayerNorm's gain and bias on the standardised token) moves outside the sums
    the same way. What is left per image is two (L x D) @ (D x heads) products instead of the (L x D) @ (D x 2D)
    key/value projection: that is what makes training the attention-pooling policy on stored tokens affordable.
    `reference_forward` is the textbook computation; the tests check that both agree.
    """

    def __init__(self, dim: int, heads: int = 1):
        super().__init__()
        if dim % heads:
            raise UserError(f"dim {dim} is not divisible by heads {heads}.")
        self.heads = heads
        self.query = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        self.norm = nn.LayerNorm(dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, tokens: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        """key_mask: optional bool (B, L), True = may be attended (keep at least one True per row)."""
        B, L, D = tokens.shape
        H, dh = self.heads, D // self.heads
        w_key, w_value = self.kv.weight[:D].view(H, dh, D), self.kv.weight[D:].view(H, dh, D)
        query = self.query.view(H, dh)
        key_directions = torch.einsum("hc,hcd->dh", query, w_key) * self.norm.weight[:, None] / math.sqrt(dh)
        standardised = F.layer_norm(tokens, (D,), eps=self.norm.eps)  # xhat: the LayerNorm without g and b
        scores = standardised @ key_directions  # (B, L, H)
        if key_mask is not None:
            scores = scores.masked_fill(~key_mask[:, :, None], float("-inf"))
        weights = scores.softmax(dim=1)
        pooled = weights.transpose(1, 2) @ standardised  # (B, H, D): sum_i a_ih xhat_i
        pooled = pooled * self.norm.weight + self.norm.bias  # = sum_i a_ih n_i
        values = torch.einsum("bhd,hcd->bhc", pooled, w_value) + self.kv.bias[D:].view(H, dh)
        return self.proj(values.reshape(B, D))

    def reference_forward(self, tokens: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        """The same pooling, computed as scaled dot-product attention over projected keys and values."""
        B, L, D = tokens.shape
        k, v = self.kv(self.norm(tokens)).view(B, L, 2, self.heads, D // self.heads).permute(2, 0, 3, 1, 4)
        q = self.query.expand(B, -1, -1).view(B, 1, self.heads, D // self.heads).transpose(1, 2)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)  # (B, heads, 1, D/heads)
        return self.proj(out.transpose(1, 2).reshape(B, D))


@dataclass
class EncoderOutput:
    features: torch.Tensor  # (B, D) pooled feature, or (B, 1+N, D) tokens
    visible: torch.Tensor  # (B,) bool: the object has at least one mask pixel (always True without masks)
    patch_mask: torch.Tensor | None  # (B, N) bool object patches used (None for the full-scene poolings)


class VisionEncoder(nn.Module):
    """A ViT plus a pooling: `encoder(images, masks) -> (B, D)`; `encoder.tokens(images, masks) -> (B, 1+N, D)`.

    images: uint8 (B,H,W,3) or float (B,3,H,W) in [0,1] (ImageNet-normalised inside); masks: bool (B,H,W),
    needed for "detpool" and ignored by the others.
    """

    def __init__(self, vit: ViT, pooling: str = "detpool", patch_threshold: float = DEFAULT_PATCH_THRESHOLD,
                 attention_pool: AttentionPool | None = None):
        super().__init__()
        if pooling not in POOLINGS:
            raise UserError(f"unknown pooling {pooling!r}; choose one of {POOLINGS}.")
        self.vit = vit
        self.pooling = pooling
        self.patch_threshold = patch_threshold
        if pooling == "attn":
            self.attention_pool = attention_pool or AttentionPool(vit.config.width)

    @property
    def dim(self) -> int:
        return self.vit.config.width

    def freeze(self) -> "VisionEncoder":
        """Freeze the ViT for control (the paper keeps its pretrained encoder fixed); an AttentionPool stays
        trainable. Returns self, in eval mode."""
        self.vit.requires_grad_(False)
        return self.eval()

    def _run(self, images, masks) -> EncoderOutput:
        device = self.vit.cls_token.device
        pixels = preprocess_images(images, self.vit.config.image_size).to(device)
        B = len(pixels)
        if self.pooling != "detpool":
            return EncoderOutput(self.vit(pixels), torch.ones(B, dtype=torch.bool, device=device), None)
        if masks is None:
            raise UserError("pooling='detpool' needs the target object's masks (B,H,W) bool.")
        masks = torch.as_tensor(masks, device=device)
        if masks.ndim == 2:
            masks = masks[None]
        if masks.shape != (B, *pixels.shape[-2:]):
            raise UserError(f"masks must be (B,H,W)={(B, *pixels.shape[-2:])} to match the images, "
                             f"got {tuple(masks.shape)}.")
        patch_mask, visible = object_patches(masks, self.vit.config.patch_size, self.patch_threshold)
        tokens = self.vit(pixels, detpool_attention_mask(patch_mask))
        return EncoderOutput(tokens, visible, patch_mask)

    def tokens(self, images, masks=None) -> torch.Tensor:
        """All output tokens (B, 1+N, D) under this pooling's attention rule (full attention except DetPool)."""
        return self._run(images, masks).features

    def pool(self, tokens: torch.Tensor, patch_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Output tokens (B, 1+N, D) -> feature (B, D) for this pooling."""
        if self.pooling == "detpool":
            return masked_mean(tokens[:, 1:], patch_mask)
        if self.pooling == "mean":
            return tokens[:, 1:].mean(dim=1)
        if self.pooling == "cls":
            return tokens[:, 0]
        return self.attention_pool(tokens)

    def encode(self, images, masks=None) -> EncoderOutput:
        """Pooled features (B, D) with the `visible` flag."""
        out = self._run(images, masks)
        return EncoderOutput(self.pool(out.features, out.patch_mask), out.visible, out.patch_mask)

    def forward(self, images, masks=None) -> torch.Tensor:
        return self.encode(images, masks).features
