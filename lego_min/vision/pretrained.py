"""Load encoder weights: MAE / MVP `.pth`, timm state dicts, and this kit's own pretraining checkpoints.

Formats understood (nothing is ever downloaded; point at a file you have):
  * MAE / MVP `.pth`: `{"model": state_dict, ...}` with timm names; MAE's decoder (`decoder_*`, `mask_token`)
    is ignored and reported.
  * timm / torchvision-style ViT state dicts (`.pth`, `.bin`, `.safetensors`), optionally under "state_dict"
    or with a "module." prefix; classifier weights (`head.*`, `fc_norm.*`) are ignored and reported.
  * a folder written by `lego_min.vision.mae.pretrain` (config.json + model.safetensors, MAE layout).
The position embedding is interpolated (bicubic on the patch grid, CLS row kept) when the checkpoint was
trained at another image size.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F

from .vit import ViT, ViTConfig, default_heads, grid_of

from lego_min.errors import UserError

# Keys that belong to something other than the encoder: MAE's decoder, classifier heads, distillation tokens.
IGNORED_PREFIXES = ("decoder_", "mask_token", "head.", "head_dist.", "fc_norm.", "pre_logits.", "dist_token")
CHECKPOINT_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


@dataclass
class LoadReport:
    loaded: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)  # decoder / head weights we do not use
    pos_embed_resized: tuple[int, int] | None = None  # (checkpoint grid, model grid) when interpolated

    def summary(self) -> str:
        text = f"loaded {len(self.loaded)} tensors"
        if self.ignored:
            groups = sorted({k.split(".")[0] for k in self.ignored})
            text += f", ignored {len(self.ignored)} ({', '.join(groups)})"
        if self.pos_embed_resized:
            a, b = self.pos_embed_resized
            text += f", pos_embed interpolated {a}x{a} -> {b}x{b}"
        return text


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """Read any supported file (or pretrain folder) into a flat name -> tensor dict, wrappers removed."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_FILE
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}: pass a .pth/.safetensors file or a `lego-min pretrain` "
                                "output folder.")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # safetensors' and torch's errors for a cut or foreign file: name the file
        # the error's type only: torch's text is eight lines of advice about weights_only that does not apply here
        raise UserError(f"{path} is not a checkpoint lego-min can read ({type(error).__name__}): it is truncated or not "
                         "a weights file; copy it again, or pass another checkpoint") from None
    for wrapper in ("model", "state_dict", "module"):  # MAE/MVP save {"model": ...}; Lightning "state_dict"
        if isinstance(state, dict) and isinstance(state.get(wrapper), dict):
            state = state[wrapper]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise UserError(f"{path} does not hold a state dict of tensors (found {type(state).__name__}).")
    prefixes = ("module.", "encoder.", "backbone.")
    for prefix in prefixes:
        if any(k.startswith(prefix + "patch_embed") for k in state):
            state = {k[len(prefix):] if k.startswith(prefix) else k: v for k, v in state.items()}
    return state


def vit_config_from_state_dict(state: dict[str, torch.Tensor], image_size: int | None = None,
                               heads: int | None = None) -> ViTConfig:
    """Infer the ViT size from the weights (heads from the standard sizes unless given)."""
    if "patch_embed.proj.weight" not in state or "pos_embed" not in state:
        raise UserError("state dict has no 'patch_embed.proj.weight' / 'pos_embed': not a timm-named ViT.")
    width, _, patch, _ = state["patch_embed.proj.weight"].shape
    depth = 1 + max(int(k.split(".")[1]) for k in state if k.startswith("blocks."))
    mlp_hidden = state["blocks.0.mlp.fc1.weight"].shape[0]
    rows = state["pos_embed"].shape[1]
    native = grid_of(rows if _is_square(rows) else rows - 1) * patch
    return ViTConfig(image_size=image_size or native, patch_size=patch, width=width, depth=depth,
                     heads=heads or default_heads(width), mlp_ratio=mlp_hidden / width)


def interpolate_pos_embed(pos_embed: torch.Tensor, grid: int) -> torch.Tensor:
    """(1, 1+M, D) -> (1, 1+grid*grid, D): bicubic on the patch grid, CLS row unchanged."""
    cls, patches = pos_embed[:, :1], pos_embed[:, 1:]
    old = grid_of(patches.shape[1])
    if old == grid:
        return pos_embed
    D = patches.shape[-1]
    patches = patches.reshape(1, old, old, D).permute(0, 3, 1, 2).float()
    patches = F.interpolate(patches, size=(grid, grid), mode="bicubic", align_corners=False)
    return torch.cat([cls, patches.permute(0, 2, 3, 1).reshape(1, grid * grid, D).to(pos_embed.dtype)], dim=1)


