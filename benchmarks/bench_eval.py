"""Closed-loop evaluation speed: episodes per minute, and where a control step's time goes.

    python benchmarks/bench_eval.py [--checkpoint DIR] [--object 061_foam_brick] [--steps 100]
                                    [--episodes 4] [--workers 1 2]

The step split times each part of `lego_min.policy.evaluation.run_episode` separately:
  render   ManiSkill get_obs: the two policy cameras (RGB + segmentation) on the CPU renderer
  encoder  the frozen ViT on both images with the target masks (PolicyRunner.encode)
  policy   the transformer over the C-step history (PolicyRunner.act_features)
  physics  the PD controller and SAPIEN physics steps of one 20 Hz control step
Episodes per minute come from full `evaluate()` runs (spawn workers, env creation and model loading
included), with every episode run to the time limit (an untrained policy rarely ends one early).
Default checkpoint: the detpool policy of the largest finished pipeline run (course, quick, smoke).
On a shared machine the numbers move with the load: the script prints the load average beside them.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")



def default_checkpoint() -> Path:
    from lego_min import pipeline

    run = pipeline.find_finished_run()
    if run is None:
        raise SystemExit("no finished pipeline run: pass --checkpoint DIR or run `lego-min pipeline --profile smoke`")
    return Path(run.outputs("train")["checkpoints"]["detpool"])


def step_split(checkpoint: Path, object_id: str, steps: int, execute_steps: int) -> dict:
    """Mean milliseconds per control step of render / encoder / policy / physics over one episode."""
    import torch

    from lego_min.policy.evaluation import chunk_schedule
    from lego_min.policy.runner import load_policy_runner
    from lego_min.sim.env import SceneConfig, evaluation_grid, make_env
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.observation import observe

    torch.set_num_threads(1)
    runner = load_policy_runner(checkpoint)
    size = runner.config.get("features", {}).get("image_size") or 128
    env = make_env(ObjectSpec.ycb(object_id), SceneConfig(image_size=size, cameras=tuple(runner.cameras)),
                   max_episode_steps=steps + 1)
    base = env.unwrapped
    obs, _ = env.reset(seed=0, options={"placement": evaluation_grid(0)[5]})
    runner.reset()
    split = {"render": 0.0, "encoder": 0.0, "policy": 0.0, "physics": 0.0}
    chunk = None
    for t in range(steps):
        t0 = time.perf_counter()
        observation = observe(env, obs)
        features = runner.encode(observation.rgb, observation.mask)
        t1 = time.perf_counter()
        prediction = runner.act_features(features, observation.state)
        if chunk_schedule(t, execute_steps)[1] == 0:
            chunk = prediction
        t2 = time.perf_counter()
        base._step_action(torch.as_tensor(chunk[t % execute_steps]))  # physics only (what env.step does first)
        t3 = time.perf_counter()
        info = base.get_info()
        obs = base.get_obs(info)  # the rendering of the next observation
        t4 = time.perf_counter()
        split["encoder"] += t1 - t0
        split["policy"] += t2 - t1
        split["physics"] += t3 - t2
        split["render"] += t4 - t3
    env.close()
    return {k: 1000 * v / steps for k, v in split.items()}


def episodes_per_minute(checkpoint: Path, object_id: str, steps: int, episodes: int, workers: int) -> float:
    from lego_min.policy.evaluation import EvalConfig, evaluate

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        evaluate(EvalConfig(checkpoint=checkpoint, objects=(object_id,), episodes_per_object=episodes,
                            max_steps=steps, workers=workers, out=Path(out), record_per_object=0))
        return 60 * episodes / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--object", default="061_foam_brick")
    parser.add_argument("--steps", type=int, default=100, help="control steps per episode")
    parser.add_argument("--execute-steps", type=int, default=8)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()

    from lego_min.rendering import configure_vulkan

    configure_vulkan()
    checkpoint = args.checkpoint or default_checkpoint()
    print(f"checkpoint {checkpoint}, object {args.object}, {args.steps} steps per episode, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    split = step_split(checkpoint, args.object, args.steps, args.execute_steps)
    total = sum(split.values())
    print(f"per control step: {total:.1f} ms = " + ", ".join(f"{k} {v:.1f} ms ({100 * v / total:.0f}%)" for k, v in split.items()))
    print(f"  -> {1000 / total:.1f} steps/s, {60_000 / (total * args.steps):.1f} episodes/min in one process (loop only)")
    for workers in args.workers:
        rate = episodes_per_minute(checkpoint, args.object, args.steps, args.episodes, workers)
        print(f"evaluate(): {args.episodes} episodes with {workers} worker(s): {rate:.1f} episodes/min "
              f"(start-up included; load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
