"""Benchmark the LEGO policy on this CPU: inference per control step, and training throughput.

    python benchmarks/bench_policy.py [--threads 1] [--preset mini] [--features DIR] [--steps 30]

1. Inference per control step, as in closed-loop evaluation: `PolicyRunner.act` on two 128 px cameras with
   DetPool through the default ViT (lego_min.vision, width 192, depth 6) and the policy (C=16, K=16).
   Target: <= 20 ms a step. Weights are random: the time does not depend on their values.
2. Training samples (windows) per second from a feature cache (`--features`, else a synthetic in-memory one
   of the same shapes): batch gathering + forward + backward + AdamW step.

Results go to <data_dir>/benchmarks/policy.json. On a shared machine the numbers depend on the load, which
is printed with them.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
import torch

from _timing import timed  # benchmarks/_timing.py (scripts run from this folder)


def make_checkpoint(out, preset: str, feature_dim: int) -> "Path":  # noqa: F821
    from lego_min.policy import PolicyConfig, TrainConfig, synthetic_features, train

    source = synthetic_features(n_episodes=2, length=20, feature_dim=feature_dim)
    source.meta["pooling"] = "detpool"  # stands in for DetPool features: the runner checks the encoder matches
    config = TrainConfig(out=out, preset=preset, policy=PolicyConfig(), steps=1, batch_size=8, overwrite=True, progress=False,
                         num_threads=torch.get_num_threads())
    return train(config, source=source)


def bench_inference(checkpoint, repeats: int) -> dict:
    from lego_min.policy import PolicyRunner
    from lego_min.vision import ViT, ViTConfig, VisionEncoder
    from lego_min.vision.synthetic import synthetic_scene

    encoder = VisionEncoder(ViT(ViTConfig()), "detpool").eval()
    runner = PolicyRunner(checkpoint, encoder=encoder)
    scenes = {cam: synthetic_scene(i, 128) for i, cam in enumerate(("left", "right"))}
    rgb = {cam: s[0] for cam, s in scenes.items()}
    mask = {cam: s[1] for cam, s in scenes.items()}
    state = np.zeros(8, dtype=np.float32)
    with torch.inference_mode():
        total, total_cpu = timed(lambda: runner.act(rgb, mask, state), repeats)
        encode, _ = timed(lambda: runner.encode(rgb, mask), repeats)
        features = runner.encode(rgb, mask)
        policy, _ = timed(lambda: runner.act_features(features, state), repeats)
    return {
        "act_ms_median": float(np.median(total)),
        "act_ms_p90": float(np.percentile(total, 90)),
        "act_cpu_ms_median": float(np.median(total_cpu)),
        "encoder_two_cameras_ms_median": float(np.median(encode)),
        "policy_only_ms_median": float(np.median(policy)),
        "policy_parameters_M": runner.model.num_parameters() / 1e6,
    }


def bench_training(source, preset: str, batch_size: int, steps: int) -> dict:
    from lego_min.policy import LegoPolicy, PolicyConfig, TrainConfig, WindowDataset, chunked_l1_loss
    from lego_min.policy.model import with_preset
    from lego_min.policy.train import batch_indices, build_optimizer

    config = PolicyConfig()
    dataset = WindowDataset(source, config.history, config.chunk)
    dataset.fit_normalizer()
    config = with_preset(PolicyConfig(feature_dim=dataset.feature_dim, n_cams=dataset.n_cams,
                                      input_kind=dataset.input_kind), preset)
    model = LegoPolicy(config)
    optimizer = build_optimizer(model, TrainConfig())
    step_counter = iter(range(10**9))

    def gather():
        return dataset.batch(batch_indices(next(step_counter), len(dataset), batch_size, 0))

    def train_step():
        batch = gather()
        loss = chunked_l1_loss(model(batch["vision"], batch["state"]), batch["action"], batch["mask"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step_ms, step_cpu_ms = timed(train_step, steps)
    gather_ms, _ = timed(gather, steps)
    return {
        "preset": preset,
        "input_kind": dataset.input_kind,
        "windows": len(dataset),
        "batch_size": batch_size,
        "step_ms_median": float(np.median(step_ms)),
        "batch_gather_ms_median": float(np.median(gather_ms)),
        "samples_per_s": float(batch_size / (np.median(step_ms) / 1000)),
        "samples_per_cpu_s": float(batch_size / (np.median(step_cpu_ms) / 1000)),
        "policy_parameters_M": model.num_parameters() / 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one control loop per core)")
    parser.add_argument("--preset", default="mini", help="policy size: tiny, mini (the course profile), small, vit-s, vit-b")
    parser.add_argument("--features", default=None, help="a feature cache folder (default: synthetic, D=192)")
    parser.add_argument("--repeats", type=int, default=50, help="inference repetitions")
    parser.add_argument("--steps", type=int, default=30, help="training steps timed")
    parser.add_argument("--batch-size", type=int, default=64)
    args = parser.parse_args()

    import tempfile
    from pathlib import Path

    from lego_min.paths import data_dir
    from lego_min.policy import synthetic_features
    from lego_min.policy.data import open_feature_cache

    torch.set_num_threads(args.threads)
    load = os.getloadavg()
    print(f"torch {torch.__version__}, {args.threads} thread(s), {os.cpu_count()} CPUs, load average {load[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = make_checkpoint(Path(tmp) / "policy", args.preset, feature_dim=192)
        inference = bench_inference(checkpoint, args.repeats)
    print(
        f"inference per control step ({args.preset} policy, {inference['policy_parameters_M']:.1f}M, + DetPool ViT "
        f"width 192 depth 6 on 2 x 128 px): median {inference['act_ms_median']:.1f} ms, p90 "
        f"{inference['act_ms_p90']:.1f} ms, CPU time {inference['act_cpu_ms_median']:.1f} ms (encoder {inference['encoder_two_cameras_ms_median']:.1f} ms, policy "
        f"{inference['policy_only_ms_median']:.1f} ms); target <= 20 ms"
    )
    if args.features:
        source = open_feature_cache(Path(args.features))
        name = args.features
    else:
        source = synthetic_features(n_episodes=40, length=100, feature_dim=192)
        name = "synthetic, 40 episodes x ~100 steps, D=192"
    training = bench_training(source, args.preset, args.batch_size, args.steps)
    print(
        f"training from features ({name}): {training['samples_per_s']:.0f} samples/s "
        f"({training['samples_per_cpu_s']:.0f} per CPU-second) "
        f"(step {training['step_ms_median']:.1f} ms at batch {args.batch_size}, of which batch gathering "
        f"{training['batch_gather_ms_median']:.2f} ms)"
    )
    out = data_dir() / "benchmarks"
    out.mkdir(parents=True, exist_ok=True)
    record = {"threads": args.threads, "load_average": load[0], "inference": inference, "training": training,
              "features": name}
    (out / "policy.json").write_text(json.dumps(record, indent=2))
    print("wrote", out / "policy.json")


if __name__ == "__main__":
    main()
