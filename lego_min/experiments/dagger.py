"""DAgger with the motion planner as the expert (issue 20, §3; Ross et al. 2011): label the states the policy visits.

A cloned policy sees only the demos' states in training; in closed loop its small errors take it to states no
demo visited, where it has learnt nothing (chapter 5's traces: the hand ends 2-3 cm beside the grasp and closes
there). DAgger runs the policy, asks the expert what it should have done in the states it reached, adds those
labels to the data and retrains. Here the expert is the demos' own planner, which can plan from any state:

1. a *rollout*: the current policy runs on a training toy at a new placement (the evaluation's closed loop,
   lego_min.policy.evaluation.rollout; a resting pose with no grasp is swapped for one the toy's demos lie in),
   and every step's env state and executed action are kept;
2. *takeovers*: at a few of its steps s (the last step before the policy closed the gripper, where the error
   is largest, unless `takeover_at_close=False`, plus others drawn from the approach), the env is restored to the rollout's state s and the
   planner completes the grasp from there exactly as it makes a demo (`lego_min.sim.demos.plan_and_execute`:
   grasps on the object as it now lies, pre-grasp, descent, close, lift); with `expert="near"` it takes the
   good grasp nearest the hand and descends from where the hand is instead of backing off to a demo's pre-grasp;
   with `close_here=True`, at the step before the policy closed it first tries closing right there
   (`lego_min.sim.demos.close_here`) and keeps that when it lifts, so that step's label is not always "not yet";
3. each takeover that lifts the object becomes one episode of a *DAgger dataset* in the demo format
   (ManiSkill h5 + json, so `lego-min render` and `lego-min features` work on it): the rollout's first s steps,
   then the expert's. Its record says `labelled_from` = s: training windows start there (the history before s
   is the policy's own, which is the point; the policy's actions are never targets).

`DaggerSource` joins the demos and DAgger datasets into one feature source for `lego_min.policy.train`, and
`TrajectoryStates` reads a dataset's robot states straight from its recorded env states, so the oracle rung
trains on a DAgger dataset without rendering it. `benchmarks/dagger.py` runs the rounds (collect, train on the
aggregate, evaluate on both validation sets). Results: results/ladder/ (README there).

Measured on chapter 5's ladder (one round, validation toys / everyday objects): the oracle (tiny) 12/48 -> 14/48
and 10/24 -> 17/24 with 250 rollouts; DetPool (mini) 14/48 -> 17/48 and 6/24 -> 7/24 with 128. The first rung
that moves both policies the same way on both sets; only the oracle's objects reach the edge of the noise.
With `expert="near"` the oracle reached 17/48 and 13/24 after one round, 12/48 and 17/24 after two (results/ladder).

Each rollout is one unit of work: its episodes and a small record under `rollouts/` are written when it ends,
so a killed collection resumes at the rollout in progress.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lego_min.errors import UserError
from lego_min.sim import recording

LABELLED_FROM = "labelled_from"  # trajectories.json info key: the first step whose actions are the expert's
ROLLOUTS_DIR = "rollouts"
EXPERTS = ("demo", "near")  # DaggerConfig.expert
WRIST_METRES_PER_RAD = 0.05  # "near": a wrist turned 1 rad away counts like a grasp 5 cm away


@dataclass
class DaggerConfig:
    """One round of DAgger data: `rollouts` closed-loop runs of `checkpoint` on the toys of `demos`."""

    checkpoint: Path  # the policy whose visited states are labelled
    demos: Path  # the demo dataset it was trained on: its toys, scene and demo settings
    out: Path  # the DAgger dataset folder (demo format); resumes
    rollouts: int = 250  # one per training toy (cycling), each at a new placement
    takeovers: int = 2  # expert takeovers per rollout: the step before closing, plus others from the approach
    min_prefix: int = 4  # earliest takeover step (a takeover at 0 is a plain demo)
    execute_steps: int = 8
    max_steps: int = 160
    binarize_gripper: bool = True
    seed: int = 0
    workers: int = 2
    first_episode_id: int = 1_000_000  # DAgger episode ids never collide with the demos'
    # How the expert completes a takeover. "demo": exactly as a demo is made (the best-scoring grasp, the
    # pre-grasp 8 cm back, then down): from a hand already beside the object that label says "back off and come
    # again", and more of it taught the oracle to hesitate (round 2). "near": of the best grasps the one nearest
    # the hand (position and wrist), reached from where the hand is: sideways, then the short descent left.
    expert: str = "demo"
    # Take over at the step before the policy closed (True) or only at steps drawn from its approach (False):
    # at the closing step the expert's label is always "not yet" (it closes later), and two rounds with it made
    # the oracle postpone closing until time ran out in 17 of 48 trials, whichever expert planned.
    takeover_at_close: bool = True
    # At the step before the policy closed, first try closing right there (`sim.demos.close_here`: the arm held,
    # the gripper shut, the demos' lift): if that lifts, the label is "close here"; otherwise the expert's plan
    # ("go there, then close"). Without it that step's label is always "not yet".
    close_here: bool = False


def demo_config_of(demos: Path):
    """The DemoConfig the demos of `demos` were made with (what run.json records beyond the defaults)."""
    from lego_min.sim.demos import DemoConfig
    from lego_min.sim.grasps import GraspConfig

    run = recording.read_json(Path(demos) / "run.json")
    grasp = GraspConfig(approach_cone_deg=run["approach_cone_deg"]) if "approach_cone_deg" in run else GraspConfig()
    return DemoConfig(grasp_choice=run.get("grasp_choice", DemoConfig.grasp_choice), reach_noise=0.0,
                      descent_steps=run.get("descent_steps", DemoConfig.descent_steps),
                      grasp_settle_steps=run.get("grasp_settle_steps", DemoConfig.grasp_settle_steps), grasp=grasp)


def rollout_tasks(config: DaggerConfig) -> list[dict]:
    """One task per rollout: the toy's first demo record (object and scene) and a fresh reset seed."""
    records = recording.read_json(Path(config.demos) / "trajectories.json")["episodes"]
    first_of_toy: dict[str, dict] = {}
    poses_of_toy: dict[str, set] = {}
    for record in records:
        first_of_toy.setdefault(record["toy_id"], record)
        pose = record.get("reset_kwargs", {}).get("options", {}).get("placement", {}).get("pose_index")
        if pose is not None:
            poses_of_toy.setdefault(record["toy_id"], set()).add(int(pose))
    toys = list(first_of_toy.values())
    if not toys:
        raise UserError(f"{config.demos} lists no demos in trajectories.json: collect demos first (`lego-min collect`)")
    seeds = np.random.SeedSequence([config.seed, 20]).generate_state(config.rollouts)
    tasks = []
    for i in range(config.rollouts):
        toy = toys[i % len(toys)]
        tasks.append({"rollout": i, "toy_id": toy["toy_id"], "n_primitives": toy["n_primitives"], "env_kwargs": toy["env_kwargs"],
                      "seed": int(seeds[i] % (2**31)), "pose_indices": sorted(poses_of_toy.get(toy["toy_id"], ()))})
    return tasks


