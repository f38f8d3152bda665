"""Closed-loop sanity check: can the policy reproduce its own training demos from their initial states?

    python benchmarks/bench_demo_replay.py --run data/runs/quick [--steps 1500] [--preset mini] [--demos 3]

Trains a DetPool policy on the run's feature cache (long enough to fit the demos), then resets the
simulator exactly as each of the first `--demos` demonstrations was reset (same object, seed, placement)
and runs the policy in closed loop through `lego_min.policy.evaluation.run_episode`. A policy that fits its
data must lift the object here; a failure points at a mismatch between what training saw and what the
evaluation feeds the policy (images, masks, state, action alignment, normalisation, history, chunking).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a pipeline run folder (data/runs/<profile>)")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--preset", default="mini")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--demos", type=int, default=3)
    parser.add_argument("--execute-steps", type=int, default=8)
    args = parser.parse_args()

    import torch

    from lego_min.pipeline import Run
    from lego_min.policy import TrainConfig, train
    from lego_min.policy.runner import load_policy_runner
    from lego_min.policy.evaluation import run_episode
    from lego_min.rendering import configure_vulkan

    configure_vulkan()
    from lego_min.sim.env import Placement, SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec

    torch.set_num_threads(1)
    run = Run(args.run.name, args.run.resolve())
    cache = run.outputs("features")["caches"]["detpool"]
    t0 = time.perf_counter()
    checkpoint = train(TrainConfig(features=Path(cache), out=run.root / "demo_replay_policy", preset=args.preset,
                                   steps=args.steps, batch_size=args.batch_size, num_threads=1, overwrite=True,
                                   progress=False))
    print(f"trained {args.preset} for {args.steps} steps in {time.perf_counter() - t0:.0f} s: {checkpoint}")
    runner = load_policy_runner(checkpoint)
    size = runner.config["features"]["image_size"]
    demos = json.loads((run.root / "demos" / "trajectories.json").read_text())["episodes"][: args.demos]
    successes = 0
    for demo in demos:
        env = make_env(ObjectSpec.from_dict(demo["env_kwargs"]["obj"]), SceneConfig(image_size=size, cameras=runner.cameras),
                       max_episode_steps=2 * demo["length"] + 1)
        try:
            placement = Placement.coerce(demo["reset_kwargs"]["options"]["placement"])
            result = run_episode(env, runner, placement, demo["reset_kwargs"]["seed"], args.execute_steps, 2 * demo["length"])
        finally:
            env.close()
        successes += result["success"]
        print(f"demo {demo['episode_id']} ({demo['toy_id']}, {demo['length']} steps): "
              f"{'success' if result['success'] else 'fail'} after {result['steps']} steps")
    print(f"{successes}/{len(demos)} training demos reproduced in closed loop")


if __name__ == "__main__":
    main()
