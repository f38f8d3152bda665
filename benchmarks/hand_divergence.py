"""Where does the hand's simulation turn NaN? The scripted pinch, placed where the policy lands (issue 23 §3).

In the hand's course evaluation 17 of 64 ycb16 trials (and 2 of 48 validation toys) ended at step 48 with a NaN
state: the first replan after the closing phase (the demos reach for 20 steps, descend for 10, wait 3, close for
10 and squeeze 4), so the state broke while the fingers closed on the object. The scripted demos close there too
and hardly ever diverge; what the policy does differently is land off the demos' grasp (chapter 5: a cloned policy
closes 2-3 cm beside and above where its demos did). This runs the scripted tilted pinch on the 48 validation toys
with its grasp pose shifted on purpose (down into the object, sideways along the pinch line, both) and records, per
trial, the first control step at which the hand's joints or the object's pose stop being finite, and whether it
lifted. `--root-force-limit` and `--finger-force-limit` re-run it with the base's or the fingers' drives capped
(ManiSkill's: 100 N / N m and 20 N m; the kit's body caps the fingers at 0.1 N m).

    python benchmarks/hand_divergence.py --out results/hand/divergence.json                  # ~3 min
    python benchmarks/hand_divergence.py --root-force-limit 20 --out results/hand/divergence-root20.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

# (name, metres the pinch point moves: down, along the pinch line)
SHIFTS = (("as scripted", 0.0, 0.0), ("2 cm down", 0.02, 0.0), ("4 cm down", 0.04, 0.0),
          ("2 cm along the line", 0.0, 0.02), ("2 cm along, 2 cm down", 0.02, 0.02))


def finite_state(env) -> bool:
    import torch

    base = env.unwrapped
    values = (base.agent.robot.get_qpos(), base.agent.robot.get_qvel(), base.obj.pose.raw_pose)
    return all(bool(torch.isfinite(v).all()) for v in values)


def phase_of(step: int, config) -> str:
    """Which part of the scripted grasp control step `step` (1-based) belongs to."""
    ends = np.cumsum([config.reach_steps, config.descent_steps, config.settle_steps, config.close_steps,
                      config.squeeze_steps, config.lift_steps, config.hold_steps])
    names = ("reach", "descent", "settle", "close", "squeeze", "lift", "hold")
    return names[int(np.searchsorted(ends, step))] if step <= ends[-1] else "after"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--toys", type=int, default=48, help="the first N validation toys, one placement each")
    parser.add_argument("--root-force-limit", type=float, default=None, help="cap the six base drives (N, N m)")
    parser.add_argument("--finger-force-limit", type=float, default=None, help="the six finger drives' cap (N m)")
    args = parser.parse_args(argv)

    import torch

    from lego_min.sim.demos import object_world_mesh
    from lego_min.sim.embodiment import INSPIRE_LEFT
    from lego_min.sim.env import Placement, SceneConfig, make_env
    from lego_min.sim.hand_demos import HandGraspConfig, grasp_pose, grasp_yaw, scripted_hand_actions
    from lego_min.sim.objects import ObjectSpec
    from lego_min.toys import validation_toy_set

    torch.set_num_threads(1)
    body = INSPIRE_LEFT if args.finger_force_limit is None else dataclasses.replace(INSPIRE_LEFT, drive_force_limit=args.finger_force_limit)
    env = make_env(None, SceneConfig(cameras=()), embodiment=body, obs_mode="none")
    config = HandGraspConfig()
    rng = np.random.default_rng(0)
    toys = validation_toy_set()[: args.toys]
    placements = [Placement(float(x), float(y), float(yaw)) for x, y, yaw in
                  zip(rng.uniform(-0.075, 0.075, len(toys)), rng.uniform(-0.075, 0.075, len(toys)), rng.uniform(0, 2 * math.pi, len(toys)))]
    trials, t0 = [], time.perf_counter()
    for toy, placement in zip(toys, placements):
        for name, down, along in SHIFTS:
            env.reset(seed=0, options={"object": ObjectSpec.toy(toy), "placement": placement})
            if args.root_force_limit is not None:  # reset rebuilds the hand on a new object: cap it every time
                for joint in env.unwrapped.agent.robot.active_joints:
                    if joint.name.startswith("root"):
                        joint.set_drive_properties(float(joint.stiffness[0]), float(joint.damping[0]),
                                                   force_limit=args.root_force_limit)
            mesh, com = object_world_mesh(env)
            pose = grasp_pose(mesh.vertices, com, config)
            yaw = grasp_yaw(mesh.vertices)
            pose[:3, 3] += along * np.array([math.cos(yaw), math.sin(yaw), 0.0]) - down * np.array([0.0, 0.0, 1.0])
            first_nan, success, step = None, False, 0
            for step, action in enumerate(scripted_hand_actions(env, pose, config), start=1):
                _, _, _, _, info = env.step(action)
                if not finite_state(env):
                    first_nan = step
                    break
                success |= bool(np.asarray(info["success"]).reshape(-1)[0])
            trials.append({"toy": toy.toy_id, "shift": name, "success": success, "first_nan_step": first_nan,
                           "nan_phase": None if first_nan is None else phase_of(first_nan, config)})
    by_shift = {}
    for name, _, _ in SHIFTS:
        rows = [t for t in trials if t["shift"] == name]
        by_shift[name] = {"trials": len(rows), "successes": sum(t["success"] for t in rows),
                          "diverged": sum(t["first_nan_step"] is not None for t in rows),
                          "diverged_in_phase": dict(Counter(t["nan_phase"] for t in rows if t["nan_phase"]))}
    summary = {"command": "python benchmarks/hand_divergence.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "what": "the scripted tilted pinch on the validation toys (one placement each) with its grasp shifted on "
                       "purpose; 'diverged': the hand's joints or the object's pose stopped being finite",
               "root_force_limit": args.root_force_limit, "finger_force_limit": body.drive_force_limit,
               "by_shift": by_shift, "trials": trials, "seconds": round(time.perf_counter() - t0, 1)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=1) + "\n")
    for name, row in by_shift.items():
        print(f"{name:24s} lifted {row['successes']:2d}/{row['trials']}, diverged {row['diverged']:2d} {row['diverged_in_phase']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
