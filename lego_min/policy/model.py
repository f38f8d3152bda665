"""The LEGO policy: per-step tokens from vision features + proprioception, a transformer, an action chunk.

Paper, Sec. 3.2: at every step t the visual embeddings of the policy cameras and the proprioception s_t are
concatenated along channels into one vector and projected by an MLP into a token. A transformer reads the
tokens of the past C steps and predicts, from the last token, the next K actions at once. The loss is the mean
L1 distance over the chunk. The paper's transformer is ViT-B sized (86M parameters, preset "vit-b"); our
default is small enough to train on a laptop CPU.

Shapes (B batch, C history, n cameras, D feature dim, L = 1 + N tokens per image, K chunk, A = 8):
    features (B, C, n, D)  or  tokens (B, C, n, L, D)  +  state (B, C, A)  ->  actions (B, K, A)
States and actions are in normalised units here; lego_min.policy.normalize maps to and from joint space.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn as nn
import torch.nn.functional as F

from lego_min.errors import UserError

INPUT_KINDS = ("features", "tokens")

# Transformer sizes by name: (width, depth, heads). "vit-b" is the paper's choice (Sec. 4.3, ~86M parameters).
POLICY_PRESETS: dict[str, tuple[int, int, int]] = {
    "tiny": (64, 2, 2),
    "mini": (128, 4, 4),
    "small": (256, 4, 4),
    "vit-s": (384, 12, 6),
    "vit-b": (768, 12, 12),
}


@dataclass
class PolicyConfig:
    """Size and inputs of a LegoPolicy. feature_dim / n_cams / input_kind are filled from the feature cache."""

    history: int = 16  # C: past steps the policy sees (paper: 16)
    chunk: int = 16  # K: future actions predicted at once (paper: 16)
    width: int = 256
    depth: int = 4
    heads: int = 4
    mlp_ratio: float = 4.0
    dropout: float = 0.0
    causal: bool = False  # the last token reads all C tokens either way; causal only limits the earlier ones
    feature_dim: int = 192  # D of one camera's pooled feature (the ViT width)
    n_cams: int = 2
    state_dim: int = 8  # 7 arm joints + gripper opening
    action_dim: int = 8  # 7 arm joint targets + gripper target
    input_kind: str = "features"  # "features": pooled (B,C,n,D); "tokens": (B,C,n,1+N,D) + learned AttentionPool
    attn_pool_per_camera: bool = True  # tokens only: one AttentionPool per camera (views differ) or one shared

    def __post_init__(self) -> None:
        if self.input_kind not in INPUT_KINDS:
            raise UserError(f"PolicyConfig.input_kind={self.input_kind!r}; choose one of {INPUT_KINDS}.")
        if self.width % self.heads != 0:
            raise UserError(f"PolicyConfig.width={self.width} must be divisible by heads={self.heads}.")
        for name in ("history", "chunk", "width", "depth", "heads", "feature_dim", "n_cams"):
            if getattr(self, name) < 1:
                raise UserError(f"PolicyConfig.{name}={getattr(self, name)} must be at least 1.")


def with_preset(config: PolicyConfig, name: str) -> PolicyConfig:
    """`config` with the transformer size (width, depth, heads) of a named preset of POLICY_PRESETS."""
    if name not in POLICY_PRESETS:
        raise UserError(f"unknown policy preset {name!r}; choose one of {sorted(POLICY_PRESETS)}.")
    width, depth, heads = POLICY_PRESETS[name]
    return replace(config, width=width, depth=depth, heads=heads)


def policy_config_from_preset(name: str, **overrides) -> PolicyConfig:
    """A PolicyConfig with the transformer size of a named preset ("tiny", "mini", "small", "vit-s", "vit-b")."""
    return with_preset(PolicyConfig(**overrides), name)


def chunked_l1_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean L1 over the valid steps of the chunk: pred, target (B, K, A); mask (B, K) bool, True = real action.

    Steps past an episode's end hold a repeated final action; the mask keeps them out of the mean so short
    episodes do not teach the policy to stand still. Every dimension of a valid step counts equally (1/(K*A)).
    """
    weights = mask.to(pred.dtype).unsqueeze(-1)  # (B, K, 1)
    total = ((pred - target).abs() * weights).sum()
    count = weights.sum() * pred.shape[-1]
    return total / count.clamp_min(1.0)


