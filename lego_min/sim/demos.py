"""Automatic grasp demonstrations: plan and execute one pick, and collect many with workers and resume.

One demo: reset the env on a toy, sample antipodal grasps on its collision mesh (`grasps.py`), plan with
mplib (`planner.py`) to a pre-grasp pose above, descend along the approach axis, close, lift; every
motion is sent as absolute pd_joint_pos targets. Only episodes that end in the env's success (the object
held above the success height for 5 steps) are kept, and demos of the same toy prefer grasps far from those used before (diverse grasps).

Collection (`collect_demos`): toys are split across `--shard i/n` and then across spawned worker
processes, each with its own env. Each finished episode is written crash-safely to its own file
(`recording.write_episode`), so a killed run loses at most the episode in flight and a restart skips the
episodes already on disk. At the end the files are merged into ManiSkill's trajectories.h5/.json.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lego_min.sim.grasps import GraspConfig, Grasp, diverse_order, offset_pose, outside_jaw, sample_grasps
from lego_min.sim.planner import ArmPlanner, PlannerConfig
from lego_min.sim import recording
from lego_min.sim.cameras import POLICY_CAMERAS

GRASP_CHOICES = ("diverse", "best")
FAILURE_REASONS = ("no_grasp", "ik_fail", "plan_fail", "approach_fail", "lift_plan_fail", "missed", "slipped")


@dataclass
class DemoConfig:
    """How one demonstration is planned and executed."""

    pregrasp_distance: float = 0.08  # metres above (behind) the grasp along the approach axis
    lift_margin: float = 0.06  # lift the object this far beyond the success height
    close_steps: int = 8  # control steps (20 Hz) with the gripper closing, arm still
    settle_steps: int = 3  # control steps holding a waypoint so the PD arm catches up before the next phase
    hold_steps: int = 6  # steps holding at the top: the env's success needs SUCCESS_HOLD_STEPS (5) held in a row
    max_candidates: int = 6  # grasp candidates tried (planned) per reset
    max_reach_steps: int = 60  # longest accepted path to the pre-grasp (3 s); RRT detours are rejected
    max_episode_steps: int = 180  # the env's time limit is 200 steps
    max_executions: int = 2  # candidates executed in physics per reset (each one costs a fresh reset)
    # "diverse": each demo of a toy draws among the best candidates, preferring grasp points earlier demos
    # did not use (the paper's diverse grasps); "best": always the best-scoring feasible candidate, so one
    # object state has one grasp to imitate (a deterministic function a small policy can learn)
    grasp_choice: str = "diverse"
    # DART (Laskey et al. 2017): during the reach, execute the plan plus a smooth random joint offset of this
    # size (rad, std) that fades to zero before the pre-grasp, while the recorded actions stay the plan's. The
    # demos then show states off the plan labelled with the way back to it. 0: execute the plan exactly.
    reach_noise: float = 0.0
    table_obstacle: bool = True  # add the table top to the planner's obstacles
    grasp: GraspConfig = field(default_factory=GraspConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)


@dataclass
class DemoResult:
    """What happened in one attempt (one reset + one executed grasp)."""

    success: bool
    reason: str  # "ok" or one of FAILURE_REASONS
    actions: np.ndarray | None = None
    env_states: dict | None = None
    success_flags: np.ndarray | None = None
    grasped_flags: np.ndarray | None = None  # per step: agent.is_grasping(object)
    grasp: Grasp | None = None
    failures: dict = field(default_factory=dict)  # reason -> count for the candidates rejected before it
    plan_seconds: float = 0.0
    sim_seconds: float = 0.0


def gripper_targets(env) -> tuple[float, float]:
    """(open, closed) gripper action values of the env's pd_joint_pos controller."""
    space = env.action_space
    return float(space.high[-1]), float(space.low[-1])


def object_pose_matrix(env) -> np.ndarray:
    """4x4 world pose of the target object."""
    return env.unwrapped.obj.pose.sp.to_transformation_matrix()