def takeover_steps(n_steps: int, close_step: int | None, count: int, min_prefix: int, rng: np.random.Generator,
                   at_close: bool = True) -> list[int]:
    """Where the expert takes over a rollout of `n_steps` steps: the step before the policy first commanded the
    gripper closed (close_step is 1-based: the step that executed it) or the last step, plus `count - 1` drawn
    without replacement from the steps between `min_prefix` and it. at_close=False: all `count` drawn from those
    earlier steps, none at the step before closing (where the expert's label is always "not yet")."""
    if count < 1 or n_steps < 1:
        return []
    last = (close_step - 1) if close_step else n_steps - 1
    last = max(0, min(last, n_steps - 1))
    earlier = np.arange(min(min_prefix, last), last)
    if not at_close and len(earlier):
        return sorted(int(s) for s in rng.choice(earlier, size=min(count, len(earlier)), replace=False))
    extra = rng.choice(earlier, size=min(count - 1, len(earlier)), replace=False) if len(earlier) else []
    return sorted({last, *[int(s) for s in extra]})


def collect_dagger(config: DaggerConfig) -> Path:
    """Collect (or resume) one round's DAgger dataset; returns its folder (demo format, merged)."""
    out = Path(config.out)
    checkpoint = Path(config.checkpoint)
    if not (checkpoint / "config.json").exists():
        raise UserError(f"{checkpoint} is not a policy checkpoint (no config.json): pass a folder like .../checkpoints/last")
    if config.rollouts < 1 or config.takeovers < 1 or config.workers < 1:
        raise UserError("rollouts, takeovers and workers must all be >= 1")
    if config.expert not in EXPERTS:
        raise UserError(f"expert {config.expert!r} is not one of {', '.join(EXPERTS)}")
    tasks = rollout_tasks(config)
    settings = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(config).items() if k not in ("workers", "out")}
    settings_path = out / "dagger.json"
    defaults = {k: v for k, v in asdict(DaggerConfig(checkpoint=Path(), demos=Path(), out=Path())).items() if k in settings}
    if settings_path.exists() and {**defaults, **recording.read_json(settings_path)} != settings:  # a later option: its default
        raise UserError(f"{out} holds DAgger data made with other settings ({settings_path}): pass another --out")
    (out / ROLLOUTS_DIR).mkdir(parents=True, exist_ok=True)
    recording.atomic_write_text(settings_path, json.dumps(settings, indent=1))
    recording.completed_episode_ids(out)  # removes temp files a killed run left
    todo = [t for t in tasks if not (out / ROLLOUTS_DIR / f"r_{t['rollout']:05d}.json").exists()]
    worker_config = {**settings, "out": str(out)}
    t0 = time.perf_counter()
    for n, summary in enumerate(_run_all(todo, worker_config, min(config.workers, max(1, len(todo)))), 1):
        print(f"  rollout {summary['rollout']:4d} {summary['toy_id']}: policy {'success' if summary['policy_success'] else 'fail   '}"
              f", takeovers at {summary['takeover_steps']} -> {sum(summary['expert_success'])} labelled episodes "
              f"({summary['seconds']:.1f} s) [{len(tasks) - len(todo) + n}/{len(tasks)}]", flush=True)
    summaries = [recording.read_json(p) for p in sorted((out / ROLLOUTS_DIR).glob("r_*.json"))]
    env_info = recording.read_json(Path(config.demos) / "trajectories.json")["env_info"]
    recording.finalize(out, env_info, extra={"dagger": settings})
    stats = {
        "rollouts": len(summaries),
        "policy_success": sum(s["policy_success"] for s in summaries),
        "takeovers": sum(len(s["takeover_steps"]) for s in summaries),
        "labelled_episodes": sum(sum(s["expert_success"]) for s in summaries),
        "closed_here": sum(r == "closed_here" for s in summaries for r in s["expert_reasons"]),
        "labelled_steps": sum(s["labelled_steps"] for s in summaries),
        "seconds_this_run": round(time.perf_counter() - t0, 1),
    }
    recording.atomic_write_text(out / "stats.json", json.dumps(stats, indent=1))
    return out


