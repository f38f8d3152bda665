"""Where does the hand's simulation turn NaN? The scripted pinch, placed where the policy lands (issue 23 §3).

In the hand's course evaluation 17 of 64 ycb16 trials (and 2 of 48 validation toys) ended at step 48 with a NaN
state: the first replan after the closing phase (the demos reach for 20 steps, descend for 10, wait 3, close for
10 and squeeze 4), so the state broke while the fingers closed on the object. The scripted demos close there too
and hardly ever diverge; what the policy does differently is land off the demos' grasp (chapter 5: a cloned policy
closes 2-3 cm beside and above where its demos did). The cause it found: SAPIEN's tendons for the mimic joints
(stiffness 1e5, undamped) on the fingers' light links; `Embodiment.coupling_tendon` builds them otherwise
(lego_min.sim.tendons). This runs the scripted tilted pinch on the 48 validation toys
with its grasp pose shifted on purpose (down into the object, sideways along the pinch line, both) and records, per
trial, the first control step at which the hand's joints or the object's pose stop being finite, and whether it
lifted. `--root-force-limit` and `--finger-force-limit` re-run it with the base's or the fingers' drives capped
(ManiSkill's: 100 N / N m and 20 N m; the kit's body caps the fingers at 0.1 N m), `--tendon-stiffness` and
`--tendon-damping` with the tendons that couple the mimic joints built otherwise (`Embodiment.coupling_tendon`).

    python benchmarks/hand_divergence.py --out results/hand/divergence.json        # the body as it is, ~5 min
    python benchmarks/hand_divergence.py --tendon-stiffness 100000 --tendon-damping 0 \
        --out results/hand/divergence-sapien-tendons.json                           # SAPIEN's tendons: NaN
    python benchmarks/hand_divergence.py --tendon-stiffness 0 --out results/hand/divergence-no-tendons.json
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

SAPIEN_TENDON = (1e5, 0.0)  # how SAPIEN builds a URDF's mimic joints: lego_min.sim.tendons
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
    parser.add_argument("--max-depenetration", type=float, default=None,
                        help="cap the speed (m/s) at which PhysX pushes the hand's links and the object out of each other")
    parser.add_argument("--max-joint-velocity", type=float, default=None,
                        help="cap every finger joint's speed (rad/s; PhysX's joint max velocity), the coupled ones too")
    parser.add_argument("--passive-damping", type=float, default=None,
                        help="the coupled finger joints' damping (ManiSkill's: 0.001)")
    parser.add_argument("--tendon-stiffness", type=float, default=None,
                        help="the coupled joints' tendons (Embodiment.coupling_tendon; SAPIEN's: 1e5, the body's: 1000); "
                             "0 builds none: the coupled joints swing free")
    parser.add_argument("--tendon-damping", type=float, default=None, help="their damping (SAPIEN's: 0, the body's: 100)")
    parser.add_argument("--shifts", nargs="+", default=None, choices=[name for name, _, _ in SHIFTS],
                        help="only these shifts (default: all)")
    args = parser.parse_args(argv)

    import torch

    from lego_min.sim.demos import object_world_mesh
    from lego_min.sim.embodiment import INSPIRE_LEFT
    from lego_min.sim.env import Placement, SceneConfig, make_env
    from lego_min.sim.hand_demos import HandGraspConfig, grasp_pose, grasp_yaw, scripted_hand_actions
    from lego_min.sim.objects import ObjectSpec
    from lego_min.toys import validation_toy_set

    torch.set_num_threads(1)
    body = INSPIRE_LEFT
    if args.finger_force_limit is not None:
        body = dataclasses.replace(body, drive_force_limit=args.finger_force_limit)
    if args.tendon_stiffness is not None or args.tendon_damping is not None:  # the env builds the body's tendons
        stiffness, damping = body.coupling_tendon or SAPIEN_TENDON
        body = dataclasses.replace(body, coupling_tendon=(args.tendon_stiffness if args.tendon_stiffness is not None else stiffness,
                                                          args.tendon_damping if args.tendon_damping is not None else damping))
    env = make_env(None, SceneConfig(cameras=()), embodiment=body, obs_mode="none")
    config = HandGraspConfig()
    rng = np.random.default_rng(0)
    toys = validation_toy_set()[: args.toys]
    placements = [Placement(float(x), float(y), float(yaw)) for x, y, yaw in
                  zip(rng.uniform(-0.075, 0.075, len(toys)), rng.uniform(-0.075, 0.075, len(toys)), rng.uniform(0, 2 * math.pi, len(toys)))]
    shifts = [s for s in SHIFTS if args.shifts is None or s[0] in args.shifts]
    trials, t0 = [], time.perf_counter()
    for toy, placement in zip(toys, placements):
        for name, down, along in shifts:
            env.reset(seed=0, options={"object": ObjectSpec.toy(toy), "placement": placement})
            for joint in env.unwrapped.agent.robot.active_joints:  # reset rebuilds the hand on a new object: every time
                if joint.name.startswith("root"):
                    if args.root_force_limit is not None:
                        joint.set_drive_properties(float(joint.stiffness[0]), float(joint.damping[0]),
                                                   force_limit=args.root_force_limit)
                    continue
                if args.max_joint_velocity is not None:
                    joint._objs[0].set_max_velocity(args.max_joint_velocity)
                if args.passive_damping is not None and joint.name not in body.action_joints and joint.name not in body.held_joints:
                    joint.set_drive_properties(float(joint.stiffness[0]), args.passive_damping, force_limit=float(joint.force_limit[0]))
            if args.max_depenetration is not None:
                for component in _bodies(env):
                    component.set_max_depenetration_velocity(args.max_depenetration)
            mesh, com = object_world_mesh(env)
            pose = grasp_pose(mesh.vertices, com, config)
            yaw = grasp_yaw(mesh.vertices)
            pose[:3, 3] += along * np.array([math.cos(yaw), math.sin(yaw), 0.0]) - down * np.array([0.0, 0.0, 1.0])
            first_nan, success = None, False
            for step, action in enumerate(scripted_hand_actions(env, pose, config), start=1):
                _, _, _, _, info = env.step(action)
                if not finite_state(env):
                    first_nan = step
                    break
                success |= bool(np.asarray(info["success"]).reshape(-1)[0])
            trials.append({"toy": toy.toy_id, "shift": name, "success": success, "first_nan_step": first_nan,
                           "nan_phase": None if first_nan is None else phase_of(first_nan, config)})
    by_shift = {}
    for name, _, _ in shifts:
        rows = [t for t in trials if t["shift"] == name]
        by_shift[name] = {"trials": len(rows), "successes": sum(t["success"] for t in rows),
                          "diverged": sum(t["first_nan_step"] is not None for t in rows),
                          "diverged_in_phase": dict(Counter(t["nan_phase"] for t in rows if t["nan_phase"]))}
    summary = {"command": "python benchmarks/hand_divergence.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "what": "the scripted tilted pinch on the validation toys (one placement each) with its grasp shifted on "
                       "purpose; 'diverged': the hand's joints or the object's pose stopped being finite",
               "root_force_limit": args.root_force_limit, "max_depenetration": args.max_depenetration,
               "max_joint_velocity": args.max_joint_velocity, "passive_damping": args.passive_damping,
               "coupling_tendon": body.coupling_tendon, "finger_force_limit": body.drive_force_limit,
               "by_shift": by_shift, "trials": trials, "seconds": round(time.perf_counter() - t0, 1)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=1) + "\n")
    for name, row in by_shift.items():
        print(f"{name:24s} lifted {row['successes']:2d}/{row['trials']}, diverged {row['diverged']:2d} {row['diverged_in_phase']}")
    return 0


def _bodies(env) -> list:
    """The PhysX components of the hand's links and of the object."""
    base = env.unwrapped
    return [c for link in base.agent.robot.links for c in link._objs] + list(base.obj._bodies)


if __name__ == "__main__":
    raise SystemExit(main())
