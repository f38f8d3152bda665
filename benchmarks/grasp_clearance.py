"""Do the toys allow grasps a cloned policy can hit? Each trial's grasps, scored by how far the hand may land beside them.

    python benchmarks/grasp_clearance.py --rungs oracle-tiny-course oracle-tiny-dagger-near-r1 detpool-c16-base

For each of the 48 validation-toy trials (their initial states, exactly as the evaluation resets them), the
demos' grasp sampler runs on the object as it lies and `lego_min.sim.grasps.lateral_tolerance` scores its
candidates: the largest sideways shift (5 mm steps, along the closing axis and across the pads) at which the
hand still closes on an antipodal pair with no finger on the object. Reported per trial: the tolerance of the
best-scoring grasp (what a "best" demo executes) and the largest tolerance among all candidates (what a demo
that chose its grasp for tolerance could get at best); and, for each ladder rung named,
its success on the trials grouped by that tolerance. A closed-loop policy lands 2-3 cm beside the object's centre
(results/ladder). Writes results/ladder/grasp-clearance-val-toys.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
REFERENCE_EVAL = REPO / "results" / "course-paper" / "eval-val" / "detpool" / "eval_info.json"  # the trials' seeds and cells


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rungs", nargs="*", default=[], help="ladder rungs (results/ladder/<rung>.json) to split by tolerance")
    parser.add_argument("--out", type=Path, default=REPO / "results" / "ladder" / "grasp-clearance-val-toys.json")
    args = parser.parse_args(argv)

    sys.path.insert(0, str(REPO))
    from lego_min.policy.evaluation.objects import object_spec
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.demos import make_planning_env, object_world_mesh
    from lego_min.sim.env import evaluation_grid
    from lego_min.sim.grasps import GraspConfig, sample_grasps, tolerant_order

    configure_vulkan()
    config = GraspConfig()
    env = make_planning_env()
    trials = []
    t0 = time.perf_counter()
    for episode in json.loads(REFERENCE_EVAL.read_text())["per_episode"]:
        env.reset(seed=episode["seed"], options={"object": object_spec(episode["object_id"]),
                                                  "placement": evaluation_grid(episode["grid_seed"])[episode["placement"]]})
        mesh, com = object_world_mesh(env)
        rng = np.random.default_rng(episode["seed"])
        grasps = sample_grasps(mesh, com, table_z=0.0, config=config, rng=rng)
        tolerant_order(grasps, mesh, config, top_k=len(grasps))  # fills every candidate's terms["tolerance"]
        tolerances = [g.terms["tolerance"] for g in grasps]
        row = {"trial": episode["object_id"], "n_grasps": len(grasps),
               "best_grasp_tolerance_mm": round(1000 * tolerances[0]) if grasps else None,
               "max_tolerance_mm": round(1000 * max(tolerances)) if grasps else None,
               "best_grasp_width_mm": round(1000 * grasps[0].width) if grasps else None}
        trials.append(row)
        print(row, flush=True)
    seconds = time.perf_counter() - t0

    def bucket(mm):
        return "no grasp" if mm is None else "0 mm" if mm == 0 else "5 mm" if mm <= 5 else ">= 10 mm"

    result = {
        "command": "python benchmarks/grasp_clearance.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "trials": trials, "seconds": round(seconds, 1),
        "best_grasp_tolerance_counts": dict(Counter(bucket(t["best_grasp_tolerance_mm"]) for t in trials)),
        "max_tolerance_counts": dict(Counter(bucket(t["max_tolerance_mm"]) for t in trials)),
        "trials_where_another_grasp_is_more_tolerant": sum(
            1 for t in trials if t["n_grasps"] and t["max_tolerance_mm"] > t["best_grasp_tolerance_mm"]),
        "success_by_best_grasp_tolerance": {},
    }
    for rung in args.rungs:
        outcomes = json.loads((REPO / "results" / "ladder" / f"{rung}.json").read_text())["per_trial_success"]
        split: dict[str, list[int]] = {}
        for t in trials:
            cell = split.setdefault(bucket(t["best_grasp_tolerance_mm"]), [0, 0])
            cell[0] += bool(outcomes[t["trial"]])
            cell[1] += 1
        result["success_by_best_grasp_tolerance"][rung] = {k: f"{v[0]}/{v[1]}" for k, v in sorted(split.items())}
    args.out.write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "trials"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
