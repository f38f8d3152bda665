"""Where a policy leaves its demonstrations: closed loop at a demo's own placement, beside the demo.

    python benchmarks/ladder_trace.py --run data/runs/course --rung oracle-c16 --demos val --n 12

For each of the first N demos (of the validation toys, or of the training toys with `--demos train`) the
env is reset exactly as the demo was (same seed, placement and object), then
  - the demo's recorded actions are replayed (the reference: it must succeed),
  - the rung's policy runs in closed loop from the same start,
  - the policy is also fed the demo's own history (teacher forcing) at every step, and its first predicted
    action is compared with the demo's next action.
It reports per trial: success of both, the TCP's height above the object's centre of mass and its
horizontal distance when the gripper is first commanded closed, the step of that command, how far the
hand then sits above the TCP its commanded joints would give (blocked_cm: a finger resting on the object
holds it up), the wrist angle q7 of both, how far the
closed-loop joints drift from the demo's (rad), the teacher-forced error of the arm joints (rad) and gripper
command by phase (reach, close, lift), and the teacher-forced error (TCP, cm) of the grasp the policy heads
for: the last action of the chunk it predicts 16 steps before the demo closes.
Writes results/ladder/trace-<rung>-<demos>.json. Validation and training toys only; never ycb16.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def closing_geometry(trace) -> dict:
    """Where the TCP was relative to the object's centre of mass at the first closing command (cm), from the
    evaluation's own diagnostics (lego_min.policy.evaluation.rollout.GraspTrace); empty if the gripper never closed."""
    summary = trace.summary()
    offset = summary.get("close_offset_m")  # object centre of mass minus TCP, metres
    if offset is None:
        return {}
    return {"close_step": summary["close_step"], "close_dz_cm": round(-100 * offset[2], 2),
            "close_dxy_cm": round(100 * float(np.hypot(offset[0], offset[1])), 2)}


def reset_like(env, record: dict):
    from lego_min.sim.objects import ObjectSpec

    options = {"object": ObjectSpec.from_dict(record["env_kwargs"]["obj"]), **record["reset_kwargs"].get("options", {})}
    return env.reset(seed=record["reset_kwargs"].get("seed"), options=options)


def replay(env, record: dict, actions: np.ndarray) -> dict:
    from lego_min.policy.evaluation.rollout import GraspTrace
    from lego_min.sim.observation import to_bool

    reset_like(env, record)
    trace = GraspTrace(env)
    success = False
    for t, action in enumerate(actions):
        _, _, _, _, info = env.step(action.astype(np.float32))
        trace.after_step(action, t + 1)
        success = success or to_bool(info["success"])
    closed = np.flatnonzero(actions[:, 7] < 0)
    wrist = {"q7": round(float(actions[closed[0], 6]), 3)} if len(closed) else {}
    return {"success": success, **closing_geometry(trace), **wrist}


def ensembled(chunks: list[tuple[int, np.ndarray]], t: int, decay: float) -> np.ndarray:
    """ACT's temporal ensemble: every stored chunk's action for step t, weighted exp(-decay * i), i = 0 the oldest."""
    actions = [chunk[t - start] for start, chunk in chunks if 0 <= t - start < len(chunk)]
    weights = np.exp(-decay * np.arange(len(actions)))
    return (np.stack(actions) * weights[:, None]).sum(0) / weights.sum()


def closed_loop(env, record: dict, runner, execute_steps: int, max_steps: int, tcp: "TcpKinematics",
                ensemble: float | None = None) -> dict:
    """The policy from the demo's start. Besides the evaluation's diagnostics, at the first closing command:
    blocked_cm, how far the real TCP sits above the TCP the commanded joints would give (a finger resting on
    the object holds the hand up), and the commanded wrist angle q7 (rad)."""
    from lego_min.policy.evaluation import GraspTrace, chunk_schedule
    from lego_min.sim.observation import to_bool
    from lego_min.sim.observation import first_env_numpy, observe

    obs, _ = reset_like(env, record)
    runner.reset()
    trace = GraspTrace(env)
    chunk, success, qpos, chunks, at_close = None, False, [], [], {}
    for t in range(max_steps):
        observation = observe(env, obs)
        rgb = {c: observation.rgb[c] for c in runner.cameras}
        mask = {c: observation.mask[c] for c in runner.cameras}
        prediction = runner.act_features(runner.encode(rgb, mask), observation.state)
        if ensemble is not None:
            chunks = [(s, c) for s, c in chunks if t - s < len(c)] + [(t, prediction)]
            action = ensembled(chunks, t, ensemble)
        else:
            _, index = chunk_schedule(t, execute_steps)  # the evaluation's replanning schedule
            if index == 0:
                chunk = prediction
            action = chunk[index]
        qpos.append(np.asarray(observation.state, float))
        obs, _, _, truncated, info = env.step(action.astype(np.float32))
        trace.after_step(action, t + 1)
        if not at_close and float(action[7]) < 0:
            actual = first_env_numpy(env.unwrapped.agent.tcp.pose.p).astype(float)
            at_close = {"blocked_cm": round(100 * float(actual[2] - tcp.world(action[:7])[2]), 2), "q7": round(float(action[6]), 3)}
        if to_bool(info["success"]):
            success = True
            break
    return {"success": success, "steps": t + 1, **closing_geometry(trace), **at_close, "_qpos": np.stack(qpos)}


