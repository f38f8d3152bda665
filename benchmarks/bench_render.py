"""How long a 128x128 camera frame and a physics step take (CPU renderer: Mesa lavapipe).

    python benchmarks/bench_render.py [--size 128] [--frames 30]

Prints ms per camera frame (rgb + segmentation, the minimal shader) for
  - ManiSkill's PickCube-v1 (its one camera, ManiSkill's Panda),
  - LegoPick-v1 with ManiSkill's Panda visuals, with the low-poly Panda, and with the robot hidden (a floor),
and ms per physics control step (20 Hz control, 5 sim steps of 100 Hz each, no rendering).
Each number is the median over repeats, as wall time and as CPU time of this process (all its threads); the
machine's load is printed, since other processes on the same cores slow lavapipe's wall time down.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from lego_min.rendering import configure_vulkan  # noqa: E402

configure_vulkan()

import gymnasium as gym  # noqa: E402
import mani_skill.envs  # noqa: E402, F401
import numpy as np  # noqa: E402
import torch  # noqa: E402

from lego_min.sim import ObjectSpec, SceneConfig, make_env  # noqa: E402
from lego_min.sim.lowpoly import ensure_lowpoly_panda  # noqa: E402
from lego_min.toys import sample_toy  # noqa: E402


def time_frames(env, frames: int, repeats: int = 3) -> tuple[float, float]:
    """Median over repeats of wall and CPU time (all threads: lavapipe renders on several) per camera frame, ms.

    CPU time barely changes when other processes share the cores; wall time grows with their load.
    """
    base = env.unwrapped
    n_cameras = len(base._sensors)
    base.get_obs()  # warm-up: first frame compiles pipelines
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        for _ in range(frames):
            base.get_obs()
        wall.append((time.perf_counter() - start) * 1000 / (frames * n_cameras))
        cpu.append((time.process_time() - start_cpu) * 1000 / (frames * n_cameras))
    return statistics.median(wall), statistics.median(cpu)


def hide_robot(env) -> None:
    import sapien

    for link in env.unwrapped.agent.robot.links:
        for obj in link._objs:
            body = obj.entity.find_component_by_type(sapien.render.RenderBodyComponent)
            if body is not None:
                body.visibility = 0.0


def time_physics(env, steps: int) -> float:
    env.reset(seed=0)
    base = env.unwrapped
    action = base.agent.robot.get_qpos()[0, :8].clone()
    env.step(action)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    return (time.perf_counter() - start) * 1000 / steps


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (others' work slows lavapipe)")
    ensure_lowpoly_panda()
    toy = ObjectSpec.toy(sample_toy(3))
    rows = []

    for label, robot in (("ManiSkill Panda", "panda"), ("low-poly Panda", "panda_lowpoly")):
        env = gym.make(
            "PickCube-v1",
            robot_uids=robot,
            obs_mode="rgb+segmentation",
            sensor_configs=dict(width=args.size, height=args.size),
        )
        env.reset(seed=0)
        rows.append((f"PickCube-v1, {label} (1 camera)", time_frames(env, args.frames)))
        env.close()

    for label, lowpoly in (("LegoPick-v1, ManiSkill Panda", False), ("LegoPick-v1, low-poly Panda", True)):
        env = make_env(toy, SceneConfig(image_size=args.size, render_robot_lowpoly=lowpoly))
        env.reset(seed=0)
        rows.append((f"{label} (3 cameras)", time_frames(env, args.frames)))
        if lowpoly:
            hide_robot(env)
            rows.append(("LegoPick-v1, robot hidden (floor)", time_frames(env, args.frames)))
        env.close()

    env = make_env(toy, SceneConfig(image_size=args.size), obs_mode="none")
    physics = time_physics(env, 50)
    env.close()

    print(f"\nms per {args.size}x{args.size} camera frame (rgb+segmentation, minimal shader, median of 3):")
    print(f"  {'':45s} {'wall':>7s} {'CPU':>7s}")
    for label, (wall, cpu) in rows:
        print(f"  {label:45s} {wall:7.1f} {cpu:7.1f}")
    print(f"physics: {physics:.1f} ms per control step (pd_joint_pos, 5 sim steps at 100 Hz, obs_mode none)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