def object_world_mesh(env):
    """The target's collision mesh and centre of mass in the world frame."""
    from lego_min.sim.objects import object_geometry

    base = env.unwrapped
    geometry = object_geometry(base.obj_spec)
    pose = object_pose_matrix(env)
    mesh = geometry.mesh.copy()
    mesh.apply_transform(pose)
    com = pose[:3, :3] @ geometry.center_mass + pose[:3, 3]
    return mesh, com


def table_points(center=(0.0, 0.0), half_size=0.3, spacing=0.02, z=-0.005) -> np.ndarray:
    """A grid of obstacle points just under the table top around the workspace (not under the robot base)."""
    xs = np.arange(center[0] - half_size, center[0] + half_size + 1e-9, spacing)
    ys = np.arange(center[1] - half_size, center[1] + half_size + 1e-9, spacing)
    grid = np.stack(np.meshgrid(xs, ys, [z], indexing="ij"), -1).reshape(-1, 3)
    return grid[grid[:, 0] > -0.4]


def _current_qpos(env) -> np.ndarray:
    return env.unwrapped.agent.robot.get_qpos()[0].cpu().numpy().astype(float)


class _Recorder:
    """Steps the env with absolute targets and keeps actions and env states for the trajectory file."""

    def __init__(self, env):
        self.env = env
        self.actions: list[np.ndarray] = []
        self.states = [env.unwrapped.get_state_dict()]
        self.success: list[bool] = []
        self.grasped: list[bool] = []

    def step(self, arm: np.ndarray, gripper: float, offset: np.ndarray | None = None) -> dict:
        """Record `arm` as the action; execute `arm + offset` (a DART perturbation) when an offset is given."""
        action = np.append(np.asarray(arm, np.float32), np.float32(gripper)).astype(np.float32)
        executed = action if offset is None else action + np.append(offset, 0.0).astype(np.float32)
        _, _, _, _, info = self.env.step(executed)
        self.actions.append(action)
        self.states.append(self.env.unwrapped.get_state_dict())
        self.success.append(bool(np.asarray(info["success"]).reshape(-1)[0]))
        self.grasped.append(bool(np.asarray(info["grasped"]).reshape(-1)[0]))
        return info

    def follow(self, positions: np.ndarray, gripper: float, settle: int = 0, offsets: np.ndarray | None = None) -> dict | None:
        info = None
        for t, q in enumerate(positions):
            info = self.step(q, gripper, None if offsets is None else offsets[t])
        for _ in range(settle):
            info = self.step(positions[-1], gripper)
        return info


def reach_offsets(n_steps: int, std: float, rng: np.random.Generator, correlation: float = 0.9) -> np.ndarray:
    """(n_steps, 7) smooth joint offsets (an AR(1) walk of stationary std `std`) fading to 0 over the last third."""
    offsets = np.zeros((n_steps, 7))
    value = rng.normal(0.0, std, 7)
    for t in range(n_steps):
        value = correlation * value + math.sqrt(1 - correlation**2) * rng.normal(0.0, std, 7)
        offsets[t] = value
    fade = np.clip((n_steps - 1 - np.arange(n_steps)) / max(1.0, n_steps / 3), 0.0, 1.0)
    return offsets * fade[:, None]


