"""MAE / MVP-style pretraining of the ViT on toy-demonstration frames, at laptop scale.

As in MAE (He et al. 2022) and MVP (Xiao et al. 2022): 75% of the patches are dropped at random, the encoder
sees only the rest, a light decoder (here width 128, depth 2) fills in the dropped patches, and the loss is
the mean squared error on the dropped patches only, against per-patch normalised pixels. AdamW with
betas (0.9, 0.95), cosine learning rate with warm-up. The checkpoint keeps MAE's layout (encoder with timm
names + `decoder_*` + `mask_token`) in safetensors, so `load_pretrained` reads it like an MAE/MVP `.pth`.
After pretraining the encoder is frozen for control.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from lego_min.errors import UserError
from lego_min.paths import data_dir

from .pretrained import CHECKPOINT_FILE, CONFIG_FILE, load_pretrained, read_state_dict, vit_config_from_state_dict
from .vit import IMAGENET_MEAN, IMAGENET_STD, Block, ViT, ViTConfig, preprocess_images, sincos_pos_embed


def patchify(pixels: torch.Tensor, patch_size: int) -> torch.Tensor:
    """(B, 3, H, W) -> (B, N, p*p*3), MAE's order (row-major patches, then pixel rows, columns, channels)."""
    B, C, H, W = pixels.shape
    g, p = H // patch_size, patch_size
    x = pixels.reshape(B, C, g, p, W // p, p)
    return torch.einsum("bchpwq->bhwpqc", x).reshape(B, g * (W // p), p * p * C)


def unpatchify(patches: torch.Tensor, patch_size: int) -> torch.Tensor:
    B, N, _ = patches.shape
    g, p = int(math.isqrt(N)), patch_size
    x = patches.reshape(B, g, g, p, p, 3)
    return torch.einsum("bhwpqc->bchpwq", x).reshape(B, 3, g * p, g * p)


def normalise_patches(patches: torch.Tensor, eps: float = 1e-6):
    """Per-patch standardised targets (MAE's norm_pix_loss) and the statistics to undo it."""
    mean = patches.mean(dim=-1, keepdim=True)
    var = patches.var(dim=-1, keepdim=True)
    return (patches - mean) / (var + eps) ** 0.5, mean, var


def masked_patch_loss(pred: torch.Tensor, target: torch.Tensor, masked: torch.Tensor) -> torch.Tensor:
    """Mean over masked patches of the per-patch MSE. pred, target (B,N,P); masked (B,N) bool."""
    per_patch = ((pred - target) ** 2).mean(dim=-1)
    weights = masked.to(per_patch.dtype)
    return (per_patch * weights).sum() / weights.sum().clamp(min=1.0)


class MaskedAutoencoder(nn.Module):
    """The ViT as MAE encoder plus a light decoder; names follow MAE's `models_mae.py`."""

    def __init__(self, vit: ViT, decoder_width: int = 128, decoder_depth: int = 2, decoder_heads: int = 4):
        super().__init__()
        self.vit = vit
        c = vit.config
        self.mask_token = nn.Parameter(torch.randn(1, 1, decoder_width) * 0.02)
        self.decoder_embed = nn.Linear(c.width, decoder_width)
        self.decoder_pos_embed = nn.Parameter(sincos_pos_embed(decoder_width, c.grid)[None], requires_grad=False)
        self.decoder_blocks = nn.ModuleList(Block(decoder_width, decoder_heads, 4.0, c.layer_norm_eps)
                                            for _ in range(decoder_depth))
        self.decoder_norm = nn.LayerNorm(decoder_width, eps=c.layer_norm_eps)
        self.decoder_pred = nn.Linear(decoder_width, c.patch_size**2 * 3)
        for module in (self.decoder_embed, self.decoder_pred, *self.decoder_blocks):
            module.apply(ViT._init_weights)

    def mae_state_dict(self) -> dict[str, torch.Tensor]:
        """Flat MAE layout: encoder keys at top level, decoder keys beside them."""
        return {k[4:] if k.startswith("vit.") else k: v.detach().contiguous() for k, v in self.state_dict().items()}

    def forward(self, pixels: torch.Tensor, mask_ratio: float = 0.75, generator: torch.Generator | None = None):
        """Normalised pixels (B,3,H,W) -> (loss, pred (B,N,p*p*3) in normalised-patch units, masked (B,N) bool)."""
        vit = self.vit
        patches = vit.embed_patches(pixels)
        B, N, D = patches.shape
        keep = max(1, int(round(N * (1 - mask_ratio))))
        noise = torch.rand(B, N, generator=generator, device=pixels.device)
        shuffle = noise.argsort(dim=1)  # the first `keep` are visible
        restore = shuffle.argsort(dim=1)
        visible = torch.gather(patches, 1, shuffle[:, :keep, None].expand(-1, -1, D))
        latent = vit.run_blocks(torch.cat([vit.cls_with_pos(B), visible], dim=1))

        x = self.decoder_embed(latent)
        x_patches = torch.cat([x[:, 1:], self.mask_token.expand(B, N - keep, -1)], dim=1)
        x_patches = torch.gather(x_patches, 1, restore[:, :, None].expand(-1, -1, x.shape[-1]))
        x = torch.cat([x[:, :1], x_patches], dim=1) + self.decoder_pos_embed
        for block in self.decoder_blocks:
            x = block(x)
        pred = self.decoder_pred(self.decoder_norm(x))[:, 1:]

        masked = torch.ones(B, N, dtype=torch.bool, device=pixels.device)
        masked[:, :keep] = False
        masked = torch.gather(masked, 1, restore)
        target, _, _ = normalise_patches(patchify(pixels, vit.config.patch_size))
        return masked_patch_loss(pred, target, masked), pred, masked

    @torch.no_grad()
    def reconstruct(self, pixels: torch.Tensor, mask_ratio: float = 0.75, seed: int = 0):
        """-> (masked input, reconstruction, reconstruction with visible patches pasted), images in [0,1]."""
        generator = torch.Generator(device=pixels.device).manual_seed(seed)
        _, pred, masked = self(pixels, mask_ratio, generator)
        p = self.vit.config.patch_size
        patches = patchify(pixels, p)
        _, mean, var = normalise_patches(patches)
        recon = pred * (var + 1e-6) ** 0.5 + mean  # undo the per-patch normalisation with the true statistics
        m = masked[..., None].to(pixels.dtype)
        to_unit = lambda x: (unpatchify(x, p) * _std(x) + _mean(x)).clamp(0, 1)  # noqa: E731
        return to_unit(patches * (1 - m)), to_unit(recon), to_unit(patches * (1 - m) + recon * m)


def _mean(x):
    return torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)


def _std(x):
    return torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)


@dataclass
class PretrainConfig:
    data: str  # a demo dataset folder, or "synthetic" for generated table-top scenes
    out: str | None = None  # output folder (checkpoint, config.json, figures, loss.csv); default <data_dir>/encoder
    steps: int = 2000
    batch_size: int = 64
    model: str = "tiny-128"  # a ViTConfig preset; ignored with --init (the size is the checkpoint's)
    image_size: int = 128
    init: str | None = None  # start from an MAE / MVP / timm checkpoint instead of random weights
    lr: float = 1e-3
    min_lr: float = 1e-5
    warmup_steps: int = 100
    weight_decay: float = 0.05
    mask_ratio: float = 0.75
    decoder_width: int = 128
    decoder_depth: int = 2
    decoder_heads: int = 4
    cameras: tuple[str, ...] = ()  # empty: every camera in the dataset
    frame_stride: int = 2  # consecutive frames are nearly identical; take every k-th
    max_frames: int = 20000
    synthetic_frames: int = 2000
    save_every: int = 500
    seed: int = 0
    device: str = "cpu"
    threads: int = 0  # torch CPU threads; 0 leaves torch's default
    progress: bool = True
    overwrite: bool = False  # replace an encoder already in --out (without it, pretraining refuses, as training does)


def load_training_frames(config: PretrainConfig) -> np.ndarray:
    if config.data == "synthetic":
        from .synthetic import synthetic_batch

        return synthetic_batch(config.synthetic_frames, config.image_size, seed=config.seed)[0]
    from .data import open_dataset, sample_frames

    ds = open_dataset(config.data, image_size=config.image_size)
    frames = sample_frames(ds, config.cameras or None, config.frame_stride, config.max_frames, config.seed)
    if frames.shape[1:3] != (config.image_size, config.image_size):
        raise UserError(f"dataset frames are {frames.shape[1:3]}, not {config.image_size}: pass --image-size.")
    return frames


def build_model(config: PretrainConfig) -> tuple[MaskedAutoencoder, str]:
    """The MAE; with `init` the encoder comes from that checkpoint (size included)."""
    note = "random init"
    if config.init:
        state = read_state_dict(config.init)
        vit = ViT(vit_config_from_state_dict(state, image_size=config.image_size))
        note = f"init from {config.init}: " + load_pretrained(vit, state).summary()
    else:
        vit = ViT(ViTConfig.preset(config.model, image_size=config.image_size))
    return MaskedAutoencoder(vit, config.decoder_width, config.decoder_depth, config.decoder_heads), note


def learning_rate(step: int, config: PretrainConfig) -> float:
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return config.min_lr + 0.5 * (config.lr - config.min_lr) * (1 + math.cos(math.pi * min(1.0, progress)))


def make_optimizer(model: nn.Module, config: PretrainConfig) -> torch.optim.AdamW:
    decay, no_decay = [], []
    for name, param in model.named_parameters():
        if param.requires_grad:  # biases, norms and tokens are not decayed (as in MAE)
            (no_decay if param.ndim < 2 or "token" in name else decay).append(param)
    groups = [{"params": decay, "weight_decay": config.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=config.lr, betas=(0.9, 0.95))


def save_checkpoint(out: Path, model: MaskedAutoencoder, config: PretrainConfig, step: int) -> None:
    from safetensors.torch import save_file

    out.mkdir(parents=True, exist_ok=True)
    save_file(model.mae_state_dict(), str(out / CHECKPOINT_FILE))
    meta = {
        "format": "lego-min-mae",
        "vit": model.vit.config.to_dict(),
        "decoder": {"width": config.decoder_width, "depth": config.decoder_depth, "heads": config.decoder_heads},
        "step": step,
        "pretrain": asdict(config),
    }
    (out / CONFIG_FILE).write_text(json.dumps(meta, indent=2))


def plot_reconstructions(model: MaskedAutoencoder, frames: np.ndarray, path: Path, mask_ratio: float = 0.75,
                         seed: int = 0, device: str = "cpu") -> Path:
    """PNG grid: original / masked / reconstruction / reconstruction + visible patches, one row per frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    was_training = model.training
    model.eval()
    pixels = preprocess_images(frames).to(device)
    masked, recon, pasted = model.reconstruct(pixels, mask_ratio, seed)
    model.train(was_training)
    columns = [("original", frames / 255.0), ("masked", masked), ("reconstruction", recon), ("+ visible", pasted)]
    fig, axes = plt.subplots(len(frames), 4, figsize=(8, 2 * len(frames)), squeeze=False)
    for col, (title, images) in enumerate(columns):
        for row in range(len(frames)):
            image = images[row] if isinstance(images, np.ndarray) else images[row].permute(1, 2, 0).cpu().numpy()
            axes[row, col].imshow(np.clip(image, 0, 1))
            axes[row, col].axis("off")
        axes[0, col].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_loss(rows: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot([r["step"] for r in rows], [r["loss"] for r in rows], lw=1)
    ax.set_xlabel("step")
    ax.set_ylabel("masked-patch MSE (normalised pixels)")
    ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def pretrain(config: PretrainConfig) -> Path:
    """Pretrain and write <out>/{model.safetensors, config.json, loss.csv, loss.png, reconstruction.png}."""
    from tqdm.auto import tqdm

    if not 0.0 < config.mask_ratio < 1.0:
        raise UserError(f"mask_ratio must be in (0, 1), got {config.mask_ratio}.")
    if config.steps < 1 or config.batch_size < 1:
        raise UserError("steps and batch_size must be positive.")
    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    out = Path(config.out) if config.out else data_dir() / "encoder"
    if (out / CHECKPOINT_FILE).exists() and not config.overwrite:
        raise FileExistsError(f"{out / CHECKPOINT_FILE} already holds an encoder; pass --overwrite to replace it "
                              "or another --out")
    frames = load_training_frames(config)
    model, note = build_model(config)
    from lego_min.locks import FolderLock

    # only now (a refused run, bad data or a bad --init, leaves no folder behind), and held for the whole run: a
    # second pretraining into the same --out, --overwrite or not, is refused instead of mixing two encoders' files
    with FolderLock(out, "lego-min pretrain"):
        return _pretrain_locked(config, out, frames, model, note)


def _pretrain_locked(config: PretrainConfig, out: Path, frames: np.ndarray, model, note: str) -> Path:
    from tqdm.auto import tqdm

    model.to(config.device).train()
    optimizer = make_optimizer(model, config)
    rng = np.random.default_rng(config.seed)
    preview = frames[rng.choice(len(frames), size=min(4, len(frames)), replace=False)]

    rows, start = [], time.perf_counter()
    bar = tqdm(range(config.steps), desc="pretrain", disable=not config.progress)
    bar.write(f"{len(frames)} frames, {note}")
    for step in bar:
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(step, config)
        batch = frames[rng.integers(0, len(frames), size=config.batch_size)]
        loss, _, _ = model(preprocess_images(batch).to(config.device), config.mask_ratio)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        elapsed = time.perf_counter() - start
        rows.append({"step": step, "loss": loss.item(), "lr": optimizer.param_groups[0]["lr"],
                     "images_per_s": (step + 1) * config.batch_size / elapsed})
        bar.set_postfix(loss=f"{rows[-1]['loss']:.4f}")
        if (step + 1) % config.save_every == 0 and step + 1 < config.steps:
            save_checkpoint(out, model, config, step + 1)

    save_checkpoint(out, model, config, config.steps)
    with open(out / "loss.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plot_loss(rows, out / "loss.png")
    plot_reconstructions(model, preview, out / "reconstruction.png", config.mask_ratio, device=config.device)
    return out