def _is_square(n: int) -> bool:
    return int(round(n**0.5)) ** 2 == n and not _is_square_plus_one(n)


def _is_square_plus_one(n: int) -> bool:
    return n > 1 and int(round((n - 1) ** 0.5)) ** 2 == n - 1


def load_pretrained(vit: ViT, path_or_state, strict: bool = True) -> LoadReport:
    """Copy encoder weights into `vit`; returns what was loaded, ignored and interpolated.

    Raises if an encoder tensor is missing or has the wrong shape (e.g. a ViT-B checkpoint into a tiny ViT).
    """
    state = path_or_state if isinstance(path_or_state, dict) else read_state_dict(path_or_state)
    report = LoadReport()
    own = vit.state_dict()
    encoder_state, unexpected = {}, []
    for key, value in state.items():
        if key.startswith(IGNORED_PREFIXES):
            report.ignored.append(key)
        elif key in own:
            encoder_state[key] = value
        else:  # e.g. LayerScale (`ls1.gamma`) or register tokens: a ViT variant this file does not implement
            unexpected.append(key)
    if "pos_embed" in encoder_state and _is_square(encoder_state["pos_embed"].shape[1]):
        # timm's no_embed_class models keep no CLS row: give CLS a zero position, as MAE's table does
        pe = encoder_state["pos_embed"]
        encoder_state["pos_embed"] = torch.cat([torch.zeros_like(pe[:, :1]), pe], dim=1)
    if "pos_embed" in encoder_state:
        old_grid = grid_of(encoder_state["pos_embed"].shape[1] - 1)
        if old_grid != vit.config.grid:
            encoder_state["pos_embed"] = interpolate_pos_embed(encoder_state["pos_embed"], vit.config.grid)
            report.pos_embed_resized = (old_grid, vit.config.grid)
    wrong = [f"{k}: checkpoint {tuple(v.shape)} vs model {tuple(own[k].shape)}"
             for k, v in encoder_state.items() if v.shape != own[k].shape]
    missing = sorted(set(own) - set(encoder_state))
    if strict and unexpected:
        raise UserError(f"checkpoint has encoder weights this ViT does not have: {unexpected[:5]}; it is a ViT "
                         "variant lego_min.vision does not implement (pass strict=False to skip them at your risk).")
    report.ignored += unexpected
    if strict and (wrong or missing):
        hint = vit_config_from_state_dict(state) if "patch_embed.proj.weight" in state else None
        raise UserError(
            "checkpoint does not fit this ViT"
            + (f"; shape mismatches: {wrong[:3]}" if wrong else "")
            + (f"; missing: {missing[:5]}" if missing else "")
            + (f". It looks like {hint}; build the ViT with that config, or use load_encoder(path)." if hint else ".")
        )
    with torch.no_grad():
        for key, value in encoder_state.items():
            if value.shape == own[key].shape:
                own[key].copy_(value)
                report.loaded.append(key)
    return report


def load_encoder(path: str | Path, image_size: int | None = None) -> tuple[ViT, LoadReport]:
    """Build a ViT of the checkpoint's size (at `image_size`, default the checkpoint's own) and load it."""
    path = Path(path)
    config_path = (path if path.is_dir() else path.parent) / CONFIG_FILE
    if config_path.exists() and (path.is_dir() or path.name == CHECKPOINT_FILE):
        try:
            meta = json.loads(config_path.read_text())
        except json.JSONDecodeError as error:
            raise UserError(f"{config_path} is not valid JSON ({error}); restore it or pretrain the encoder again") from None
        if "vit" not in meta:
            kind = "a policy checkpoint (from `lego-min train`)" if "policy" in meta else "not an encoder's config"
            raise UserError(f"{path} is {kind}, not an encoder: pass the folder `lego-min pretrain` wrote "
                             "(its config.json has a \"vit\" entry), or an MAE / MVP / timm weights file")
        config = ViTConfig.from_dict(meta["vit"])
        if image_size is not None and image_size != config.image_size:
            config = ViTConfig.from_dict({**config.to_dict(), "image_size": image_size})
        state = read_state_dict(path)
    else:
        state = read_state_dict(path)
        config = vit_config_from_state_dict(state, image_size=image_size)
    vit = ViT(config)
    report = load_pretrained(vit, state)
    return vit.eval(), report


def state_dict_digest(module: torch.nn.Module) -> str:
    """sha256 of every tensor's name, shape, dtype and bytes: identifies the weights whatever the file format."""
    h = hashlib.sha256()
    for key, value in sorted(module.state_dict().items()):
        t = value.detach().cpu().contiguous()
        h.update(f"{key}:{tuple(t.shape)}:{t.dtype};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().data if t.numel() else b"")  # no copy
    return h.hexdigest()