def plan_and_execute(env, planner: ArmPlanner, candidates: list[Grasp], config: DemoConfig,
                     rng: np.random.Generator | None = None) -> DemoResult:
    """Plan the first feasible candidate(s), execute in physics, return the first that lifts the object.

    The env must be freshly reset; a failed execution leaves it dirty, so at most one execution is done
    here (the caller resets and calls again with the remaining candidates).
    """
    base = env.unwrapped
    open_value, closed_value = gripper_targets(env)
    failures: dict[str, int] = {}
    t0 = time.perf_counter()
    start = _current_qpos(env)
    if config.table_obstacle:
        mesh, _ = object_world_mesh(env)
        cloud = np.concatenate([mesh.sample(400), table_points(base.scene_config.workspace_center)])
    else:
        cloud = object_world_mesh(env)[0].sample(400)
    planner.set_obstacles(cloud)
    chosen = None
    for grasp in candidates[: config.max_candidates]:
        grasp_pose = grasp.matrix()
        pre = planner.plan_to(offset_pose(grasp_pose, config.pregrasp_distance), start)
        if pre.ok and len(pre.positions) > config.max_reach_steps:
            pre.status = "plan_fail"  # a long detour: a poor demonstration to imitate
        if not pre.ok:
            failures[pre.status] = failures.get(pre.status, 0) + 1
            continue
        at_pre = np.concatenate([pre.positions[-1], start[7:]])
        # the descent may touch only what lies between the open fingers (the part being grasped)
        planner.set_obstacles(outside_jaw(cloud, grasp_pose))
        approach = planner.plan_to(grasp_pose, at_pre, avoid_obstacles=True, allow_rrt=False)
        planner.set_obstacles(cloud)
        if not approach.ok:
            failures["approach_fail"] = failures.get("approach_fail", 0) + 1
            continue
        chosen = (grasp, pre, approach)
        break
    plan_seconds = time.perf_counter() - t0
    if chosen is None:
        reason = max(failures, key=failures.get) if failures else "no_grasp"
        return DemoResult(False, reason, failures=failures, plan_seconds=plan_seconds)

    grasp, pre, approach = chosen
    t1 = time.perf_counter()
    rec = _Recorder(env)
    offsets = None
    if config.reach_noise > 0:
        offsets = reach_offsets(len(pre.positions), config.reach_noise, rng if rng is not None else np.random.default_rng())
    rec.follow(pre.positions, open_value, config.settle_steps, offsets)
    rec.follow(approach.positions, open_value, config.settle_steps)
    hold = approach.positions[-1]
    for _ in range(config.close_steps):
        rec.step(hold, closed_value)
    sim_seconds = time.perf_counter() - t1

    t2 = time.perf_counter()
    lift_height = base.scene_config.success_height + config.lift_margin - float(base.evaluate()["object_height"][0])
    lift_pose = grasp.matrix()
    lift_pose[2, 3] += max(lift_height, 0.05)
    lift = planner.plan_to(lift_pose, _current_qpos(env), avoid_obstacles=False, allow_rrt=False)
    plan_seconds += time.perf_counter() - t2
    if not lift.ok:
        failures["lift_plan_fail"] = failures.get("lift_plan_fail", 0) + 1
        return DemoResult(False, "lift_plan_fail", grasp=grasp, failures=failures, plan_seconds=plan_seconds, sim_seconds=sim_seconds)
    if len(rec.actions) + len(lift.positions) + config.hold_steps > config.max_episode_steps:
        failures["lift_plan_fail"] = failures.get("lift_plan_fail", 0) + 1
        return DemoResult(False, "lift_plan_fail", grasp=grasp, failures=failures, plan_seconds=plan_seconds, sim_seconds=sim_seconds)
    t3 = time.perf_counter()
    info = rec.follow(lift.positions, closed_value, config.hold_steps)
    sim_seconds += time.perf_counter() - t3
    if bool(np.asarray(info["success"]).reshape(-1)[0]):  # the env's rule: lifted and held for 5 steps
        return DemoResult(True, "ok", np.stack(rec.actions), recording.stack_states(rec.states), np.array(rec.success),
                          np.array(rec.grasped), grasp, failures, plan_seconds, sim_seconds)
    lifted = float(np.asarray(info["lifted_height"]).reshape(-1)[0])
    reason = "slipped" if lifted > 0.02 else "missed"
    failures[reason] = failures.get(reason, 0) + 1
    return DemoResult(False, reason, grasp=grasp, failures=failures, plan_seconds=plan_seconds, sim_seconds=sim_seconds)


@dataclass
class ToyStats:
    """Planning statistics of one toy."""

    toy_id: str
    n_primitives: int
    attempts: int = 0  # resets (each with one executed grasp at most)
    successes: int = 0
    failures: dict = field(default_factory=dict)
    plan_seconds: float = 0.0
    sim_seconds: float = 0.0

    def add(self, result: DemoResult) -> None:
        self.attempts += 1
        self.successes += int(result.success)
        for reason, count in result.failures.items():
            self.failures[reason] = self.failures.get(reason, 0) + count
        self.plan_seconds += result.plan_seconds
        self.sim_seconds += result.sim_seconds


