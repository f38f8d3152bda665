"""A policy ensemble: policies trained alike from different seeds, their action chunks averaged.

Chapter 5's ladder found that at course scale *which* validation toys a policy grasps changes from one
training to the next far more than *how many*: two oracle policies of different widths share 3 of their 11
and 12 successes, the course DetPool policy and its retraining with another seed 8 of 16 and 13. If much of
the error were the training's own noise, an average of several trainings' predictions would cancel part of
it (a deep ensemble; Lakshminarayanan et al. 2017). Every member reads the same observation history through
the same frozen encoder, so the encoder runs once per step and only the small policy heads multiply.

An ensemble is a checkpoint folder whose config.json is its first member's with "members" listing the member
checkpoints (their action modes may differ: each member's runner returns joint targets) and "runner" naming
EnsembleRunner, so `load_policy_runner` -- and with it `lego-min eval`, `serve` and `deploy` -- takes it
like any other checkpoint. The gripper command is averaged too and, as for a single policy, the evaluation
and the safety layer send its sign.

Measured on chapter 5's ladder: four oracle policies averaged grasp 9 of the 48 validation toys, fewer than
three of their members (11, 12, 12, 8). Retrained policies disagree about where the grasp is, and the mean of
two grasps is no grasp; an ensemble helps where members scatter around one answer, not here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego_min.errors import UserError
from lego_min.policy.checkpoint import read_config
from lego_min.policy.runner import PolicyRunner

RUNNER = "lego_min.experiments.ensemble:EnsembleRunner"
# what every member must share: the same inputs, read the same way, and the same outputs
SHARED_FEATURES = ("encoder_digest", "pooling", "cameras", "image_size", "oracle_octaves")
SHARED_POLICY = ("history", "chunk", "state_dim", "action_dim", "n_cams", "feature_dim", "input_kind")


def is_ensemble(checkpoint_dir: str | Path) -> bool:
    """The folder holds an ensemble's config.json (a damaged one raises read_config's message)."""
    return (Path(checkpoint_dir) / "config.json").exists() and read_config(checkpoint_dir).get("runner") == RUNNER


def write_ensemble(members: list[str | Path], out: str | Path) -> Path:
    """Write an ensemble checkpoint folder `out` over the given policy checkpoints; returns `out`."""
    members = [Path(m).resolve() for m in members]
    if len(members) < 2:
        raise UserError(f"an ensemble needs at least two member checkpoints, got {len(members)}.")
    configs = [read_config(m) for m in members]
    for member, config in zip(members[1:], configs[1:]):
        for section, keys in (("features", SHARED_FEATURES), ("policy", SHARED_POLICY)):
            for key in keys:
                theirs, ours = (_setting(c, section, key) for c in (config, configs[0]))
                if theirs != ours:
                    raise UserError(
                        f"{member} differs from {members[0]} in {section}.{key} ({theirs!r} vs {ours!r}): "
                        "ensemble members must read the same features and predict the same chunks."
                    )
    out = Path(out)
    if (out / "model.safetensors").exists():
        raise FileExistsError(f"{out} holds a single policy checkpoint; write the ensemble into another folder.")
    out.mkdir(parents=True, exist_ok=True)
    config = {**configs[0], "members": [str(m) for m in members], "runner": RUNNER}
    (out / "config.json").write_text(json.dumps(config, indent=2))
    return out


def _setting(config: dict, section: str, key: str):
    """A checkpoint's setting; the oracle's octaves default as the runner defaults them (older checkpoints lack it)."""
    from lego_min.policy.oracle import OCTAVES

    default = OCTAVES if key == "oracle_octaves" and config.get("features", {}).get("pooling") == "oracle" else None
    return config.get(section, {}).get(key, default)


class EnsembleRunner:
    """PolicyRunner's interface over several members: one encoder call per step, the members' chunks averaged."""

    def __init__(self, checkpoint_dir: str | Path, encoder=None, device: str = "cpu"):
        self.config = read_config(checkpoint_dir)
        paths = self.config["members"]
        missing = [p for p in paths if not (Path(p) / "config.json").exists()]
        if missing:
            raise FileNotFoundError(f"ensemble {checkpoint_dir} lists member checkpoints that do not exist: {missing}")
        first = PolicyRunner(paths[0], encoder=encoder, device=device)
        self.members = [first] + [PolicyRunner(p, encoder=first.encoder, device=device) for p in paths[1:]]
        self.encoder, self.cameras, self.policy_config = first.encoder, first.cameras, first.policy_config
        self.model, self.state_dim = first.model, first.state_dim

    @property
    def history(self) -> int:
        return self.policy_config.history

    def reset(self) -> None:
        for member in self.members:
            member.reset()

    def encode(self, rgb: dict, mask: dict):
        return self.members[0].encode(rgb, mask)

    def observe_features(self, vision, state) -> None:
        for member in self.members:
            member.observe_features(vision, state)

    def observe(self, rgb: dict, mask: dict, state) -> None:
        self.observe_features(self.encode(rgb, mask), state)

    def act_features(self, vision, state) -> np.ndarray:
        """The members' (K, 8) absolute joint chunks, averaged step by step."""
        return np.mean([member.act_features(vision, state) for member in self.members], axis=0).astype(np.float32)

    def act(self, rgb: dict, mask: dict, state) -> np.ndarray:
        return self.act_features(self.encode(rgb, mask), state)


@dataclass
class EnsembleConfig:
    """`lego-min ensemble --members CKPT CKPT ... --out DIR`."""

    members: tuple[Path, ...]
    """policy checkpoints trained alike on the same features (e.g. `lego-min train --seed 0`, `--seed 1`, ...)"""
    out: Path
    """folder for the ensemble (its config.json); evaluate it with `lego-min eval --checkpoint DIR`"""


def run(argv: list[str], prog: str) -> int:
    import tyro

    config = tyro.cli(EnsembleConfig, args=argv, prog=prog)
    out = write_ensemble(list(config.members), config.out)
    print(f"wrote {out / 'config.json'}: an ensemble of {len(config.members)} policies")
    return 0