class SelfAttention(nn.Module):
    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.heads = config.heads
        self.qkv = nn.Linear(config.width, 3 * config.width)
        self.proj = nn.Linear(config.width, config.width)
        self.dropout = config.dropout
        self.causal = config.causal

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, T, W = x.shape
        q, k, v = self.qkv(x).view(B, T, 3, self.heads, W // self.heads).permute(2, 0, 3, 1, 4)
        dropout = self.dropout if self.training else 0.0
        y = F.scaled_dot_product_attention(q, k, v, dropout_p=dropout, is_causal=self.causal)
        return self.proj(y.transpose(1, 2).reshape(B, T, W))


class Block(nn.Module):
    """Pre-norm transformer block (as in ViT and nanoGPT)."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        hidden = int(config.width * config.mlp_ratio)
        self.norm1 = nn.LayerNorm(config.width)
        self.attn = SelfAttention(config)
        self.norm2 = nn.LayerNorm(config.width)
        self.mlp = nn.Sequential(
            nn.Linear(config.width, hidden), nn.GELU(), nn.Linear(hidden, config.width), nn.Dropout(config.dropout)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class LegoPolicy(nn.Module):
    """History of C (vision features, state) steps -> the next K absolute (or delta) actions."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        D, W = config.feature_dim, config.width
        if config.input_kind == "tokens":
            from lego_min.vision import AttentionPool  # trained together with the policy

            n_pools = config.n_cams if config.attn_pool_per_camera else 1
            self.pools = nn.ModuleList(AttentionPool(D) for _ in range(n_pools))
        # ViT features have an arbitrary scale that changes with the encoder; a LayerNorm per camera feature
        # puts them on the same footing as the normalised state before the token projection.
        self.feature_norm = nn.LayerNorm(D)
        self.token_mlp = nn.Sequential(
            nn.Linear(config.n_cams * D + config.state_dim, W), nn.GELU(), nn.Linear(W, W)
        )
        self.pos_embed = nn.Parameter(torch.zeros(1, config.history, W))
        self.blocks = nn.ModuleList(Block(config) for _ in range(config.depth))
        self.norm = nn.LayerNorm(W)
        self.head = nn.Linear(W, config.chunk * config.action_dim)
        self.apply(self._init_weights)
        nn.init.normal_(self.pos_embed, std=0.02)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.trunc_normal_(module.weight, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def pool(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, C, n, L, D) output tokens -> (B, C, n, D) with the learned attention pool(s)."""
        B, C, n, L, D = tokens.shape
        pooled = []
        for cam in range(n):
            pool = self.pools[cam if len(self.pools) > 1 else 0]
            pooled.append(pool(tokens[:, :, cam].reshape(B * C, L, D)).view(B, C, D))
        return torch.stack(pooled, dim=2)

    def encode_steps(self, vision: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """One token per step: concat(camera features, state) -> MLP. Returns (B, C, width)."""
        cfg = self.config
        if cfg.input_kind == "tokens":
            if vision.dim() != 5:
                raise ValueError(f"input_kind='tokens' expects (B, C, n_cams, 1+N, D), got {tuple(vision.shape)}.")
            vision = self.pool(vision)
        if vision.dim() != 4 or vision.shape[2:] != (cfg.n_cams, cfg.feature_dim):
            raise ValueError(
                f"expected vision features (B, C, {cfg.n_cams}, {cfg.feature_dim}), got {tuple(vision.shape)}."
            )
        B, C = vision.shape[:2]
        x = torch.cat([self.feature_norm(vision).reshape(B, C, -1), state], dim=-1)
        return self.token_mlp(x)

    def forward(self, vision: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """vision (B, C, n, D) features or (B, C, n, L, D) tokens; state (B, C, 8) -> actions (B, K, 8)."""
        cfg = self.config
        if state.shape[1:] != (cfg.history, cfg.state_dim):
            raise ValueError(f"expected state (B, {cfg.history}, {cfg.state_dim}), got {tuple(state.shape)}.")
        x = self.encode_steps(vision, state) + self.pos_embed
        for block in self.blocks:
            x = block(x)
        last = self.norm(x[:, -1])  # the current step's token predicts the chunk
        return self.head(last).view(-1, cfg.chunk, cfg.action_dim)