# Workers: each keeps a runner, a camera env for the rollouts and a planning env for the takeovers.

_WORKER: dict = {}


def _init_worker(config: dict) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    from lego_min.policy.runner import load_policy_runner
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.demos import make_planning_env
    from lego_min.sim.planner import ArmPlanner

    configure_vulkan()
    torch.set_num_threads(1)
    _WORKER.clear()
    _WORKER["config"] = config
    _WORKER["runner"] = load_policy_runner(config["checkpoint"])
    _WORKER["demo_config"] = demo_config_of(Path(config["demos"]))
    _WORKER["plan_env"] = make_planning_env()
    _WORKER["plan_env"].reset(seed=0)
    _WORKER["planner"] = ArmPlanner(_WORKER["plan_env"], _WORKER["demo_config"].planner)
    _WORKER["env"] = None


def _camera_env(task: dict):
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec

    runner = _WORKER["runner"]
    spec = ObjectSpec.from_dict(task["env_kwargs"]["obj"])
    if _WORKER["env"] is None:
        scene = dict(task["env_kwargs"]["scene_config"])
        image_size = runner.config.get("features", {}).get("image_size") or scene.get("image_size", 128)
        scene.update(cameras=tuple(runner.cameras), image_size=int(image_size))
        _WORKER["env"] = make_env(spec, SceneConfig(**scene), max_episode_steps=_WORKER["config"]["max_steps"] + 1)
    return _WORKER["env"], spec