def demo_seed(base_seed: int, toy_index: int, demo_index: int, attempt: int) -> int:
    """A distinct, reproducible reset seed per (toy, demo, attempt)."""
    return int(np.random.SeedSequence([base_seed, toy_index, demo_index, attempt]).generate_state(1)[0] % (2**31))


def collect_toy_demos(env, planner: ArmPlanner, toy, toy_index: int, demos_per_toy: int, first_episode_id: int,
                      config: DemoConfig, skip: set[int], base_seed: int = 0, max_attempts_per_demo: int = 6,
                      on_episode=None, give_up_after: int = 8, first_demo_index: int = 0) -> ToyStats:
    """Collect `demos_per_toy` successful demos of one toy; `on_episode(Episode)` stores each one.

    Demo d (d = first_demo_index, first_demo_index + 1, ...) becomes episode first_episode_id + d - first_demo_index
    and draws its resets from demo_seed(base_seed, toy_index, d, attempt), so extra demos of a toy
    (first_demo_index = demos_per_toy of the main pass) never repeat a reset of the main pass.
    """
    from lego_min.sim.objects import ObjectSpec

    spec = ObjectSpec.toy(toy)
    stats = ToyStats(toy.toy_id, toy.n_primitives)
    used_local: list[np.ndarray] = []  # grasp centres of earlier demos, object frame
    ungraspable_poses: set[int] = set()  # resting poses in which no grasp candidate was found
    first_reset = True
    for demo_index in range(first_demo_index, first_demo_index + demos_per_toy):
        episode_id = first_episode_id + demo_index - first_demo_index
        if episode_id in skip:
            continue
        if stats.successes == 0 and stats.attempts >= give_up_after:
            break  # nothing worked on this toy so far: stop spending time on it (stats.json lists it)
        for attempt in range(max_attempts_per_demo):
            seed = demo_seed(base_seed, toy_index, demo_index, attempt)
            options = {"object": spec} if first_reset else {}
            env.reset(seed=seed, options=options)
            first_reset = False
            placement = resolved_placement(env)
            n_poses = len(env.unwrapped.rest_poses)
            if placement["pose_index"] in ungraspable_poses and len(ungraspable_poses) < n_poses:
                # this resting pose offered no grasp before (e.g. a wide plate lying flat): use the most likely other one
                placement["pose_index"] = min(set(range(n_poses)) - ungraspable_poses)
                env.reset(seed=seed, options={"placement": placement})
                placement = resolved_placement(env)
            rng = np.random.default_rng(seed)
            t0 = time.perf_counter()
            mesh, com = object_world_mesh(env)
            grasps = sample_grasps(mesh, com, table_z=0.0, config=config.grasp, rng=rng)
            world_from_object = object_pose_matrix(env)
            ordered = diverse_order(grasps, used_local, world_from_object, rng) if config.grasp_choice == "diverse" else grasps
            grasp_seconds = time.perf_counter() - t0
            result = plan_and_execute(env, planner, ordered, config, rng) if ordered else DemoResult(False, "no_grasp", failures={"no_grasp": 1})
            result.plan_seconds += grasp_seconds
            if not grasps:
                ungraspable_poses.add(placement["pose_index"])
            stats.add(result)
            if not result.success:
                continue
            local = np.linalg.inv(world_from_object) @ np.append(result.grasp.center, 1.0)
            used_local.append(local[:3])
            base = env.unwrapped
            episode = recording.Episode(
                episode_id=episode_id,
                toy_id=toy.toy_id,
                n_primitives=toy.n_primitives,
                demo_index=demo_index,
                reset_kwargs={"seed": seed, "options": {"placement": placement}},
                env_kwargs=env_kwargs_for(spec, base.scene_config),
                actions=result.actions,
                env_states=result.env_states,
                success=result.success_flags,
                info=dict(
                    attempt=attempt,
                    grasp=dict(center_object=local[:3].tolist(), width=result.grasp.width, score=result.grasp.score,
                               approach=result.grasp.approach.tolist(), closing=result.grasp.closing.tolist()),
                    plan_seconds=result.plan_seconds, sim_seconds=result.sim_seconds,
                ),
            )
            if on_episode is not None:
                on_episode(episode)
            break
    return stats


