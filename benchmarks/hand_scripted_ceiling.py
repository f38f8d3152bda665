"""The hand's demonstrator on the evaluation's own trials (issue 23 §3: where is the hand's success lost?).

The hand's demos are the scripted tilted pinch of `lego_min.sim.hand_demos`, placed from the object's true pose
and mesh. A policy cloned from them can at best learn that grasp: an object the demonstrator itself cannot lift
is one the policy has never seen lifted in that way. This runs the demonstrator on exactly the trials of
`lego-min eval` (the same objects, grid placements, yaws and reset seeds; `episode_plan` and `evaluation_grid`),
one attempt each and no cameras, and with `--pair` sets it beside a policy's `eval_info.json` trial for trial:
which trials the demonstrator lifts, which the policy lifts, and how many of the demonstrator's the policy keeps.

    python benchmarks/hand_scripted_ceiling.py --objects val-toys --out results/hand/scripted-val-toys.json
    python benchmarks/hand_scripted_ceiling.py --objects ycb16 \
        --pair data/runs/course-inspire_left/eval/detpool/eval_info.json --out results/hand/scripted-ycb16.json

It is a measurement, not a choice: nothing is tuned on it (ycb16 is the test set).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing


def _table(trials: list[dict], paired: bool) -> dict:
    by_object: dict[str, dict] = defaultdict(lambda: defaultdict(int))
    for t in trials:
        row = by_object[t["object_id"]]
        row["trials"] += 1
        row["scripted"] += t["scripted_success"]
        row["scripted_held_when_closed"] += t["held_when_closed"]
        if paired:
            row["policy"] += t["policy_success"]
            row["both"] += t["policy_success"] and t["scripted_success"]
    return {k: dict(v) for k, v in by_object.items()}


def main(argv: list[str] | None = None) -> None:
    import dataclasses

    from lego_min.policy.evaluation.objects import object_spec, resolve_objects
    from lego_min.policy.evaluation.protocol import VALIDATION_OBJECTS, episode_plan
    from lego_min.sim.embodiment import INSPIRE_LEFT
    from lego_min.sim.env import SceneConfig, evaluation_grid, make_env
    from lego_min.sim.hand_demos import HandGraspConfig, execute_hand_grasp

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--objects", nargs="+", default=["ycb16"], help="as `lego-min eval --objects`: ycb16, "
                        "val-toys, val-objects or ids")
    parser.add_argument("--episodes-per-object", type=int, default=None,
                        help="as `lego-min eval` (default: 16, and 1 for val-toys)")
    parser.add_argument("--seed", type=int, default=0, help="the evaluation's base seed (lego-min eval's default: 0)")
    parser.add_argument("--finger-force-limit", type=float, default=None, help="the six drives' largest torque in N m "
                        "(default: the embodiment's, INSPIRE_LEFT.drive_force_limit, what the demos were collected at)")
    parser.add_argument("--pair", type=Path, default=None, help="a policy's eval_info.json over the same trials")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    stagger = VALIDATION_OBJECTS in args.objects
    per_object = args.episodes_per_object or (1 if stagger else 16)
    policy = None
    if args.pair is not None:  # (object id, episode_ix) -> success
        info = json.loads(args.pair.read_text())
        policy = {(e["object_id"], e["episode_ix"]): bool(e["success"]) for e in info["per_episode"]}
        per_object = args.episodes_per_object or info["config"]["episodes_per_object"]
        args.seed = info["config"].get("seed", args.seed)
    plan = episode_plan(resolve_objects(args.objects), per_object, args.seed, stagger=stagger)
    if policy is not None:
        missing = [(t["object_id"], t["episode_ix"]) for t in plan if (t["object_id"], t["episode_ix"]) not in policy]
        if missing:
            raise SystemExit(f"{args.pair} lacks {len(missing)} of these {len(plan)} trials (first: {missing[0]}): "
                             "pass the same --objects and --episodes-per-object as its evaluation")

    body = INSPIRE_LEFT if args.finger_force_limit is None else dataclasses.replace(
        INSPIRE_LEFT, drive_force_limit=args.finger_force_limit)  # the env sets the body's cap at every load
    env = make_env(None, SceneConfig(cameras=()), obs_mode="none", render_mode=None, embodiment=body)  # as the demos
    config = HandGraspConfig()
    last_squeeze = (config.reach_steps + config.descent_steps + config.settle_steps + config.close_steps
                    + config.squeeze_steps - 1)  # the step before the lift: held when closed?
    trials, current, t0 = [], None, time.perf_counter()
    for task in plan:
        if task["object_id"] != current:
            env.reset(options={"object": object_spec(task["object_id"])})
            current = task["object_id"]
        placement = evaluation_grid(task["grid_seed"])[task["placement"]]
        env.reset(seed=task["seed"], options={"placement": placement})
        _, _, success, held, _ = execute_hand_grasp(env, config)
        trial = {"object_id": task["object_id"], "episode_ix": task["episode_ix"], "placement": task["placement"],
                 "scripted_success": bool(success[-1]), "held_when_closed": bool(held[last_squeeze])}
        if policy is not None:
            trial["policy_success"] = policy[(task["object_id"], task["episode_ix"])]
        trials.append(trial)
        print(f"{task['object_id']:<28} placement {task['placement']:2d}: scripted "
              f"{'lifted' if trial['scripted_success'] else 'failed'}"
              + (f", policy {'lifted' if trial['policy_success'] else 'failed'}" if policy is not None else ""), flush=True)

    per_object_table = _table(trials, policy is not None)
    summary = {key: sum(row[key] for row in per_object_table.values()) for key in next(iter(per_object_table.values()))}
    if policy is not None:
        summary["policy_only"] = summary["policy"] - summary["both"]
    result = {
        "what": "the hand's scripted tilted pinch (HandGraspConfig defaults, the collection's grasp) on the evaluation "
                "protocol's trials, one attempt each, from the object's true pose",
        "command": "python benchmarks/hand_scripted_ceiling.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "finger_force_limit": body.drive_force_limit, "objects": args.objects, "episodes_per_object": per_object, "seed": args.seed,
        "paired_with": str(args.pair) if args.pair else None,
        "seconds": round(time.perf_counter() - t0, 1),
        "summary": summary, "per_object": per_object_table, "trials": trials,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(summary), f"in {result['seconds']} s ->", args.out)


if __name__ == "__main__":
    main()