def _run_task(task: dict) -> dict:
    from lego_min.policy.evaluation.rollout import run_episode
    from lego_min.sim.demos import close_here, resolved_placement

    config = _WORKER["config"]
    out = Path(config["out"])
    t0 = time.perf_counter()
    for k in range(config["takeovers"]):  # a rollout killed before its record: its episodes are redone, none kept
        recording.episode_path(out, config["first_episode_id"] + task["rollout"] * config["takeovers"] + k).unlink(missing_ok=True)
    env, spec = _camera_env(task)
    env.reset(seed=task["seed"], options={"object": spec})  # draws the placement (and resting pose) from the seed
    placement = resolved_placement(env)
    poses = task.get("pose_indices") or []
    if poses and placement["pose_index"] not in poses and not _has_grasps(env, task["seed"]):
        # a resting pose with no grasp (a long toy lying flat): the collection moved such a toy to another pose,
        # and here the expert could label nothing; take a pose the toy's demos lie in instead. Every other pose
        # stays as drawn: DAgger labels the states the policy meets at test time, in any resting pose.
        placement["pose_index"] = poses[task["seed"] % len(poses)]
        env.reset(seed=task["seed"], options={"placement": placement})
        placement = resolved_placement(env)
    runner = _WORKER["runner"]
    if hasattr(runner.encoder, "bind"):  # the oracle reads the true object from the env
        runner.encoder.bind(env)
    states, actions = [], []

    def keep(t, action):  # the state the observation of step t was rendered in, and what the policy sent
        states.append(env.unwrapped.get_state_dict())
        actions.append(np.asarray(action, np.float32))

    result = run_episode(env, runner, placement, task["seed"], config["execute_steps"], config["max_steps"],
                         binarize_gripper=config["binarize_gripper"], on_step=keep)
    rng = np.random.default_rng(task["seed"])
    steps = takeover_steps(len(actions), result.get("close_step"), config["takeovers"], config["min_prefix"], rng,
                           at_close=config["takeover_at_close"])
    plan_env, planner, demo_config = _WORKER["plan_env"], _WORKER["planner"], _WORKER["demo_config"]
    expert_success, expert_reasons, labelled_steps = [], [], 0
    close_at = steps[-1] if config["takeover_at_close"] and steps else None  # takeover_steps: the closing step is last

    def restore(step: int) -> None:  # the planning env in the rollout's state at `step`
        plan_env.reset(seed=task["seed"], options={"object": spec, "placement": placement})
        plan_env.unwrapped.set_state_dict(states[step])

    for k, s in enumerate(steps):
        restore(s)
        expert = None
        if config["close_here"] and s == close_at:
            expert = close_here(plan_env, planner, demo_config)
            if not expert.success:  # the hand is not at a grasp: plan from a clean copy of the same state
                expert = None
                restore(s)
        if expert is None:
            expert = _plan_from_here(plan_env, planner, demo_config, config["expert"], rng)
        ok = bool(expert is not None and expert.success)
        expert_success.append(ok)
        expert_reasons.append("no_grasp" if expert is None else "closed_here" if ok and expert.grasp is None else expert.reason)
        if not ok:
            continue
        prefix = recording.stack_states(states[:s]) if s else None
        env_states = expert.env_states if prefix is None else _concat_trees(prefix, expert.env_states)
        episode = recording.Episode(
            episode_id=config["first_episode_id"] + task["rollout"] * config["takeovers"] + k,
            toy_id=task["toy_id"], n_primitives=task["n_primitives"], demo_index=task["rollout"],
            reset_kwargs={"seed": task["seed"], "options": {"placement": placement}}, env_kwargs=task["env_kwargs"],
            actions=np.concatenate([np.asarray(actions[:s], np.float32).reshape(-1, 8), expert.actions]),
            env_states=env_states,
            success=np.concatenate([np.zeros(s, bool), expert.success_flags]),
            info={LABELLED_FROM: int(s), "rollout": task["rollout"], "policy_success": bool(result["success"]),
                  "policy_close_offset_m": result.get("close_offset_m"),
                  "grasp": None if expert.grasp is None else dict(width=expert.grasp.width, score=expert.grasp.score,
                                                                  center_world=expert.grasp.center.tolist())},
        )
        recording.write_episode(out, episode)
        labelled_steps += len(expert.actions)
    summary = {"rollout": task["rollout"], "toy_id": task["toy_id"], "seed": task["seed"], "placement": placement,
               "policy_success": bool(result["success"]), "policy_steps": len(actions), "close_step": result.get("close_step"),
               "takeover_steps": steps, "expert_success": expert_success, "expert_reasons": expert_reasons, "labelled_steps": labelled_steps,
               "seconds": round(time.perf_counter() - t0, 2)}
    recording.atomic_write_text(out / ROLLOUTS_DIR / f"r_{task['rollout']:05d}.json", json.dumps(summary))
    return summary


