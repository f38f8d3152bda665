"""Do successive chunks agree? At each replanning step of a closed-loop trial, compare the new chunk with the
part of the previous chunk that covers the same future steps.

    python benchmarks/chunk_consistency.py --checkpoint CKPT --name detpool-c16-demos4 --n 24

Replanning every `execute_steps` (E) of K predicted steps, chunk i covers steps iE .. iE+K-1 and chunk i+1
covers (i+1)E .. (i+1)E+K-1: they overlap on K - E steps. The distance between the TCP positions their joint
targets give (numpy forward kinematics) on those steps says how much the policy changes its mind in one
replanning interval: measured on the first `--n` validation toys (one staggered placement each), split by
whether the trial succeeded, before the first closing command. Writes results/ladder/chunks-<name>.json.
Validation toys only; never ycb16.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def trial(env, runner, placement, seed: int, execute_steps: int, max_steps: int) -> dict:
    """One closed-loop trial of the evaluation (run_episode, binarised gripper), keeping every chunk it takes."""
    from lego_min.sim.panda import panda_tcp_position
    from lego_min.policy.evaluation import run_episode

    chunks = []
    result = run_episode(env, runner, placement, seed, execute_steps, max_steps, binarize_gripper=True,
                         on_chunk=lambda t, chunk: chunks.append(chunk))
    close_step = result.get("close_step")  # 1-based: the step whose action first commanded the gripper closed
    closed_at = None if close_step is None else close_step - 1
    overlap = len(chunks[0]) - execute_steps
    shifts = []  # (replanning step, median TCP distance over the overlap, cm)
    for i in range(1, len(chunks)):
        before, after = chunks[i - 1][execute_steps:], chunks[i][:overlap]
        gaps = [np.linalg.norm(panda_tcp_position(a[:7]) - panda_tcp_position(b[:7])) for a, b in zip(before, after)]
        shifts.append((i * execute_steps, 100 * float(np.median(gaps))))
    return {"success": bool(result["success"]), "closed_at": closed_at, "shifts": shifts}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--name", required=True, help="results/ladder/chunks-<name>.json")
    parser.add_argument("--n", type=int, default=24, help="validation toys (one trial each)")
    parser.add_argument("--execute-steps", type=int, default=8)
    parser.add_argument("--max-steps", type=int, default=160)
    args = parser.parse_args(argv)

    from lego_min.policy.evaluation import VALIDATION_OBJECTS, episode_plan, object_spec, resolve_objects
    from lego_min.policy.runner import load_policy_runner
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.env import SceneConfig, evaluation_grid, make_env

    configure_vulkan()
    runner = load_policy_runner(args.checkpoint)
    plan = episode_plan(resolve_objects([VALIDATION_OBJECTS]), 1, seed=0, stagger=True)[: args.n]
    image_size = runner.config.get("features", {}).get("image_size") or 128
    env = make_env(object_spec(plan[0]["object_id"]), SceneConfig(image_size=int(image_size), cameras=tuple(runner.cameras)),
                   max_episode_steps=args.max_steps + 1)
    t0, trials = time.perf_counter(), []
    for task in plan:
        env.reset(options={"object": object_spec(task["object_id"])})
        placement = evaluation_grid(task["grid_seed"])[task["placement"]]
        result = trial(env, runner, placement, task["seed"], args.execute_steps, args.max_steps)
        trials.append({"object_id": task["object_id"], **result})
        print(f"{task['object_id']}: {'success' if result['success'] else 'fail'}, "
              f"shifts before closing (cm) {[round(s, 1) for step, s in result['shifts'] if result['closed_at'] is None or step <= result['closed_at']]}")
    env.close()

    def before_closing(group):
        return [s for t in group for step, s in t["shifts"] if t["closed_at"] is None or step <= t["closed_at"]]

    summary = {}
    for label, group in (("success", [t for t in trials if t["success"]]), ("fail", [t for t in trials if not t["success"]])):
        values = before_closing(group)
        summary[label] = {"trials": len(group), "replans": len(values),
                          "median_shift_cm": round(float(np.median(values)), 2) if values else None,
                          "p90_shift_cm": round(float(np.percentile(values, 90)), 2) if values else None}
    out = REPO / "results" / "ladder" / f"chunks-{args.name}.json"
    out.write_text(json.dumps({"name": args.name, "checkpoint": str(args.checkpoint), "execute_steps": args.execute_steps,
                               "command": "python benchmarks/chunk_consistency.py " + " ".join(argv or __import__("sys").argv[1:]),
                               "summary": summary, "seconds": round(time.perf_counter() - t0, 1), "trials": trials}, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