def resolved_placement(env) -> dict:
    """The episode's placement with the resting pose it drew made explicit (pose_index).

    The env samples the resting pose from the episode rng only when no placement is given, so a replay
    that passes the placement must also pass the pose index to rebuild the same scene.
    """
    base = env.unwrapped
    placement = base.placement.to_dict()
    if placement.get("pose_index") is None:
        c, s = math.cos(placement["yaw"]), math.sin(placement["yaw"])
        yaw = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        actual = object_pose_matrix(env)[:3, :3]
        errors = [np.linalg.norm(yaw @ pose[:3, :3] - actual) for pose in base.rest_poses]
        placement["pose_index"] = int(np.argmin(errors))
    return placement


def env_kwargs_for(spec, scene_config) -> dict:
    """JSON-able kwargs that rebuild the scene: the object spec and the scene config."""
    scene = asdict(scene_config)
    scene["cameras"] = list(scene["cameras"])
    return dict(obj=spec.to_dict(), scene_config=scene, control_mode="pd_joint_pos")


# --------------------------------------------------------------------------------------------------
# Collection over many toys
# --------------------------------------------------------------------------------------------------


@dataclass
class CollectConfig:
    """A collection run (also the `lego-min collect` options)."""

    out: Path
    toys: str = "paper"  # "paper" (the 250), an integer N (first N of the paper set), or a toys .json
    demos_per_toy: int = 4
    workers: int = 1
    shard: str = "0/1"  # "i/n": this job collects toys i, i+n, i+2n, ...
    render: bool = False  # render observations_<size>.h5 after planning
    image_size: int = 128
    cameras: tuple[str, ...] = POLICY_CAMERAS
    seed: int = 0
    max_attempts_per_demo: int = 6
    min_demos: int = 0  # if the toys give fewer demos (some cannot be grasped), collect extra demos of the others
    grasp_choice: str = "diverse"  # "diverse" (the paper's varied grasps) or "best" (one grasp per object state)
    reach_noise: float = 0.0  # DART: std (rad) of the smooth joint offset executed during the reach; labels stay the plan's
    progress: bool = True


def parse_shard(shard: str) -> tuple[int, int]:
    try:
        index, count = (int(x) for x in str(shard).split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like i/n (e.g. 0/4), got {shard!r}") from None
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"--shard {shard!r}: need n >= 1 and 0 <= i < n")
    return index, count


def resolve_toys(toys: str) -> list:
    """'paper' -> the paper's 250 toys; 'val' -> the 48 validation toys; 'N' -> the first N of the paper set;
    a path -> lego_min.toys.load_toys."""
    from lego_min.toys import load_toys, paper_toy_set, validation_toy_set

    text = str(toys)
    if text == "paper":
        return paper_toy_set()
    if text == "val":
        return validation_toy_set()
    if text.isdigit():
        everything = paper_toy_set()
        if not 1 <= int(text) <= len(everything):
            raise ValueError(f"--toys {text}: choose 1..{len(everything)} toys of the paper set, or pass a toys .json")
        return everything[: int(text)]
    path = Path(text).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"--toys {text!r}: not 'paper', 'val', a number, or an existing toys .json (see `lego-min toys`)")
    return load_toys(path)


def _make_planning_env():
    from lego_min.sim.env import SceneConfig, make_env

    # planning needs no pixels: no cameras, no rendering
    return make_env(None, SceneConfig(cameras=()), obs_mode="none", render_mode=None)