def _plan_from_here(plan_env, planner, demo_config, expert: str, rng: np.random.Generator):
    """The planner's grasp from the env's current state (None: no grasp on the object as it lies)."""
    from lego_min.sim.demos import object_world_mesh, plan_and_execute
    from lego_min.sim.grasps import canonical_order, sample_grasps

    mesh, com = object_world_mesh(plan_env)
    grasps = sample_grasps(mesh, com, table_z=0.0, config=demo_config.grasp, rng=rng)
    if demo_config.grasp_choice == "canonical":
        grasps = canonical_order(grasps, mesh.vertices, demo_config.grasp)
    # "diverse" and "best" both take the best-scoring feasible grasp here: a takeover has no earlier demos to differ from
    hand = None
    if expert == "near":
        hand = plan_env.unwrapped.hand_pose.to_transformation_matrix()[0].cpu().numpy().astype(float)
        grasps = nearest_grasps(grasps[: 3 * demo_config.max_candidates], hand)
    if not grasps:
        return None
    return plan_and_execute(plan_env, planner, grasps, demo_config, rng, hand_position=None if hand is None else hand[:3, 3])


def _has_grasps(env, seed: int) -> bool:
    """Whether the demos' grasp sampler finds any grasp on the object as it lies now."""
    from lego_min.sim.demos import object_world_mesh
    from lego_min.sim.grasps import sample_grasps

    mesh, com = object_world_mesh(env)
    return bool(sample_grasps(mesh, com, table_z=0.0, config=_WORKER["demo_config"].grasp, rng=np.random.default_rng(seed)))


def nearest_grasps(grasps: list, hand_pose: np.ndarray) -> list:
    """Grasps ordered by how far the hand (a 4x4 TCP pose) is from each: the distance between the TCP positions
    plus WRIST_METRES_PER_RAD times the rotation between them, the jaw's half-turn symmetry about the approach
    axis taken into account (two fingers alike: a grasp turned by pi is the same grasp)."""
    flip = np.diag([-1.0, -1.0, 1.0])  # half a turn about the TCP's own z (the approach axis)

    def cost(grasp) -> float:
        pose = grasp.matrix()
        angles = []
        for rotation in (pose[:3, :3], pose[:3, :3] @ flip):
            cos = (np.trace(hand_pose[:3, :3].T @ rotation) - 1) / 2
            angles.append(float(np.arccos(np.clip(cos, -1.0, 1.0))))
        return float(np.linalg.norm(pose[:3, 3] - hand_pose[:3, 3])) + WRIST_METRES_PER_RAD * min(angles)

    return sorted(grasps, key=cost)


