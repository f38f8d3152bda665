"""Does the live simulator feed a policy what its training fed it? Step-by-step, on recorded demos.

    python benchmarks/closed_loop_inputs.py --run data/runs/memo16 --rung memo-detpool --n 14

For each demo the env is reset exactly as the demo was (same seed, placement, object) and the demo's own
recorded actions are replayed, live: at every step the observation the evaluation would give the policy
(`lego_min.sim.observation`: state, images, masks, encoded by the rung's own encoder) is compared with what the
training windows hold for that step (the feature cache, rendered afterwards by replaying env states). Then
the rung's policy runs in closed loop from the same start, and the step where its state first leaves the
demo's (by more than 0.01 rad on any arm joint) is recorded, with how many steps before the demo it first
commands the gripper closed.

What it tells apart (the hypotheses of issue 20, §1): state timing (state diff at step t), image timing and
rendering (feature diff at step t while the states agree), the gripper's state (the finger opening column),
the episode start (step 0). Writes results/ladder/inputs-<rung>.json. Training and validation toys only.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
DIVERGED_RAD = 0.01  # an arm joint this far from the demo's: the closed loop has left the demo


def replay_inputs(env, record: dict, runner, episode: dict) -> dict:
    """Replay the demo's actions live; per step, the live state and features against the training ones."""
    from ladder_trace import reset_like

    from lego_min.sim.observation import observe

    obs, _ = reset_like(env, record)
    actions, states, features = (np.asarray(episode[k], np.float32) for k in ("action", "state", "features"))
    state_diff, finger_diff, feature_diff = [], [], []
    for t, action in enumerate(actions):
        observation = observe(env, obs)
        live = runner.encode({c: observation.rgb[c] for c in runner.cameras},
                             {c: observation.mask[c] for c in runner.cameras}).cpu().numpy()
        state_diff.append(float(np.abs(observation.state[:7] - states[t, :7]).max()))
        finger_diff.append(float(abs(observation.state[7] - states[t, 7])))
        feature_diff.append(float(np.abs(live - features[t]).max() / (np.abs(features[t]).max() + 1e-9)))
        obs, *_ = env.step(action)
    return {"state_rad_max": round(max(state_diff), 6), "finger_m_max": round(max(finger_diff), 6),
            "feature_rel_max": round(max(feature_diff), 6), "feature_rel_step0": round(feature_diff[0], 6),
            "feature_rel_median": round(float(np.median(feature_diff)), 6)}


def closed_loop_divergence(env, record: dict, runner, episode: dict, execute_steps: int, max_steps: int) -> dict:
    """The policy from the demo's start: the first step its state leaves the demo's, and its closing lead."""
    from ladder_trace import reset_like

    from lego_min.policy.evaluation import chunk_schedule
    from lego_min.policy.evaluation.protocol import executed_action
    from lego_min.sim.observation import to_bool
    from lego_min.sim.observation import observe

    obs, _ = reset_like(env, record)
    runner.reset()
    states, actions = np.asarray(episode["state"], np.float32), np.asarray(episode["action"], np.float32)
    demo_close = int(np.flatnonzero(actions[:, 7] < 0)[0])
    diverged, close_step, success, chunk = None, None, False, None
    for t in range(max_steps):
        observation = observe(env, obs)
        prediction = runner.act(observation.rgb, observation.mask, observation.state)
        _, index = chunk_schedule(t, execute_steps)
        if index == 0:
            chunk = prediction
        action = executed_action(chunk[index], True)
        if diverged is None and t < len(states) and np.abs(observation.state[:7] - states[t, :7]).max() > DIVERGED_RAD:
            diverged = t
        if close_step is None and action[7] < 0:
            close_step = t
        obs, _, _, _, info = env.step(action.astype(np.float32))
        if to_bool(info["success"]):
            success = True
            break
    return {"success": success, "diverged_at": diverged, "demo_close_step": demo_close, "close_step": close_step,
            "closes_early_by": None if close_step is None else demo_close - close_step}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--rung", required=True, help="a policy of this run: ladder/<rung>/policy")
    parser.add_argument("--demos", choices=("train", "val"), default="train")
    parser.add_argument("--n", type=int, default=14)
    parser.add_argument("--execute-steps", type=int, default=8)
    parser.add_argument("--max-steps", type=int, default=160)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)

    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "benchmarks"))
    import torch

    from lego_min.pipeline import Run
    from lego_min.policy.checkpoint import read_config
    from lego_min.policy.data import open_feature_cache
    from lego_min.policy.oracle import OracleFeatures
    from lego_min.policy.runner import load_policy_runner
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.recording import read_json

    configure_vulkan()
    torch.set_num_threads(args.threads)
    run = Run(args.run.name, args.run.resolve())
    checkpoint = run.root / "ladder" / args.rung / "policy" / "checkpoints" / "last"
    runner = load_policy_runner(checkpoint, None)
    oracle = hasattr(runner.encoder, "bind")
    pooling = read_config(checkpoint).get("features", {}).get("pooling") or "detpool"
    caches = run.outputs("features")["caches" if args.demos == "train" else "val_caches"]
    cache = open_feature_cache(Path(caches.get(pooling) or next(iter(caches.values()))))
    source = OracleFeatures(cache) if oracle else cache
    dataset = Path(cache.path).parent.parent
    records = {str(r["episode_id"]): r for r in read_json(dataset / "trajectories.json")["episodes"]}

    env, trials, t0 = None, [], time.perf_counter()
    for episode_id in list(source.episode_ids)[: args.n]:
        record, episode = records[str(episode_id)], source.load_episode(episode_id)
        if env is None:
            scene = SceneConfig(**{**record["env_kwargs"]["scene_config"], "image_size": int(cache.meta.get("spec", {}).get("image_size", 128)),
                                   "cameras": tuple(runner.cameras)})
            env = make_env(ObjectSpec.from_dict(record["env_kwargs"]["obj"]), scene, max_episode_steps=args.max_steps + 1)
        if oracle:
            runner.encoder.bind(env)
        trial = {"episode_id": str(episode_id), "toy_id": record.get("toy_id"),
                 "replay": replay_inputs(env, record, runner, episode),
                 "policy": closed_loop_divergence(env, record, runner, episode, args.execute_steps, args.max_steps)}
        trials.append(trial)
        print(json.dumps(trial), flush=True)
    env.close()

    early = [t["policy"]["closes_early_by"] for t in trials if t["policy"]["closes_early_by"] is not None]
    diverged = [t["policy"]["diverged_at"] for t in trials if t["policy"]["diverged_at"] is not None]
    summary = {
        "n": len(trials),
        "policy_success": sum(t["policy"]["success"] for t in trials),
        "replay_state_rad_max": max(t["replay"]["state_rad_max"] for t in trials),
        "replay_finger_m_max": max(t["replay"]["finger_m_max"] for t in trials),
        "replay_feature_rel_step0_max": max(t["replay"]["feature_rel_step0"] for t in trials),
        "replay_feature_rel_median": float(np.median([t["replay"]["feature_rel_median"] for t in trials])),
        "replay_feature_rel_max": max(t["replay"]["feature_rel_max"] for t in trials),
        "diverged_at_median": float(np.median(diverged)) if diverged else None,
        "closes_early_by_median": float(np.median(early)) if early else None,
        "closes_early_in": sum(e > 0 for e in early),
        "closes_late_in": sum(e < 0 for e in early),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    result = {"command": "python benchmarks/closed_loop_inputs.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "summary": summary, "trials": trials}
    out = REPO / "results" / "ladder" / f"inputs-{args.rung}-{args.demos}.json"
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
