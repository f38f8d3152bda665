"""Benchmark the vision encoder on this CPU.

    python benchmarks/bench_vision.py [--threads 2] [--model tiny-128] [--repeats 30]

1. One frame through the ViT with DetPool (batch 1), and with mean pooling for comparison.
2. One control step: the two policy cameras as a batch of 2 with DetPool. Target: <= 10 ms.
3. Feature-cache build: frames per second of `build_feature_cache` (DetPool, two cameras) on a synthetic
   in-memory dataset, including mask handling and HDF5 writes.
4. MAE pretraining throughput: images per second (forward + backward + AdamW, batch 32, 75% masking).

Weights are random: the time does not depend on their values. Results go to <data_dir>/benchmarks/vision.json.
On a shared machine the numbers depend on the load, which is printed with them.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from _timing import timed  # benchmarks/_timing.py (scripts run from this folder)


class SyntheticDemos:
    """DemoDataset's interface (records, load_episode, dataset_dir) over synthetic frames, in memory."""

    def __init__(self, root: Path, episodes: int, length: int):
        from lego_min.vision.synthetic import synthetic_batch

        self.dataset_dir, self.image_size = root, 128
        self.records = [{"episode_id": i, "length": length} for i in range(episodes)]
        rgb, mask = synthetic_batch(length, 128, seed=0)
        self.episode = dict(rgb={"left": rgb, "right": rgb[::-1].copy()}, mask={"left": mask, "right": mask[::-1].copy()},
                            state=np.zeros((length, 8), np.float32), action=np.zeros((length, 8), np.float32))

    def load_episode(self, episode_id):
        return self.episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--model", default="tiny-128", help="ViT preset (tiny-128, vit-s, vit-b, vit-l)")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--pretrain-steps", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from lego_min.paths import data_dir
    from lego_min.vision import VisionEncoder, ViT, ViTConfig, build_feature_cache
    from lego_min.vision.mae import MaskedAutoencoder, PretrainConfig, make_optimizer, save_checkpoint
    from lego_min.vision.synthetic import synthetic_batch
    from lego_min.vision.vit import count_parameters, preprocess_images

    config = ViTConfig.preset(args.model)
    size = config.image_size
    torch.manual_seed(0)
    vit = ViT(config).eval()
    images, masks = synthetic_batch(2, size, seed=0)
    results = {"model": args.model, "params_M": count_parameters(vit) / 1e6, "threads": args.threads,
               "load_average_1min_before": os.getloadavg()[0]}

    with torch.inference_mode():
        detpool, mean = VisionEncoder(vit, "detpool").eval(), VisionEncoder(vit, "mean").eval()
        frame_detpool = timed(lambda: detpool(images[:1], masks[:1]), args.repeats)
        frame_mean = timed(lambda: mean(images[:1]), args.repeats)
        step = timed(lambda: detpool(images, masks), args.repeats)
    results["frame_detpool_ms"] = float(np.median(frame_detpool[0]))
    results["frame_detpool_cpu_ms"] = float(np.median(frame_detpool[1]))
    results["frame_mean_ms"] = float(np.median(frame_mean[0]))
    results["control_step_2cams_ms"] = float(np.median(step[0]))
    results["control_step_2cams_p90_ms"] = float(np.percentile(step[0], 90))
    results["control_step_2cams_cpu_ms"] = float(np.median(step[1]))

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        save_checkpoint(tmp / "encoder", MaskedAutoencoder(vit), PretrainConfig(data="synthetic"), step=0)
        demos = SyntheticDemos(tmp / "demos", episodes=4, length=32)
        start, start_cpu = time.perf_counter(), time.process_time()
        build_feature_cache(demos, tmp / "encoder", "detpool", image_size=size, progress=False)
        seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - start_cpu
    # includes loading the encoder, hashing its weights and writing HDF5
    results["cache_build_frames_per_s"] = 4 * 32 * 2 / seconds
    results["cache_build_frames_per_cpu_s"] = 4 * 32 * 2 / cpu_seconds

    mae = MaskedAutoencoder(ViT(config)).train()
    optimizer = make_optimizer(mae, PretrainConfig(data="synthetic"))
    batch = preprocess_images(synthetic_batch(32, size, seed=1)[0])

    def pretrain_step():
        loss, _, _ = mae(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    per_step, per_step_cpu = timed(pretrain_step, args.pretrain_steps, warmup=2)
    results["pretrain_images_per_s"] = float(32 / (np.median(per_step) / 1000))
    results["pretrain_images_per_cpu_s"] = float(32 / (np.median(per_step_cpu) / 1000))
    results["load_average_1min_after"] = os.getloadavg()[0]

    print(f"ViT {args.model} ({results['params_M']:.1f} M params, {size}px, {config.num_patches} patches), "
          f"{args.threads} threads, load average {results['load_average_1min_before']:.1f} -> "
          f"{results['load_average_1min_after']:.1f} on {os.cpu_count()} cores")
    r = results
    print("                                  wall          CPU time")
    print(f"  one frame, DetPool            {r['frame_detpool_ms']:7.2f} ms    {r['frame_detpool_cpu_ms']:7.2f} ms"
          f"   (mean pooling {r['frame_mean_ms']:.2f} ms wall)")
    print(f"  control step, 2 cameras       {r['control_step_2cams_ms']:7.2f} ms    {r['control_step_2cams_cpu_ms']:7.2f} ms"
          f"   (p90 {r['control_step_2cams_p90_ms']:.2f} ms wall; target <= 10 ms)")
    print(f"  feature-cache build           {r['cache_build_frames_per_s']:7.1f} fr/s  "
          f"{r['cache_build_frames_per_cpu_s']:7.1f} fr/CPU-s")
    print(f"  MAE pretraining (batch 32)    {r['pretrain_images_per_s']:7.1f} im/s  "
          f"{r['pretrain_images_per_cpu_s']:7.1f} im/CPU-s")
    out = data_dir() / "benchmarks"
    out.mkdir(parents=True, exist_ok=True)
    (out / "vision.json").write_text(json.dumps(results, indent=2))
    print(f"written to {out / 'vision.json'}")


if __name__ == "__main__":
    main()