def _concat_trees(first: dict, second: dict) -> dict:
    """Two stacked env-state trees one after the other along time."""
    return {k: _concat_trees(v, second[k]) if isinstance(v, dict) else np.concatenate([v, second[k]]) for k, v in first.items()}


def _close_worker() -> None:
    for key in ("env", "plan_env"):
        if _WORKER.get(key) is not None:
            _WORKER[key].close()
    _WORKER.clear()


def _run_all(todo: list[dict], worker_config: dict, workers: int):
    from lego_min.workers import run_tasks

    yield from run_tasks(_run_task, todo, _init_worker, worker_config, workers, close_worker=_close_worker)


# Training on demos + DAgger data


def panda_state_from_env_states(env_states: dict) -> np.ndarray:
    """(T+1, 8) policy states (7 arm joints + gripper opening) from a recorded episode's env states: the same
    numbers the replay's observation reads (lego_min.sim.observation.robot_state), without rendering."""
    articulations = env_states["articulations"]
    if len(articulations) != 1:
        raise ValueError(f"expected one articulation (the robot) in the env states, got {sorted(articulations)}")
    qpos = np.asarray(next(iter(articulations.values())))[:, 13:22]  # after the root pose (7) and velocity (6)
    return np.concatenate([qpos[:, :7], qpos[:, 7:9].sum(axis=1, keepdims=True)], axis=1).astype(np.float32)


class TrajectoryStates:
    """A feature-source stand-in for the oracle: a dataset's states and actions from trajectories.h5 alone."""

    def __init__(self, dataset_dir: Path):
        self.dataset_dir = Path(dataset_dir)
        self.path = self.dataset_dir / "features" / "states"  # OracleFeatures reads the dataset two levels up
        self.meta = {"spec": {"image_size": None}}
        self._ids = [str(r["episode_id"]) for r in recording.read_json(self.dataset_dir / "index.json")]

    @property
    def episode_ids(self) -> list:
        return list(self._ids)

    def load_episode(self, episode_id) -> dict:
        data = recording.read_trajectory(self.dataset_dir, int(episode_id))
        state = panda_state_from_env_states(data["env_states"])[:-1]  # observation t: the state before action t
        return {"state": state, "action": np.asarray(data["actions"], np.float32)}


def labelled_from(dataset_dir: Path) -> dict[str, int]:
    """{episode id: first expert step} of a dataset (0 for demos, which are the expert's throughout)."""
    records = recording.read_json(Path(dataset_dir) / "trajectories.json")["episodes"]
    return {str(r["episode_id"]): int(r.get("info", {}).get(LABELLED_FROM, 0)) for r in records}


class DaggerSource:
    """Several feature sources (the demos', then each DAgger round's) as one, with `labelled_from` per episode.

    Episode ids become "<source index>:<id>", so the same id in two datasets stays two episodes; the training
    windows of a DAgger episode start at its `labelled_from` step (lego_min.policy.data.WindowDataset).
    """

    def __init__(self, sources: list, labelled: list[dict[str, int]] | None = None):
        if not sources:
            raise ValueError("DaggerSource needs at least one source")
        self.sources = list(sources)
        self.labelled = list(labelled) if labelled is not None else [{} for _ in sources]
        self.meta = dict(getattr(sources[0], "meta", {}) or {}, dagger_sources=len(sources))
        self.path = getattr(sources[0], "path", None)

    @property
    def episode_ids(self) -> list:
        return [f"{i}:{e}" for i, source in enumerate(self.sources) for e in source.episode_ids]

    def load_episode(self, episode_id) -> dict:
        index, _, inner = str(episode_id).partition(":")
        episode = dict(self.sources[int(index)].load_episode(inner))
        episode["labelled_from"] = self.labelled[int(index)].get(str(inner), 0)
        return episode
