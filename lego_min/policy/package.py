"""A policy checkpoint that travels: the policy and its frozen encoder in one folder, small enough to commit.

A training checkpoint names its encoder by an absolute path on the machine that trained it (config.json
`features.encoder_checkpoint`), and that encoder folder also holds the MAE decoder, which control never uses.
`package_policy` writes

    <out>/config.json  model.safetensors  normalization.json   the policy, as `lego-min train` wrote it
    <out>/encoder/config.json  model.safetensors                the ViT only (no MAE decoder), float16 by default

and points config.json at `encoder` relative to the folder, so the folder can be moved, cloned or served.
Half precision halves the encoder's size; it is kept only if the packaged policy's actions stay within
`tolerance_rad` of the original's on a set of probe observations (else the encoder is stored in float32).
The digest in config.json is that of the weights as they load (float16 values in a float32 ViT).

    lego-min package --checkpoint data/runs/course/policies/detpool/checkpoints/last --out checkpoints/course-detpool
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lego_min.errors import UserError
from lego_min.policy.checkpoint import CONFIG_FILE, NORMALIZATION_FILE, WEIGHTS_FILE, read_config, resolve_encoder_path
from lego_min.staging import publish, staged

ENCODER_FOLDER = "encoder"


@dataclass
class PackageConfig:
    """`lego-min package`: a trained policy and its encoder in one self-contained folder."""

    checkpoint: Path
    """the policy checkpoint (e.g. <train out>/checkpoints/last)"""
    out: Path
    """the folder to write (must not exist yet, unless --overwrite and it is a package of ours)"""
    half: bool = True
    """store the encoder in float16 when the actions stay the same (within --tolerance-rad)"""
    tolerance_rad: float = 1e-3
    """largest joint-target difference allowed between the packaged and the original policy"""
    overwrite: bool = False


def is_package(folder: Path) -> bool:
    try:
        return bool(read_config(folder).get("packaged_from"))
    except (OSError, ValueError):
        return False


def package_policy(config: PackageConfig) -> Path:
    """Write the package; returns its folder."""
    from lego_min.policy.runner import PolicyRunner
    from lego_min.vision.pretrained import load_encoder

    source, out = Path(config.checkpoint), Path(config.out)
    meta = read_config(source)
    features = resolve_encoder_path(meta.get("features", {}), source)
    if not features.get("encoder_checkpoint"):
        raise UserError(f"{source} reads no camera encoder (pooling {features.get('pooling')!r}): only a policy trained "
                        "on camera features can be packaged for a robot")
    if out.exists() and any(out.iterdir()):
        if not config.overwrite:
            raise UserError(f"{out} exists and is not empty: pass another --out, or --overwrite to replace a package")
        if not is_package(out):
            raise UserError(f"{out} is not a package written by `lego-min package`, so --overwrite will not remove it: "
                            "pass another --out")
    vit, _ = load_encoder(features["encoder_checkpoint"], image_size=features.get("image_size"))
    with staged(out, "lego-min package") as staging:  # an error removes the staging folder; out is untouched
        for name in (WEIGHTS_FILE, NORMALIZATION_FILE):
            shutil.copy2(source / name, staging / name)
        original = PolicyRunner(source)
        # float16 unless it changes what the robot would do; then float32, which must reproduce the original
        for dtype in (torch.float16, torch.float32) if config.half else (torch.float32,):
            packaged_meta = _stage_encoder(vit, staging, dtype, meta, features, source)
            difference = _largest_action_difference(original, PolicyRunner(staging))
            if difference <= config.tolerance_rad:
                break
        else:
            raise RuntimeError(f"the packaged policy's actions differ by {difference:.2e} rad from the original's in float32")
        # the runner above needed config.json; the measured difference joins it once measured
        packaged_meta["packaged_from"]["largest_action_difference_rad"] = float(difference)
        (staging / CONFIG_FILE).write_text(json.dumps(packaged_meta, indent=2))
        return publish(staging, out)  # out is empty or a package of ours (checked above)


def _stage_encoder(vit, staging: Path, dtype: torch.dtype, meta: dict, features: dict, source: Path) -> dict:
    """Write the encoder in `dtype` and the config.json pointing at it into `staging`; returns that config."""
    from lego_min.vision.pretrained import load_encoder, state_dict_digest

    shutil.rmtree(staging / ENCODER_FOLDER, ignore_errors=True)  # a float16 attempt that was not kept
    _write_encoder(vit, staging / ENCODER_FOLDER, dtype, features)
    packaged_meta = {**meta, "features": {**meta.get("features", {}), "encoder_checkpoint": ENCODER_FOLDER},
                     "packaged_from": {"checkpoint": str(source.resolve()), "encoder": features["encoder_checkpoint"],
                                       "encoder_dtype": str(dtype).removeprefix("torch.")}}
    loaded_vit, _ = load_encoder(staging / ENCODER_FOLDER, image_size=features.get("image_size"))
    packaged_meta["features"]["encoder_digest"] = state_dict_digest(loaded_vit)  # the weights as they load
    (staging / CONFIG_FILE).write_text(json.dumps(packaged_meta, indent=2))
    return packaged_meta


def _write_encoder(vit, folder: Path, dtype: torch.dtype, features: dict) -> None:
    from safetensors.torch import save_file

    folder.mkdir()
    source_config = Path(features["encoder_checkpoint"])
    source_config = (source_config if source_config.is_dir() else source_config.parent) / CONFIG_FILE
    encoder_meta = json.loads(source_config.read_text()) if source_config.exists() else {}
    encoder_meta = {**{k: v for k, v in encoder_meta.items() if k not in ("decoder",)}, "vit": vit.config.to_dict(),
                    "dtype": str(dtype).removeprefix("torch.")}
    (folder / CONFIG_FILE).write_text(json.dumps(encoder_meta, indent=2))
    save_file({k: v.detach().to(dtype).contiguous() for k, v in vit.state_dict().items()}, str(folder / WEIGHTS_FILE))


def _largest_action_difference(original, packaged, episodes: int = 2, steps: int = 12) -> float:
    """Feed both runners the same probe observations (smooth random images, a centred target mask, states
    near the rest pose) and compare their action chunks."""
    from lego_min.policy.runner import runner_embodiment
    from lego_min.sim.embodiment import PANDA

    rng = np.random.default_rng(0)
    size = int(original.config["features"].get("image_size") or 128)
    body = runner_embodiment(original)
    # joint targets only: a Panda's gripper command is a sign, a hand's drives are targets like the rest
    compared = list(body.arm_dims if body.binary_closing else range(body.action_dim))
    norm = original.normalizer
    worst = 0.0
    for _ in range(episodes):
        original.reset(), packaged.reset()
        base = rng.uniform(0, 255, (len(original.cameras), size // 8, size // 8, 3))
        for t in range(steps):
            images = np.kron(base + 10 * t, np.ones((8, 8, 1))).clip(0, 255).astype(np.uint8)
            rgb = {c: images[i] for i, c in enumerate(original.cameras)}
            mask = {c: np.zeros((size, size), bool) for c in original.cameras}
            for m in mask.values():
                m[size // 3: 2 * size // 3, size // 3: 2 * size // 3] = True
            if body.name == PANDA.name:
                state = np.concatenate([rng.normal(0, 0.1, 7), [0.04]]).astype(np.float32)
            else:  # around the training states
                state = (norm.state_offset + norm.state_scale * rng.normal(0, 0.1, body.state_dim)).astype(np.float32)
            a, b = original.act(rgb, mask, state), packaged.act(rgb, mask, state)
            worst = max(worst, float(np.abs(a[:, compared] - b[:, compared]).max()))
    return worst


def run(argv: list[str], prog: str) -> int:
    import tyro

    config = tyro.cli(PackageConfig, args=argv, prog=prog)
    out = package_policy(config)
    info = read_config(out)["packaged_from"]
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"packaged {config.checkpoint} -> {out} ({size / 1e6:.1f} MB, encoder {info['encoder_dtype']}, actions within "
          f"{info['largest_action_difference_rad']:.1e} rad of the original's)")
    return 0
