"""Automatic grasp demonstrations: plan and execute one pick, and collect one toy's demos.

One demo: reset the env on a toy, sample antipodal grasps on its collision mesh (`grasps.py`), plan with
mplib (`planner.py`) to a pre-grasp pose above, descend along the approach axis, close, lift; every
motion is sent as absolute pd_joint_pos targets. Only episodes that end in the env's success (the object
held above the success height for 5 steps) are kept, and demos of the same toy prefer grasps far from those used before (diverse grasps).

Collecting many toys (workers, shards, resume, top-up, statistics) is `lego_min.sim.collect`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from lego_min.errors import UserError
from lego_min.sim.grasps import (GraspConfig, Grasp, canonical_order, diverse_order, offset_pose, outside_jaw, sample_grasps,
                                 tolerant_order)
from lego_min.sim.planner import ArmPlanner, PlannerConfig
from lego_min.sim import recording

GRASP_CHOICES = ("diverse", "best", "canonical", "tolerant", "rule")
MIN_PREGRASP_DISTANCE = 0.01  # m: the shortest descent a plan from near the object still makes (plan_and_execute)
FAILURE_REASONS = ("no_grasp", "ik_fail", "plan_fail", "approach_fail", "lift_plan_fail", "missed", "slipped")


@dataclass
class DemoConfig:
    """How one demonstration is planned and executed."""

    pregrasp_distance: float = 0.08  # metres above (behind) the grasp along the approach axis
    lift_margin: float = 0.06  # lift the object this far beyond the success height
    close_steps: int = 8  # control steps (20 Hz) with the gripper closing, arm still
    settle_steps: int = 3  # control steps holding a waypoint so the PD arm catches up before the next phase
    # The descent from the pre-grasp to the grasp takes at least this many control steps: the planner's path,
    # resampled, so only its speed changes (0: the planner's own timing, ~9 steps for 8 cm, up to 1.5 cm a step).
    # A cloned policy closes its gripper a few steps off the demo's moment (issue 20: 3 steps early on memorised
    # demos); a slower descent turns those steps into millimetres instead of centimetres above the grasp.
    descent_steps: int = 0
    grasp_settle_steps: int | None = None  # steps at the grasp pose, gripper open, before closing (None: settle_steps)
    hold_steps: int = 6  # steps holding at the top: the env's success needs SUCCESS_HOLD_STEPS (5) held in a row
    max_candidates: int = 6  # grasp candidates tried (planned) per reset
    max_reach_steps: int = 60  # longest accepted path to the pre-grasp (3 s); RRT detours are rejected
    max_episode_steps: int = 180  # the env's time limit is 200 steps
    max_executions: int = 2  # candidates executed in physics per reset (each one costs a fresh reset)
    # "diverse": each demo of a toy draws among the best candidates, preferring grasp points earlier demos
    # did not use (the paper's diverse grasps); "best": always the best-scoring feasible candidate, so one
    # object state has one grasp to imitate (a deterministic function a small policy can learn); "canonical":
    # the best candidate after a bonus for closing along the footprint's short axis (round objects: the rest
    # pose's closing axis), so that the wrist angle, too, follows from how the object looks (canonical_order);
    # "tolerant": of the 48 best, the grasp the hand may land furthest beside and still hold (tolerant_order);
    # "rule": no sampling at all, the top-down grasp nearest the footprint's centre by one deterministic cost,
    # ties toward the robot (lego_min.sim.grasp_rule): a label that is a function of what the cameras see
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
    steps: int = 0  # control steps executed in physics (0: nothing was executed)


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


def make_planning_env(embodiment: str = "panda"):
    """A LegoPick env for planning and executing demos: no cameras, no rendering (pixels come later, by replay)."""
    from lego_min.sim.env import SceneConfig, make_env

    return make_env(None, SceneConfig(cameras=()), obs_mode="none", render_mode=None, embodiment=embodiment)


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


def ordered_candidates(choice: str, mesh, com, grasp: GraspConfig = GraspConfig(), rng: np.random.Generator | None = None,
                       seed: int = 0, used_local: list[np.ndarray] | None = None,
                       world_from_object: np.ndarray | None = None) -> list[Grasp]:
    """The grasp candidates of one object state (world-frame mesh and centre of mass) in the order a demo tries them.

    `choice` is one of GRASP_CHOICES. "rule" draws nothing (lego_min.sim.grasp_rule); the others rank the
    candidates `sample_grasps` draws with `rng`. "diverse" also needs the earlier demos' grasp centres
    (`used_local`, object frame) and the object's pose; "tolerant" seeds its surface sample with `seed`.
    """
    if choice not in GRASP_CHOICES:
        raise UserError(f"grasp choice {choice!r} is not one of {GRASP_CHOICES}")
    if choice == "rule":
        from lego_min.sim.grasp_rule import rule_grasps

        return rule_grasps(mesh, com, table_z=0.0, config=grasp)
    rng = np.random.default_rng(seed) if rng is None else rng
    grasps = sample_grasps(mesh, com, table_z=0.0, config=grasp, rng=rng)
    if choice == "diverse":
        return diverse_order(grasps, used_local or [], np.eye(4) if world_from_object is None else world_from_object, rng)
    if choice == "canonical":
        return canonical_order(grasps, mesh.vertices, grasp)
    if choice == "tolerant":
        return tolerant_order(grasps, mesh, grasp, seed=seed)
    return grasps


def reach_offsets(n_steps: int, std: float, rng: np.random.Generator, correlation: float = 0.9) -> np.ndarray:
    """(n_steps, 7) smooth joint offsets (an AR(1) walk of stationary std `std`) fading to 0 over the last third."""
    offsets = np.zeros((n_steps, 7))
    value = rng.normal(0.0, std, 7)
    for t in range(n_steps):
        value = correlation * value + math.sqrt(1 - correlation**2) * rng.normal(0.0, std, 7)
        offsets[t] = value
    fade = np.clip((n_steps - 1 - np.arange(n_steps)) / max(1.0, n_steps / 3), 0.0, 1.0)
    return offsets * fade[:, None]


def slowed(positions: np.ndarray, min_steps: int) -> np.ndarray:
    """The same joint path (N, 7) in at least `min_steps` steps: linear interpolation along the waypoints."""
    positions = np.asarray(positions)
    if min_steps <= len(positions) or len(positions) < 2:
        return positions
    where = np.linspace(0.0, len(positions) - 1, min_steps)
    return np.stack([np.interp(where, np.arange(len(positions)), positions[:, j]) for j in range(positions.shape[1])], axis=1)


def pregrasp_distance_from(hand_position, grasp_pose: np.ndarray, longest: float) -> float:
    """How far back along the approach axis (metres) to put the pre-grasp for a hand at hand_position: where the
    hand already is, between MIN_PREGRASP_DISTANCE and `longest` (a demo's pre-grasp distance)."""
    behind = -float(np.dot(np.asarray(hand_position, dtype=float) - grasp_pose[:3, 3], grasp_pose[:3, 2]))
    return float(np.clip(behind, MIN_PREGRASP_DISTANCE, longest))


def plan_and_execute(env, planner: ArmPlanner, candidates: list[Grasp], config: DemoConfig,
                     rng: np.random.Generator | None = None, hand_position: np.ndarray | None = None,
                     obstacle_mesh=None) -> DemoResult:
    """Plan the first feasible candidate(s), execute in physics, return the first that lifts the object.

    The env must be freshly reset; a failed execution leaves it dirty, so at most one execution is done
    here (the caller resets and calls again with the remaining candidates).
    hand_position: the TCP's world position when planning starts near the object (a DAgger takeover): the
    pre-grasp then lies no further back along the approach than the hand already is (at least
    MIN_PREGRASP_DISTANCE), so the plan corrects sideways and descends instead of backing off first.
    obstacle_mesh: the world-frame surface the planner avoids (default: the target's true mesh); the depth-grasp
    baseline passes what the cameras saw, so nothing of the true geometry reaches its plan.
    """
    base = env.unwrapped
    open_value, _ = gripper_targets(env)
    failures: dict[str, int] = {}
    t0 = time.perf_counter()
    start = _current_qpos(env)
    mesh = object_world_mesh(env)[0] if obstacle_mesh is None else obstacle_mesh
    cloud = mesh.sample(400)
    if config.table_obstacle:
        cloud = np.concatenate([cloud, table_points(base.scene_config.workspace_center)])
    planner.set_obstacles(cloud)
    chosen = None
    for grasp in candidates[: config.max_candidates]:
        grasp_pose = grasp.matrix()
        back = config.pregrasp_distance if hand_position is None else pregrasp_distance_from(
            hand_position, grasp_pose, config.pregrasp_distance)
        pre = planner.plan_to(offset_pose(grasp_pose, back), start)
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
    rec.follow(slowed(approach.positions, config.descent_steps), open_value,
               config.settle_steps if config.grasp_settle_steps is None else config.grasp_settle_steps)
    sim_seconds = time.perf_counter() - t1
    return _close_and_lift(env, planner, rec, approach.positions[-1], grasp.matrix(), config, grasp, failures,
                           plan_seconds, sim_seconds)


def close_here(env, planner: ArmPlanner, config: DemoConfig) -> DemoResult:
    """Close the gripper where the hand is, the arm held at its measured joints, then lift as a demo does.

    The label "close here" of a DAgger takeover at the step where the policy closed (lego_min.experiments.dagger):
    the env is in the state to label, the gripper open. DemoResult.grasp is None (no grasp was planned).
    """
    hand = env.unwrapped.hand_pose.to_transformation_matrix()[0].cpu().numpy().astype(float)
    rec = _Recorder(env)
    return _close_and_lift(env, planner, rec, _current_qpos(env)[:7], hand, config, None, {}, 0.0, 0.0)


def _close_and_lift(env, planner: ArmPlanner, rec: "_Recorder", hold: np.ndarray, hand_pose: np.ndarray,
                    config: DemoConfig, grasp: Grasp | None, failures: dict, plan_seconds: float,
                    sim_seconds: float) -> DemoResult:
    """The end of every demo: close with the arm held at `hold`, plan straight up from `hand_pose`, hold at the top."""
    base = env.unwrapped
    _, closed_value = gripper_targets(env)
    t1 = time.perf_counter()
    for _ in range(config.close_steps):
        rec.step(hold, closed_value)
    sim_seconds += time.perf_counter() - t1

    t2 = time.perf_counter()
    lift_height = base.scene_config.success_height + config.lift_margin - float(base.evaluate()["object_height"][0])
    lift_pose = np.array(hand_pose, float)
    lift_pose[2, 3] += max(lift_height, 0.05)
    lift = planner.plan_to(lift_pose, _current_qpos(env), avoid_obstacles=False, allow_rrt=False)
    plan_seconds += time.perf_counter() - t2
    if not lift.ok:
        failures["lift_plan_fail"] = failures.get("lift_plan_fail", 0) + 1
        return DemoResult(False, "lift_plan_fail", grasp=grasp, failures=failures, plan_seconds=plan_seconds, sim_seconds=sim_seconds,
                          steps=len(rec.actions))
    if len(rec.actions) + len(lift.positions) + config.hold_steps > config.max_episode_steps:
        failures["lift_plan_fail"] = failures.get("lift_plan_fail", 0) + 1
        return DemoResult(False, "lift_plan_fail", grasp=grasp, failures=failures, plan_seconds=plan_seconds, sim_seconds=sim_seconds,
                          steps=len(rec.actions))
    t3 = time.perf_counter()
    info = rec.follow(lift.positions, closed_value, config.hold_steps)
    sim_seconds += time.perf_counter() - t3
    if bool(np.asarray(info["success"]).reshape(-1)[0]):  # the env's rule: lifted and held for 5 steps
        return DemoResult(True, "ok", np.stack(rec.actions), recording.stack_states(rec.states), np.array(rec.success),
                          np.array(rec.grasped), grasp, failures, plan_seconds, sim_seconds, len(rec.actions))
    lifted = float(np.asarray(info["lifted_height"]).reshape(-1)[0])
    reason = "slipped" if lifted > 0.02 else "missed"
    failures[reason] = failures.get(reason, 0) + 1
    return DemoResult(False, reason, grasp=grasp, failures=failures, plan_seconds=plan_seconds, sim_seconds=sim_seconds,
                      steps=len(rec.actions))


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
            world_from_object = object_pose_matrix(env)
            ordered = ordered_candidates(config.grasp_choice, mesh, com, config.grasp, rng, seed, used_local,
                                         world_from_object)
            grasp_seconds = time.perf_counter() - t0
            result = plan_and_execute(env, planner, ordered, config, rng) if ordered else DemoResult(False, "no_grasp", failures={"no_grasp": 1})
            result.plan_seconds += grasp_seconds
            if not ordered:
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