class TcpKinematics:
    """Forward kinematics of the Panda's TCP (lego_min.sim.panda, numpy): joint targets -> a point in metres."""

    def __init__(self, env):
        root = env.unwrapped.agent.robot.pose  # the kinematics' frame is the robot's base
        self.base = np.asarray(root.sp.to_transformation_matrix()) if hasattr(root, "sp") else np.eye(4)

    def __call__(self, arm: np.ndarray) -> np.ndarray:
        """The TCP in the robot's base frame."""
        from lego_min.sim.panda import panda_tcp_position

        return panda_tcp_position(arm)

    def world(self, arm: np.ndarray) -> np.ndarray:
        """The TCP in the world frame."""
        return self.base[:3, :3] @ self(arm) + self.base[:3, 3]


def teacher_forced(runner, vision: np.ndarray, states: np.ndarray, actions: np.ndarray, phases: np.ndarray,
                   tcp: TcpKinematics) -> dict:
    """The policy fed the demo's own history at every step.

    Per phase: mean |first predicted arm action - demo action| (rad, mean over joints) and gripper error.
    grasp_cm: how far (TCP, cm) the last action of the chunk predicted 16 steps before the demo closes lies
    from the demo's action at that step -- how well the policy knows the grasp it is heading for.
    """
    import torch

    runner.reset()
    arm_err, grip_err = [], []
    closing = np.flatnonzero(actions[:, 7] < 0)
    ahead_from = int(closing[0]) - 16 if len(closing) else -1
    grasp_cm = None
    for t in range(len(states)):
        prediction = runner.act_features(torch.from_numpy(vision[t]), states[t])
        arm_err.append(float(np.abs(prediction[0, :7] - actions[t, :7]).mean()))
        grip_err.append(float(abs(prediction[0, 7] - actions[t, 7])))
        if t == ahead_from:
            last = len(prediction) - 1
            grasp_cm = round(100 * float(np.linalg.norm(tcp(prediction[last, :7]) - tcp(actions[t + last, :7]))), 2)
    arm_err, grip_err = np.array(arm_err), np.array(grip_err)
    out = {"grasp_cm": grasp_cm}
    for name in ("reach", "close", "lift"):
        sel = phases == name
        if sel.any():
            out[name] = {"arm_rad": round(float(arm_err[sel].mean()), 4), "gripper": round(float(grip_err[sel].mean()), 3)}
    return out


