"""How far can a demo's grasp be off and still hold? The planner's own grasps, shifted on purpose.

    python benchmarks/grasp_tolerance.py --dataset data/runs/course-best/val-demos --n 24

For each of the first N demos, the env is reset exactly as the demo was, and the demo's grasp (recorded in
trajectories.json: centre in the object frame, closing and approach axes) is planned and executed again by
the demo collector (`plan_and_execute`: pre-grasp, straight descent, close, lift), unshifted and shifted by
5 and 10 mm along the closing axis, across it (horizontally, along the finger pads' width) and upwards.
The success of each shift, over the N demos, says how precise a policy must be to grasp like the demos.
A closed-loop DetPool policy closes about 1 cm from the demos' grasp on its training toys and about 4 cm on
new toys (benchmarks/ladder_trace.py). Writes results/ladder/grasp-tolerance-<dataset>.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
SHIFTS_MM = (5, 10)


def shifted_grasps(grasp: dict, world_from_object: np.ndarray):
    """(name, Grasp) for the demo's grasp and each shift, in the world frame of the reset env."""
    from lego_min.sim.grasps import Grasp

    center = world_from_object[:3, :3] @ np.asarray(grasp["center_object"]) + world_from_object[:3, 3]
    closing, approach = np.asarray(grasp["closing"]), np.asarray(grasp["approach"])
    across = np.cross(closing, approach)
    across[2] = 0.0
    across /= max(np.linalg.norm(across), 1e-9)
    directions = {"along_closing": closing, "across": across, "up": np.array([0.0, 0.0, 1.0])}
    yield "none", Grasp(center=center, closing=closing, approach=approach, width=float(grasp["width"]))
    for name, direction in directions.items():
        for mm in SHIFTS_MM:
            for sign in ((1,) if name == "up" else (1, -1)):  # down would push the fingers into the table
                yield (f"{name}_{mm}mm" if name == "up" else f"{name}_{'+' if sign > 0 else '-'}{mm}mm",
                       Grasp(center=center + sign * mm / 1000 * direction, closing=closing, approach=approach,
                             width=float(grasp["width"])))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, required=True, help="a demo dataset folder (trajectories.json)")
    parser.add_argument("--n", type=int, default=24)
    parser.add_argument("--first", type=int, default=0, help="start at this demo (records in file order)")
    args = parser.parse_args(argv)

    sys.path.insert(0, str(REPO))
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.demos import DemoConfig, make_planning_env, object_pose_matrix, plan_and_execute
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.planner import ArmPlanner
    from lego_min.sim.recording import read_json

    configure_vulkan()
    records = read_json(args.dataset / "trajectories.json")["episodes"][args.first : args.first + args.n]
    env = make_planning_env()
    planner = ArmPlanner(env)
    config = DemoConfig()
    outcomes: dict[str, list[bool]] = {}
    reasons: dict[str, dict[str, int]] = {}  # ok, or why not: the planner refused (plan/approach_fail) or physics (missed, slipped)
    t0 = time.perf_counter()
    for record in records:
        options = {"object": ObjectSpec.from_dict(record["env_kwargs"]["obj"]), **record["reset_kwargs"].get("options", {})}
        env.reset(seed=record["reset_kwargs"].get("seed"), options=options)
        world_from_object = object_pose_matrix(env)
        row = {}
        for name, grasp in shifted_grasps(record["info"]["grasp"], world_from_object):
            env.reset(seed=record["reset_kwargs"].get("seed"), options=record["reset_kwargs"].get("options", {}))
            result = plan_and_execute(env, planner, [grasp], config)
            outcomes.setdefault(name, []).append(bool(result.success))
            reasons.setdefault(name, {}).setdefault(result.reason, 0)
            reasons[name][result.reason] += 1
            row[name] = int(result.success)
        print(record.get("toy_id"), row, flush=True)
    env.close()
    summary = {name: {"success": int(sum(v)), "n": len(v), "pc": round(100 * sum(v) / len(v), 1), "how": reasons[name]}
               for name, v in outcomes.items()}
    result = {"command": "python benchmarks/grasp_tolerance.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "note": "the demos' own grasps replanned and executed, shifted on purpose; a shift the planner cannot "
                      "reach counts as a failure", "summary": summary, "seconds": round(time.perf_counter() - t0, 1)}
    name = args.dataset.resolve().parent.name + "-" + args.dataset.name + (f"-from{args.first}" if args.first else "")
    out = REPO / "results" / "ladder" / f"grasp-tolerance-{name}.json"
    out.write_text(json.dumps(result, indent=1))
    for key, value in summary.items():
        print(f"{key:22s} {value['success']:3d}/{value['n']}  ({value['pc']:.0f} %)  {value['how']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
