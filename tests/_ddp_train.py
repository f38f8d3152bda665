"""Run by tests/test_policy.py under torchrun: train on synthetic features; each rank reports its final weights."""

import hashlib
import os
import sys
from pathlib import Path

import torch

from lego_min.policy import LegoPolicy, PolicyConfig, TrainConfig, train
from lego_min.policy.data import synthetic_features

seen: list[LegoPolicy] = []


def remember_policy(module, args, output):
    if isinstance(module, LegoPolicy) and not seen:
        seen.append(module)


def main(out: str) -> None:
    torch.nn.modules.module.register_module_forward_hook(remember_policy)
    config = TrainConfig(out=Path(out) / "policy", preset="tiny", policy=PolicyConfig(history=4, chunk=4), steps=6,
                         batch_size=8, num_threads=1, progress=False)
    train(config, source=synthetic_features(n_episodes=4, length=20, feature_dim=16))
    # each rank trained on other windows of the batch; only the gradient averaging keeps their weights equal
    digest = hashlib.sha256()
    for name, tensor in sorted(seen[0].state_dict().items()):
        digest.update(name.encode() + tensor.detach().cpu().numpy().tobytes())
    (Path(out) / f"rank{os.environ['RANK']}.sha").write_text(digest.hexdigest())


if __name__ == "__main__":
    main(sys.argv[1])
