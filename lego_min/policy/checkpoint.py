"""Policy checkpoints, LeRobot style: one folder per saved step.

    <checkpoint>/config.json          policy config, training config, what the features came from
    <checkpoint>/model.safetensors    the weights
    <checkpoint>/normalization.json   state/action statistics of the training set
    <checkpoint>/training_state.pt    optimizer + scheduler + step, for --resume (not needed to run the policy)

A checkpoint that does not fit the code or the data fails with an error that names what differs.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from lego_min.errors import UserError
from lego_min.policy.model import LegoPolicy, PolicyConfig
from lego_min.policy.normalize import Normalizer

FORMAT_VERSION = 1
CONFIG_FILE, WEIGHTS_FILE, NORMALIZATION_FILE, TRAINING_STATE_FILE = (
    "config.json",
    "model.safetensors",
    "normalization.json",
    "training_state.pt",
)


class CheckpointMismatchError(UserError):
    """The checkpoint and the code, config or data disagree; the message says where."""


def save_checkpoint(
    path: Path, model: LegoPolicy, normalizer: Normalizer, config: dict, training_state: dict | None = None
) -> Path:
    """Write the checkpoint folder; `config` is stored as config.json with the policy config added."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    full = {"type": "lego_policy", "format_version": FORMAT_VERSION, **config, "policy": dataclasses.asdict(model.config)}
    (path / CONFIG_FILE).write_text(json.dumps(full, indent=2, default=str))
    save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(path / WEIGHTS_FILE))
    normalizer.save(path / NORMALIZATION_FILE)
    if training_state is not None:
        torch.save(training_state, path / TRAINING_STATE_FILE)
    return path


def read_config(path: Path) -> dict:
    """config.json of a checkpoint folder."""
    file = Path(path) / CONFIG_FILE
    if not file.exists():
        if (Path(path) / "checkpoints" / "last" / CONFIG_FILE).exists():
            raise FileNotFoundError(f"{path} is a training output folder; pass its checkpoint: {Path(path) / 'checkpoints' / 'last'}")
        raise FileNotFoundError(f"{file} not found: {path} is not a policy checkpoint folder (see `lego-min train`).")
    try:
        config = json.loads(file.read_text())
    except json.JSONDecodeError as error:
        raise UserError(f"{file} is not valid JSON ({error}): the checkpoint is damaged; use another one "
                         "(e.g. an earlier step under checkpoints/) or train again") from None
    if config.get("type") != "lego_policy":
        raise CheckpointMismatchError(f"{file} is not a lego_policy config (type={config.get('type')!r}).")
    return config


def _file_digest(path: Path) -> str | None:
    """sha256 of a file's bytes (a checkpoint's weights), or None when it does not exist."""
    import hashlib

    if not path.is_file():
        return None
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def weights_digest(checkpoint: Path) -> str | None:
    """The policy's weights digest; for a folder combining several checkpoints ("members" in its config.json,
    lego_min.experiments.ensemble), one digest over theirs."""
    members = read_config(checkpoint).get("members")
    if not members:
        return _file_digest(checkpoint / "model.safetensors")
    return "+".join(str(_file_digest(Path(m) / "model.safetensors"))[:16] for m in members)


def resolve_encoder_path(features_meta: dict, checkpoint_dir: Path) -> dict:
    """features_meta with a relative encoder_checkpoint (a packaged policy's, lego_min.policy.package) made
    absolute against the checkpoint folder."""
    path = features_meta.get("encoder_checkpoint")
    if path and not Path(path).is_absolute():
        return {**features_meta, "encoder_checkpoint": str(Path(checkpoint_dir) / path)}
    return features_meta


def policy_config_from_dict(d: dict) -> PolicyConfig:
    """PolicyConfig from config.json's "policy" entry, naming unknown or missing fields."""
    fields = {f.name for f in dataclasses.fields(PolicyConfig)}
    unknown, missing = sorted(set(d) - fields), sorted(fields - set(d))
    if unknown:
        raise CheckpointMismatchError(
            f"checkpoint policy config has fields this code does not know: {unknown}; it was written by another "
            "version of lego_min.policy."
        )
    if missing:
        raise CheckpointMismatchError(f"checkpoint policy config lacks fields {missing}; it is from another version.")
    return PolicyConfig(**d)


def config_differences(saved: PolicyConfig, current: PolicyConfig) -> list[str]:
    """'field: saved -> current' for every policy-config field that differs."""
    a, b = dataclasses.asdict(saved), dataclasses.asdict(current)
    return [f"{k}: {a[k]!r} (checkpoint) vs {b[k]!r} (now)" for k in a if a[k] != b[k]]


def load_state_dict_strict(model: LegoPolicy, weights: dict[str, torch.Tensor], source: str) -> None:
    """Load weights, listing missing keys, unexpected keys and shape mismatches instead of a bare KeyError."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(weights))
    unexpected = sorted(set(weights) - set(expected))
    shapes = [
        f"{k}: {tuple(weights[k].shape)} in checkpoint vs {tuple(expected[k].shape)} in model"
        for k in sorted(set(expected) & set(weights))
        if weights[k].shape != expected[k].shape
    ]
    problems = []
    if missing:
        problems.append(f"missing keys {missing[:8]}{' ...' if len(missing) > 8 else ''}")
    if unexpected:
        problems.append(f"unexpected keys {unexpected[:8]}{' ...' if len(unexpected) > 8 else ''}")
    if shapes:
        problems.append("shape mismatches: " + "; ".join(shapes[:8]))
    if problems:
        raise CheckpointMismatchError(
            f"weights in {source} do not match the policy built from its config.json: " + " | ".join(problems)
        )
    model.load_state_dict(weights)


def load_policy(path: Path, feature_dim: int | None = None, n_cams: int | None = None):
    """(model in eval mode, config dict, Normalizer) from a checkpoint folder.

    feature_dim / n_cams: what the caller will feed; a checkpoint trained on other features is refused.
    """
    path = Path(path)
    config = read_config(path)
    policy_config = policy_config_from_dict(config["policy"])
    for name, given in (("feature_dim", feature_dim), ("n_cams", n_cams)):
        saved = getattr(policy_config, name)
        if given is not None and given != saved:
            raise CheckpointMismatchError(
                f"checkpoint {path} was trained with {name}={saved} but the features given have {name}={given} "
                f"(features recorded in config.json: {config.get('features', {})}); use the encoder and pooling "
                "it was trained with, or train a policy on these features."
            )
    weights_file = path / WEIGHTS_FILE
    if not weights_file.exists():
        raise FileNotFoundError(f"{weights_file} not found: the checkpoint is incomplete.")
    model = LegoPolicy(policy_config)
    try:
        weights = load_file(str(weights_file))
    except Exception as error:  # a cut or foreign file: name it instead of a Rust traceback
        raise UserError(f"{weights_file} cannot be read ({type(error).__name__}: {error}); the checkpoint is damaged: "
                         "use another one (an earlier step under checkpoints/) or train again") from None
    load_state_dict_strict(model, weights, str(weights_file))
    model.eval()
    return model, config, Normalizer.load(path / NORMALIZATION_FILE)
