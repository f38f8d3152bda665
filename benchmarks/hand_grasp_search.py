"""Which palm-down hand pinches lift which primitive (issue 23 §2): a grid over the grasp's parameters, in physics.

The collection's first hand grasp (palm down over the object, the pinch point of thumb and fingertips lowered onto
its grasp point; the collection now uses the tilted pinch of `lego_min.sim.hand_demos`). For each setting on the grid (where the pinch point sits in the hand,
how far the thumb is pre-pitched, how far the fingers and the thumb close), the Inspire hand picks each of four
primitives (a 4 cm cube, a 5 cm sphere, a 5 x 8 cm cylinder standing, a 12 x 4 x 3 cm bar) at a few placements,
and the success (held above 0.3 m, the env's rule) is counted. No cameras: ~1.5 s a trial.

    python benchmarks/hand_grasp_search.py --out results/hand/grasp-search.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

SHAPES = {
    "cube4": [("cuboid", {"length": 0.04, "width": 0.04, "height": 0.04})],
    "sphere5": [("sphere", {"diameter": 0.05})],
    "cylinder5x8": [("cylinder", {"diameter": 0.05, "height": 0.08})],
    "bar12x4x3": [("cuboid", {"length": 0.12, "width": 0.04, "height": 0.03})],
}
GRID = {
    "pinch_y": (0.12, 0.135, 0.15),
    "pinch_z": (-0.045, -0.06, -0.075),
    "thumb_prepitch": (-0.1, -0.2, -0.3),
    "finger_close": (-0.8, -1.0, -1.2),
    "thumb_close": (-0.35, -0.48),
}


def palm_down_pose(points: np.ndarray, center_of_mass: np.ndarray, config, palm_clearance: float = 0.005) -> np.ndarray:
    """4x4 hand base pose, palm down with the fingers across the footprint's short axis, that puts the pinch point
    at the centre of mass, raised where the object is so tall that the palm would meet its top."""
    from lego_min.sim.hand_demos import grasp_yaw, palm_down

    top = float(points[:, 2].max())
    point = np.array([*center_of_mass[:2], max(float(center_of_mass[2]), top + palm_clearance + config.pinch_point[2])])
    rotation = palm_down(grasp_yaw(points))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, point - rotation @ np.asarray(config.pinch_point)
    return pose


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/hand/grasp-search.json"))
    parser.add_argument("--placements", type=int, default=2, help="placements per shape and setting")
    args = parser.parse_args()

    import torch

    from lego_min.sim.demos import object_world_mesh
    from lego_min.sim.env import Placement, SceneConfig, make_env
    from lego_min.sim.hand_demos import HandGraspConfig, scripted_hand_actions
    from lego_min.sim.objects import ObjectSpec
    from lego_min.toys import Primitive, Toy

    torch.set_num_threads(1)
    env = make_env(None, SceneConfig(cameras=()), embodiment="inspire_left", obs_mode="none")
    specs = {name: ObjectSpec.toy(Toy(toy_id=name, seed=0, color="red", primitives=[Primitive(k, p) for k, p in parts]))
             for name, parts in SHAPES.items()}
    rng = np.random.default_rng(0)
    placements = [Placement(float(x), float(y), float(yaw)) for x, y, yaw in
                  zip(rng.uniform(-0.05, 0.05, args.placements), rng.uniform(-0.05, 0.05, args.placements),
                      rng.uniform(0, 2 * np.pi, args.placements))]
    rows, t0 = [], time.perf_counter()
    for name, spec in specs.items():
        env.reset(seed=0, options={"object": spec})
        for values in itertools.product(*GRID.values()):
            setting = dict(zip(GRID, values))
            config = replace(HandGraspConfig(), pinch_point=(0.015, setting["pinch_y"], setting["pinch_z"]),
                             preshape=(-1.3, setting["thumb_prepitch"], 0.0, 0.0, 0.0, 0.0),
                             closed=(-1.3, setting["thumb_close"], *(setting["finger_close"],) * 4))
            wins = 0
            for i, placement in enumerate(placements):
                env.reset(seed=i, options={"placement": placement})
                mesh, com = object_world_mesh(env)
                info = None
                for action in scripted_hand_actions(env, palm_down_pose(mesh.vertices, com, config), config):
                    _, _, _, _, info = env.step(action)
                wins += bool(np.asarray(info["success"]).reshape(-1)[0])
            rows.append({"shape": name, **setting, "successes": wins, "trials": len(placements)})
        best = max((r for r in rows if r["shape"] == name), key=lambda r: r["successes"])
        print(f"{name}: best {best} ({time.perf_counter() - t0:.0f} s so far)", flush=True)
    by_setting: dict[tuple, int] = {}
    for r in rows:
        key = tuple(r[k] for k in GRID)
        by_setting[key] = by_setting.get(key, 0) + r["successes"]
    ranked = sorted(by_setting.items(), key=lambda kv: -kv[1])
    summary = {
        "command": "python benchmarks/hand_grasp_search.py --out " + str(args.out) + f" --placements {args.placements}",
        "grid": GRID, "shapes": list(SHAPES), "placements": [p.to_dict() for p in placements],
        "best_settings": [{**dict(zip(GRID, k)), "successes": v, "trials": len(SHAPES) * len(placements)} for k, v in ranked[:10]],
        "any_success_by_shape": {s: sum(r["successes"] for r in rows if r["shape"] == s) for s in SHAPES},
        "rows": rows, "seconds": round(time.perf_counter() - t0, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary["best_settings"][:5], indent=1))


if __name__ == "__main__":
    main()