def demo_phases(actions: np.ndarray, grasped: np.ndarray | None) -> np.ndarray:
    """reach until the first closed command, close until the object is first grasped (or 8 steps), then lift."""
    closed = np.flatnonzero(actions[:, 7] < 0)
    phases = np.full(len(actions), "reach", dtype=object)
    if len(closed):
        first = closed[0]
        held = np.flatnonzero(grasped[first:]) if grasped is not None else np.array([])
        lift_from = first + (held[0] if len(held) else 8)
        phases[first:lift_from] = "close"
        phases[lift_from:] = "lift"
    return phases


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--rung", required=True, help="a ladder rung of this run (ladder/<rung>/policy)")
    parser.add_argument("--demos", choices=("val", "train"), default="val")
    parser.add_argument("--n", type=int, default=12)
    parser.add_argument("--execute-steps", type=int, default=8)
    parser.add_argument("--max-steps", type=int, default=160)
    parser.add_argument("--ensemble", type=float, default=None,
                        help="ACT temporal ensembling with this decay (replaces --execute-steps): a new chunk every step")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=None,
                        help="the feature cache of the demos (default: the run's own features step); any cache of "
                             "the same demos serves the oracle, which reads only its states and actions")
    args = parser.parse_args(argv)

    sys.path.insert(0, str(REPO))
    import torch

    from lego_min.pipeline import Run
    from lego_min.policy.checkpoint import read_config
    from lego_min.policy.data import open_feature_cache
    from lego_min.policy.runner import load_policy_runner
    from lego_min.policy.oracle import OracleFeatures
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.recording import read_json, read_trajectory

    configure_vulkan()
    torch.set_num_threads(args.threads)
    run = Run(args.run.name, args.run.resolve())
    checkpoint = run.root / "ladder" / args.rung / "policy" / "checkpoints" / "last"
    runner = load_policy_runner(checkpoint, None)
    oracle = hasattr(runner.encoder, "bind")
    if args.cache is not None:
        cache_path = args.cache
    else:
        features = run.outputs("features")
        key = "val_caches" if args.demos == "val" else "caches"
        pooling = read_config(checkpoint).get("features", {}).get("pooling") or "detpool"
        cache_path = Path(features[key].get(pooling) or next(iter(features[key].values())))
    cache = open_feature_cache(cache_path)
    source = OracleFeatures(cache) if oracle else cache
    dataset = Path(cache.path).parent.parent
    records = {str(r["episode_id"]): r for r in read_json(dataset / "trajectories.json")["episodes"]}

    env, trials = None, []
    t0 = time.perf_counter()
    for episode_id in list(source.episode_ids)[: args.n]:
        record = records[str(episode_id)]
        episode = source.load_episode(episode_id)
        trajectory = read_trajectory(dataset, int(str(episode_id)))
        grasped = np.asarray(trajectory["grasped"]) if "grasped" in trajectory else None
        if env is None:
            scene = SceneConfig(**{**record["env_kwargs"]["scene_config"], "image_size": 128,
                                   "cameras": tuple(runner.cameras)})
            env = make_env(ObjectSpec.from_dict(record["env_kwargs"]["obj"]), scene,
                           max_episode_steps=args.max_steps + 1)
            tcp = TcpKinematics(env)
        if oracle:
            runner.encoder.bind(env)
        demo = replay(env, record, np.asarray(episode["action"]))
        policy = closed_loop(env, record, runner, args.execute_steps, args.max_steps, tcp, args.ensemble)
        qpos = policy.pop("_qpos")
        n = min(len(qpos), len(episode["state"]))
        tf = teacher_forced(runner, np.asarray(episode["features"], np.float32), np.asarray(episode["state"], np.float32),
                            np.asarray(episode["action"], np.float32), demo_phases(np.asarray(episode["action"]), grasped), tcp)
        trials.append({"episode_id": str(episode_id), "toy_id": record.get("toy_id"), "demo": demo, "policy": policy,
                       "arm_drift_rad_median": round(float(np.median(np.abs(qpos[:n, :7] - np.asarray(episode["state"])[:n, :7]))), 4),
                       "teacher_forced": tf})
        print(json.dumps(trials[-1]), flush=True)
    env.close()

    def median(path, digits=2):
        values = [v for v in (path(t) for t in trials) if v is not None]
        return round(float(np.median(values)), digits) if values else None

    summary = {
        "demo_success": sum(t["demo"]["success"] for t in trials),
        "policy_success": sum(t["policy"]["success"] for t in trials),
        "n": len(trials),
        "close_dz_cm_median": {"demo": median(lambda t: t["demo"].get("close_dz_cm")),
                               "policy": median(lambda t: t["policy"].get("close_dz_cm"))},
        "close_dxy_cm_median": {"demo": median(lambda t: t["demo"].get("close_dxy_cm")),
                                "policy": median(lambda t: t["policy"].get("close_dxy_cm"))},
        "close_step_median": {"demo": median(lambda t: t["demo"].get("close_step")),
                              "policy": median(lambda t: t["policy"].get("close_step"))},
        "teacher_forced_arm_rad_median": {ph: median(lambda t, ph=ph: t["teacher_forced"].get(ph, {}).get("arm_rad"), 3)
                                          for ph in ("reach", "close", "lift")},
        "teacher_forced_grasp_cm_median": median(lambda t: t["teacher_forced"].get("grasp_cm")),
        "arm_drift_rad_median": median(lambda t: t["arm_drift_rad_median"], 3),
        # a failed trial whose hand sits over 1 cm above where its joints point: a finger rests on the object
        "failures_blocked": sum(not t["policy"]["success"] and t["policy"].get("blocked_cm", 0) > 1.0 for t in trials),
        "failures": sum(not t["policy"]["success"] for t in trials),
        "blocked_cm_median": {"success": median(lambda t: t["policy"].get("blocked_cm") if t["policy"]["success"] else None),
                              "failure": median(lambda t: None if t["policy"]["success"] else t["policy"].get("blocked_cm"))},
        "wrist_error_rad_median": median(lambda t: abs(t["policy"]["q7"] - t["demo"]["q7"])
                                         if "q7" in t["policy"] and "q7" in t["demo"] else None, 3),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    result = {"command": "python benchmarks/ladder_trace.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "summary": summary, "trials": trials}
    mode = f"ensemble{args.ensemble:g}" if args.ensemble is not None else f"exec{args.execute_steps}"
    out = REPO / "results" / "ladder" / f"trace-{args.rung}-{args.demos}-{mode}.json"
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
