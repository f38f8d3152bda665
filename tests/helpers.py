"""What several test modules build: a tiny checkpoint, a tiny training config, a demo folder on disk.

Test modules import these from here, never from each other.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lego_min.policy import PolicyConfig, TrainConfig
from lego_min.vision.synthetic import synthetic_batch

TINY = PolicyConfig(width=32, depth=1, heads=2, history=4, chunk=3, feature_dim=16)


def tiny_train_config(out: Path, **overrides) -> TrainConfig:
    fields = dict(out=out, steps=30, batch_size=16, num_threads=1, progress=False, policy=TINY)
    fields.update(overrides)
    return TrainConfig(**fields)


def make_tiny_checkpoint(root, pooling="detpool", image_size=64, body="panda"):
    """A random-weight encoder and policy saved the way `lego-min pretrain` / `lego-min train` would, for the
    Panda or another body of lego_min.sim.embodiment (its state and action sizes, recorded in config.json)."""
    import torch
    from safetensors.torch import save_file

    from lego_min.policy import LegoPolicy, Normalizer, policy_config_from_preset, save_checkpoint
    from lego_min.vision.vit import ViT, ViTConfig

    Path(root).mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    vit = ViT(ViTConfig(image_size=image_size, patch_size=16, width=64, depth=1, heads=1))
    encoder = root / "encoder.safetensors"
    save_file({k: v.contiguous() for k, v in vit.state_dict().items()}, str(encoder))
    kind = "tokens" if pooling == "attn" else "features"
    from lego_min.sim.embodiment import embodiment

    layout = embodiment(body)
    config = policy_config_from_preset("tiny", feature_dim=64, n_cams=2, input_kind=kind, history=4, chunk=8,
                                       state_dim=layout.state_dim, action_dim=layout.action_dim)
    # statistics around the body's rest pose, so the untrained policy commands plausible joint targets
    if body == "panda":
        rest = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4, 0.08], np.float32)
    else:
        rest = np.zeros(layout.state_dim, np.float32)  # the floating hand at its base pose, the drives open
    states = rest + 0.05 * np.random.default_rng(0).normal(size=(64, layout.state_dim)).astype(np.float32)
    features = {"encoder_checkpoint": str(encoder), "pooling": pooling, "image_size": image_size, "cameras": ["left", "right"]}
    return save_checkpoint(root / "policy", LegoPolicy(config), Normalizer.fit(states, states, minmax_dims=layout.closing_dims),
                           {"features": features, **({} if body == "panda" else {"embodiment": body})})


def write_demo_folder(root: Path, lengths=(3, 2)) -> Path:
    """A tiny dataset in the documented on-disk layout (index.json + observations_128.h5), read by DemoDataset."""
    import h5py

    root.mkdir(parents=True, exist_ok=True)
    records = []
    with h5py.File(root / "observations_128.h5", "w") as f:
        for i, n in enumerate(lengths):
            group = f.create_group(f"traj_{i}")
            for c, camera in enumerate(("left", "right", "wrist")):
                rgb, mask = synthetic_batch(n, 128, seed=100 * i + c)
                group.create_dataset(f"rgb/{camera}", data=rgb)
                group.create_dataset(f"mask/{camera}", data=mask)
            group.create_dataset("state", data=np.zeros((n, 8), np.float32))
            group.create_dataset("action", data=np.ones((n, 8), np.float32))
            records.append({"episode_id": i, "toy_id": f"toy{i}", "n_primitives": 1, "demo_index": 0, "length": n})
    (root / "index.json").write_text(json.dumps(records))
    return root


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def interrupt_deploy_waiting_for_a_server(signum: int, out: Path, objects: str = "061_foam_brick") -> tuple[int, str]:
    """`lego-min deploy` against an address where no server answers, stopped by `signum` while it retries the
    connection: (exit status, stderr). Issue 40 §5's case, for tests/test_interrupts.py and the bad-inputs report."""
    import signal
    import subprocess
    import sys
    import time

    command = [sys.executable, "-m", "lego_min.cli", "deploy", "--server", f"ws://127.0.0.1:{free_port()}",
               "--objects", objects, "--connect-timeout", "120", "--out", str(out)]
    # as from a terminal: a job started in the background by a non-interactive shell (CI's) inherits an ignored SIGINT
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(4)  # importing, then retrying the connection
    return signal_until_it_ends(process, signum)


def signal_until_it_ends(process, signum: int) -> tuple[int, str]:
    """Send `signum` to a running `lego-min` subprocess (stderr piped) until it exits: (exit status, stderr)."""
    import subprocess

    for _ in range(10):  # a signal that lands inside a third-party import's bare `except:` is lost: press again
        process.send_signal(signum)
        try:
            process.wait(timeout=4)
            break
        except subprocess.TimeoutExpired:
            continue
    _, err = process.communicate(timeout=60)
    return process.returncode, err