def _worker(args) -> list[dict]:
    """One worker process: its own env and planner, and a list of jobs
    (toy_index, toy_dict, first_episode_id, first_demo_index, n_demos, stats_name)."""
    out, jobs, config_dict, skip, seed, max_attempts, queue = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from lego_min.toys import Toy

    config = DemoConfig(**config_dict) if config_dict else DemoConfig()
    env = _make_planning_env()
    env.reset(seed=0)
    planner = ArmPlanner(env, config.planner)
    all_stats = []
    for toy_index, toy_dict, first_episode_id, first_demo_index, n_demos, stats_name in jobs:
        toy = Toy.from_dict(toy_dict)

        written = []

        def store(episode, _queue=queue, _written=written):
            recording.write_episode(out, episode)
            _written.append(episode.episode_id)
            if _queue is not None:
                _queue.put(("episode", episode.toy_id))

        cpu0 = time.process_time()
        stats = collect_toy_demos(env, planner, toy, toy_index, n_demos, first_episode_id, config, set(skip), seed,
                                  max_attempts, on_episode=store, first_demo_index=first_demo_index)
        stats_dict = asdict(stats)
        stats_dict["cpu_seconds"] = time.process_time() - cpu0  # this toy's cost without start-up or contention
        stats_path = Path(out) / "stats" / f"{stats_name}.json"
        # the episodes this toy has on disk: one deleted later (a corrupt file) makes the toy unfinished again
        earlier = recording.read_json(stats_path).get("episodes", []) if stats_path.exists() else []
        stats_dict["episodes"] = sorted(set(earlier) | set(written))
        stats_path.parent.mkdir(parents=True, exist_ok=True)
        recording.atomic_write_text(stats_path, json.dumps(stats_dict))
        all_stats.append(stats_dict)
        if queue is not None:
            queue.put(("toy", toy.toy_id))
    env.close()
    return all_stats


def collect_demos(config: CollectConfig, demo_config: DemoConfig | None = None) -> Path:
    """Collect (or resume) a demo dataset; returns the dataset folder. See the module docstring."""
    out = Path(config.out).expanduser()
    (out / "stats").mkdir(parents=True, exist_ok=True)
    shard_index, shard_count = parse_shard(config.shard)
    if config.demos_per_toy < 1 or config.workers < 1:
        raise ValueError("--demos-per-toy and --workers must be >= 1")
    if config.min_demos and shard_count > 1:
        raise ValueError("--min-demos counts the demos of the whole collection: use it with a single shard (--shard 0/1)")
    if config.grasp_choice not in GRASP_CHOICES:
        raise ValueError(f"--grasp-choice {config.grasp_choice!r}: choose one of {GRASP_CHOICES}")
    if config.reach_noise < 0:
        raise ValueError(f"--reach-noise must be >= 0 (rad), got {config.reach_noise}")
    if demo_config is None and (config.grasp_choice, config.reach_noise) != (DemoConfig.grasp_choice, DemoConfig.reach_noise):
        demo_config = DemoConfig(grasp_choice=config.grasp_choice, reach_noise=config.reach_noise)
    toys = resolve_toys(config.toys)
    from lego_min.locks import FolderLock

    # a second collection of the same shard into this folder is refused, naming this one (other shards may run)
    with FolderLock(out, f"lego-min collect {shard_index}of{shard_count}" if shard_count > 1 else "lego-min collect"):
        return _collect_locked(out, config, demo_config, toys, shard_index, shard_count)


def _collect_locked(out: Path, config: CollectConfig, demo_config, toys: list, shard_index: int, shard_count: int) -> Path:
    _check_run_matches(out, config, toys)
    mine = [(i, t.to_dict()) for i, t in enumerate(toys) if i % shard_count == shard_index]
    done = recording.completed_episode_ids(out)
    finished = _finished_jobs(out / "stats", done)
    todo = [(i, t, i * config.demos_per_toy, 0, config.demos_per_toy, t["toy_id"]) for i, t in mine
            if t["toy_id"] not in finished and any(i * config.demos_per_toy + d not in done for d in range(config.demos_per_toy))]
    wanted = len(mine) * config.demos_per_toy
    already = sum(1 for i, _ in mine for d in range(config.demos_per_toy) if i * config.demos_per_toy + d in done)
    demo_dict = asdict(demo_config) if demo_config is not None else None
    if demo_dict is not None:  # nested dataclasses travel as dicts; rebuild them in the worker
        demo_dict["grasp"] = GraspConfig(**demo_dict["grasp"])
        demo_dict["planner"] = PlannerConfig(**demo_dict["planner"])
    t0 = time.perf_counter()
    if todo:
        _run_workers(out, todo, config, demo_dict, done, wanted, already)
    if config.min_demos:
        _top_up(out, toys, config, demo_dict)
    seconds = time.perf_counter() - t0
    summarize(out, toys, mine, config, seconds)
    if config.render:
        from lego_min.sim.replay import render_observations

        render_observations(out, image_size=config.image_size, cameras=config.cameras, workers=config.workers,
                            progress=config.progress)
    return out


def _finished_jobs(stats_dir: Path, done: set[int]) -> set[str]:
    """A toy (or extra demo) is finished when its stats file exists (written after its last attempt), even if it
    fell short, unless an episode it wrote is gone (deleted as corrupt): then it collects that episode again."""
    finished = set()
    for path in sorted(stats_dir.glob("*.json")):
        wrote = recording.read_json(path).get("episodes")  # None: a file of an older version, which did not say
        gone = [e for e in wrote or [] if e not in done]
        if gone:
            print(f"collect: {path.stem}'s episode(s) {gone} are no longer on disk: collecting them again")
        else:
            finished.add(path.stem)
    return finished


def _check_run_matches(out: Path, config: CollectConfig, toys: list) -> None:
    """A resumed run must use the same toys and demos per toy, or episode ids would mean other things."""
    run_file = out / "run.json"
    current = dict(toys=[t.toy_id for t in toys], demos_per_toy=config.demos_per_toy, seed=config.seed)
    if config.grasp_choice != DemoConfig.grasp_choice:  # recorded only when not the default (older runs match)
        current["grasp_choice"] = config.grasp_choice
    if config.reach_noise:
        current["reach_noise"] = config.reach_noise
    if run_file.exists():
        previous = recording.read_json(run_file)
        if previous != current:
            raise ValueError(
                f"{out} holds a collection with other settings ({run_file}: demos_per_toy="
                f"{previous.get('demos_per_toy')}, {len(previous.get('toys', []))} toys, seed {previous.get('seed')}). "
                "Use another --out folder, or the same --toys/--demos-per-toy/--seed to resume."
            )
    else:
        recording.atomic_write_text(run_file, json.dumps(current))


def extra_demo_jobs(toys: list, demos_per_toy: int, done: set[int], rounds: int = 2) -> list[tuple]:
    """The extra demos that can make up a shortfall, in the order they are tried: one more demo of each toy whose
    demos all succeeded, in toy order, then a second round. Extra j is episode len(toys) * demos_per_toy + j, so
    its id, toy and seeds are fixed once the main pass is done, and a resumed top-up continues where it stopped."""
    graspable = [(i, t) for i, t in enumerate(toys) if all(i * demos_per_toy + d in done for d in range(demos_per_toy))]
    base = len(toys) * demos_per_toy
    jobs = []
    for j in range(rounds * len(graspable)):
        i, toy = graspable[j % len(graspable)]
        jobs.append((i, toy.to_dict(), base + j, demos_per_toy + j // len(graspable), 1, f"extra/ep_{base + j:06d}"))
    return jobs


def _top_up(out: Path, toys: list, config: CollectConfig, demo_dict) -> None:
    """Collect extra demos until the collection holds config.min_demos (or every extra has been tried)."""
    while True:
        done = recording.completed_episode_ids(out)
        missing = config.min_demos - len(done)
        if missing <= 0:
            return
        tried = _finished_jobs(out / "stats" / "extra", done)
        jobs = [job for job in extra_demo_jobs(toys, config.demos_per_toy, done) if Path(job[5]).name not in tried]
        if not jobs:
            print(f"collect: {len(done)} demos, short of --min-demos {config.min_demos}: every extra demo was tried")
            return
        if config.progress:
            print(f"collect: {len(done)} demos; collecting extra demos of graspable toys towards {config.min_demos}")
        _run_workers(out, jobs[:missing], config, demo_dict, done, len(done) + missing, len(done))


def _split(jobs: list, n: int) -> list[list]:
    return [jobs[i::n] for i in range(n) if jobs[i::n]]


def _run_workers(out, todo, config, demo_dict, done, wanted, already) -> None:
    from tqdm.auto import tqdm

    bar = tqdm(total=wanted, initial=already, desc="demos", unit="demo", disable=not config.progress)
    if config.workers == 1:
        class _BarQueue:
            def put(self, item):
                if item[0] == "episode":
                    bar.update(1)
        _worker((str(out), todo, demo_dict, sorted(done), config.seed, config.max_attempts_per_demo, _BarQueue()))
        bar.close()
        return
    from lego_min.locks import die_with_parent

    context = mp.get_context("spawn")  # a fresh interpreter per worker: SAPIEN/PhysX state is not fork-safe
    with context.Manager() as manager:
        queue = manager.Queue()
        chunks = _split(todo, config.workers)
        # workers die with this process: killed, it must not leave them writing into the folder
        with context.Pool(len(chunks), initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
            pending = pool.map_async(_worker, [(str(out), c, demo_dict, sorted(done), config.seed,
                                                config.max_attempts_per_demo, queue) for c in chunks])
            while not pending.ready() or not queue.empty():
                try:
                    kind, _ = queue.get(timeout=0.5)
                except Exception:
                    continue
                if kind == "episode":
                    bar.update(1)
            pending.get()  # re-raise a worker's exception here
    bar.close()


def summarize(out: Path, toys: list, mine: list, config: CollectConfig, seconds: float) -> dict:
    """Merge episodes into the ManiSkill files, write stats.json and print per-toy and per-size stats."""
    from lego_min.sim.env import ENV_ID, MAX_EPISODE_STEPS

    index = recording.finalize(out, env_info=dict(env_id=ENV_ID, max_episode_steps=MAX_EPISODE_STEPS,
                                                  env_kwargs=dict(control_mode="pd_joint_pos", obs_mode="none")))
    per_toy = {}
    for toy in toys:
        path = out / "stats" / f"{toy.toy_id}.json"
        if path.exists():
            per_toy[toy.toy_id] = recording.read_json(path)
    by_size: dict[int, dict] = {}
    totals = dict(attempts=0, successes=0, failures={})
    for s in per_toy.values():
        row = by_size.setdefault(s["n_primitives"], dict(toys=0, attempts=0, successes=0))
        row["toys"] += 1
        row["attempts"] += s["attempts"]
        row["successes"] += s["successes"]
        totals["attempts"] += s["attempts"]
        totals["successes"] += s["successes"]
        for reason, count in s["failures"].items():
            totals["failures"][reason] = totals["failures"].get(reason, 0) + count
    for row in by_size.values():
        row["success_rate"] = row["successes"] / max(row["attempts"], 1)
    stats = dict(
        episodes=len(index), wanted=max(len(toys) * config.demos_per_toy, config.min_demos), this_run_seconds=seconds,
        extra_episodes=sum(1 for r in index if r["episode_id"] >= len(toys) * config.demos_per_toy),
        totals=totals, by_n_primitives={str(k): by_size[k] for k in sorted(by_size)}, per_toy=per_toy,
        missing=[t.toy_id for t in toys if sum(1 for r in index if r["toy_id"] == t.toy_id) < config.demos_per_toy],
    )
    recording.atomic_write_text(out / "stats.json", json.dumps(stats, indent=1))
    if config.progress:
        print(format_stats(stats))
    return stats


def format_stats(stats: dict) -> str:
    lines = [f"{stats['episodes']} / {stats['wanted']} demos on disk"]
    tot = stats["totals"]
    lines.append(f"attempts {tot['attempts']}, successes {tot['successes']}, candidate failures {tot['failures']}")
    lines.append("n_primitives  toys  attempts  successes  success/attempt")
    for k, row in stats["by_n_primitives"].items():
        lines.append(f"{k:>12}  {row['toys']:>4}  {row['attempts']:>8}  {row['successes']:>9}  {row['success_rate']:>15.2f}")
    if stats["missing"]:
        lines.append(f"toys short of demos (gave up after max attempts): {stats['missing'][:10]}{' ...' if len(stats['missing']) > 10 else ''}")
    return "\n".join(lines)
