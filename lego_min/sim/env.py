"""LegoPick-v1: a Franka Panda picks one object off a table (ManiSkill task file, after PickSingleYCB).

The object comes from an `ObjectSpec` (toy, ycb16 or ManiSkill YCB). At reset it is put in one of its
stable resting poses at a workspace position with a random yaw, and a few physics steps let it settle.
Success is a held grasp, as the paper means it: the object's centre of mass above 0.3 m (table top z = 0)
*while the gripper holds it* (`agent.is_grasping`), for SUCCESS_HOLD_STEPS consecutive control steps. One
frame above the line, or an object knocked or flung upward, is not a success.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from lego_min.errors import UserError
from lego_min.rendering import configure_vulkan

configure_vulkan()

import sapien  # noqa: E402
import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.sensors.camera import CameraConfig  # noqa: E402
from mani_skill.utils import sapien_utils  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402
from mani_skill.utils.scene_builder.table import TableSceneBuilder  # noqa: E402
from mani_skill.utils.structs.pose import Pose  # noqa: E402

from lego_min.sim import lowpoly  # noqa: E402  (registers the "panda_lowpoly" agent)
from lego_min.sim.cameras import ALL_CAMERAS, camera_configs  # noqa: E402
from lego_min.sim.embodiment import PANDA, Embodiment, embodiment as embodiment_named, env_action  # noqa: E402
from lego_min.sim.objects import TOY_MASS_MODES, ObjectSpec, build_actor, object_geometry, stable_poses  # noqa: E402
from lego_min.sim.tendons import tendons_built_as  # noqa: E402
from lego_min.sim.success import SUCCESS_HOLD_STEPS, SUCCESS_RULE, HoldCounter  # noqa: E402,F401

ENV_ID = "LegoPick-v1"
MAX_EPISODE_STEPS = 200  # 10 s at the 20 Hz control rate
ROBOT_BASE_XYZ = tuple(PANDA.base_pose[:3])  # ManiSkill's table-top tasks put the Panda here
from lego_min.sim.panda import REST_QPOS  # noqa: E402,F401  (the start pose: one definition, numpy only)
GRID_OFFSETS = (-0.075, -0.025, 0.025, 0.075)  # the paper's 4x4 evaluation grid (App. "Simulation evaluation")
DROP_GAP = 0.0005  # the object starts this far above the table: no initial contact, no bounce
@dataclass(frozen=True)
class Placement:
    """Where the object goes: x, y relative to the workspace centre (m) and yaw about z (rad).

    `pose_index` picks one of the object's stable resting poses (most probable first); None samples one
    by probability with the episode's seed.
    """

    x: float
    y: float
    yaw: float
    pose_index: int | None = None

    @classmethod
    def coerce(cls, value) -> "Placement":
        if isinstance(value, Placement):
            return value
        if isinstance(value, dict):
            return cls(**value)
        if isinstance(value, (tuple, list)) and len(value) in (3, 4):
            return cls(*value)
        raise UserError(f"placement must be a Placement, a dict(x, y, yaw) or a tuple (x, y, yaw); got {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def evaluation_grid(seed: int) -> list[Placement]:
    """The paper's 16 evaluation placements: x, y in {-0.075, -0.025, 0.025, 0.075} m; yaw drawn from `seed`."""
    rng = np.random.default_rng(seed)
    yaws = rng.uniform(0.0, 2 * math.pi, size=len(GRID_OFFSETS) ** 2)
    points = [(x, y) for x in GRID_OFFSETS for y in GRID_OFFSETS]
    return [Placement(float(x), float(y), float(yaw)) for (x, y), yaw in zip(points, yaws)]


@dataclass
class SceneConfig:
    """Everything about the scene that is not the object."""

    image_size: int = 128
    cameras: tuple[str, ...] = ALL_CAMERAS
    success_height: float = 0.3  # m, object's centre of mass above the table top (paper: 0.3 m)
    workspace_center: tuple[float, float] = (0.0, 0.0)  # on the table, in front of the robot
    workspace_half_size: float = 0.1  # training placements sample x, y in centre +- this
    ambient_light: float = 0.3
    directional_light: float = 1.0
    shadows: bool = False  # shadows cost a depth pass per light on a CPU renderer
    distractors: int = 0  # extra toys on the table (never the target)
    distractor_seed: int = 0
    toy_mass: str = "printed"  # "printed": the paper's prints (PLA shell + 10% infill); "solid": solid PLA
    render_robot_lowpoly: bool = True  # cameras draw a decimated Panda (same kinematics and collisions)
    settle_steps: int = 20  # physics steps (100 Hz) at reset so the object comes to rest
    robot_init_qpos_noise: float = 0.02
    shader: str = "minimal"  # ManiSkill's cheapest shader; supports rgb + segmentation

    def __post_init__(self):
        self.cameras = tuple(self.cameras)
        unknown = set(self.cameras) - set(ALL_CAMERAS)
        if unknown:
            raise UserError(f"SceneConfig.cameras has unknown camera(s) {sorted(unknown)}; choose from {ALL_CAMERAS}")
        if not (16 <= int(self.image_size) <= 1024):
            raise UserError(f"SceneConfig.image_size must be 16-1024 pixels, got {self.image_size}")
        if self.toy_mass not in TOY_MASS_MODES:
            raise UserError(f"SceneConfig.toy_mass must be one of {TOY_MASS_MODES}, got {self.toy_mass!r}")
        if self.distractors < 0:
            raise UserError(f"SceneConfig.distractors must be >= 0, got {self.distractors}")


def default_object() -> ObjectSpec:
    """A small red block: the object when none is given."""
    from lego_min.toys import Primitive, Toy

    block = Primitive("cuboid", {"length": 0.04, "width": 0.04, "height": 0.04})
    return ObjectSpec.toy(Toy(toy_id="block", seed=0, color="red", primitives=[block]))


def _as_spec(obj) -> ObjectSpec:
    if obj is None:
        return default_object()
    if isinstance(obj, ObjectSpec):
        return obj
    if isinstance(obj, dict):
        return ObjectSpec.from_dict(obj)
    if hasattr(obj, "primitives") and hasattr(obj, "to_dict"):
        return ObjectSpec.toy(obj)
    raise UserError(f"obj must be an ObjectSpec (ObjectSpec.toy/ycb/maniskill_ycb), got {obj!r}")


@register_env(ENV_ID, max_episode_steps=MAX_EPISODE_STEPS)
class LegoPickEnv(BaseEnv):
    """Pick one object (an ObjectSpec) off the table and lift it above `SceneConfig.success_height`.

    reset options: "placement" (a Placement or its dict; default: sampled over the workspace square) and
    "object" (an ObjectSpec or its dict: swaps the target, rebuilding the scene only when it changed).
    After a reset, `env.unwrapped.placement` is the placement used, with the resting pose it drew.
    """

    SUPPORTED_ROBOTS = ["panda", "panda_lowpoly", "floating_inspire_hand_left"]

    def __init__(self, *args, obj=None, scene_config: SceneConfig | None = None, robot_uids=None,
                 embodiment: str | Embodiment = "panda", **kwargs):
        self.scene_config = scene_config if scene_config is not None else SceneConfig()
        self.obj_spec = _as_spec(obj)
        self.body = embodiment if isinstance(embodiment, Embodiment) else embodiment_named(embodiment)
        if robot_uids is None and self.body.name != "panda":
            robot_uids = self.body.robot_uid
        if robot_uids is None:
            robot_uids = "panda_lowpoly" if self.scene_config.render_robot_lowpoly else "panda"
        if robot_uids == "panda_lowpoly":
            lowpoly.ensure_lowpoly_panda()  # decimated visuals, made once and cached
        kwargs.setdefault("sim_backend", "physx_cpu")
        kwargs.setdefault("reconfiguration_freq", 0)  # the object changes only when asked (reset option "object")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # ------------------------------------------------------------------ scene
    @property
    def workspace_xyz(self) -> list[float]:
        cx, cy = self.scene_config.workspace_center
        return [cx, cy, 0.0]

    @property
    def _default_sensor_configs(self):
        cfg = self.scene_config
        target = np.array(self.workspace_xyz) + [0.0, 0.0, 0.04]  # a little above the table: where objects are
        hand = self.agent.robot.links_map[self.body.hand_link] if "wrist" in cfg.cameras else None
        return camera_configs(cfg.cameras, cfg.image_size, target, hand_link=hand, shader=cfg.shader)

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at([0.6, 0.7, 0.6], [0.0, 0.0, 0.25])
        return CameraConfig("render_camera", pose, 512, 512, 1, 0.01, 100)

    @property
    def base_pose(self) -> sapien.Pose:
        return sapien.Pose(p=list(self.body.base_pose[:3]), q=list(self.body.base_pose[3:]))

    @property
    def hand_pose(self):
        """The hand's pose (the Panda's TCP; a dexterous hand's palm base link)."""
        return self.agent.tcp.pose if self.body.name == "panda" else self.agent.robot.links_map[self.body.hand_link].pose

    def _load_agent(self, options: dict):
        if self.body.coupling_tendon is None:
            super()._load_agent(options, self.base_pose)
        else:  # the mimic joints' tendons are built with the agent, and cannot be changed after
            with tendons_built_as(*self.body.coupling_tendon):
                super()._load_agent(options, self.base_pose)
        if self.body.drive_force_limit is not None:  # on every load: a new object rebuilds the articulation
            closing = {self.body.action_joints[d] for d in self.body.closing_dims}
            for joint in self.agent.robot.active_joints:
                if joint.name in closing:
                    joint.set_drive_properties(float(joint.stiffness[0]), float(joint.damping[0]),
                                               force_limit=self.body.drive_force_limit)

    def _load_lighting(self, options: dict):
        cfg = self.scene_config
        self.scene.set_ambient_light([cfg.ambient_light] * 3)
        self.scene.add_directional_light([1, 1, -1], [cfg.directional_light] * 3, shadow=cfg.shadows, shadow_scale=5)
        self.scene.add_directional_light([0, 0, -1], [cfg.directional_light] * 3)

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=self.scene_config.robot_init_qpos_noise)
        self.table_scene.build()
        mass = self.scene_config.toy_mass
        self.obj = build_actor(self.scene, self.obj_spec, name="target", toy_mass_mode=mass)
        self.distractor_specs = _distractor_specs(self.scene_config)
        self.distractor_actors = [
            build_actor(self.scene, spec, f"distractor_{i}", initial_pose=sapien.Pose(p=[0, 0, -1.0 - i]), toy_mass_mode=mass)
            for i, spec in enumerate(self.distractor_specs)
        ]

    def _after_reconfigure(self, options: dict):
        self.hold_counter = HoldCounter()
        self.rest_poses, self.rest_probs = stable_poses(self.obj_spec)
        self.com_local = np.asarray(object_geometry(self.obj_spec).center_mass, dtype=np.float32)
        self.distractor_rest = [stable_poses(s) for s in self.distractor_specs]
        self.target_seg_id = int(self.obj._objs[0].per_scene_id)
        # until an episode is initialised (a reset to recorded env states skips that): the likeliest rest
        self.placement = None
        self.rest_height = float((self.rest_poses[0][:3, :3] @ self.com_local + self.rest_poses[0][:3, 3])[2])

    # ------------------------------------------------------------------ episodes
    def reset(self, seed=None, options=None):
        options = dict(options or {})
        self.hold_counter = HoldCounter()  # success counts from this episode's first step (evaluate() runs in reset)
        if "object" in options:  # swap the target object: rebuilds the scene
            spec = _as_spec(options.pop("object"))
            if spec != self.obj_spec:
                self.obj_spec = spec
                options["reconfigure"] = True
        return super().reset(seed=seed, options=options)

    def _sample_placement(self, rng: np.random.RandomState) -> Placement:
        h = self.scene_config.workspace_half_size
        x, y = rng.uniform(-h, h, size=2)
        return Placement(float(x), float(y), float(rng.uniform(0, 2 * math.pi)))

    def _rest_matrix(self, poses, probs, placement: Placement, rng) -> tuple[np.ndarray, int]:
        index = placement.pose_index
        if index is None:
            index = int(rng.choice(len(probs), p=probs))
        if not 0 <= index < len(poses):
            raise UserError(f"placement.pose_index {index} out of range: this object has {len(poses)} stable poses")
        yaw = np.eye(4)
        yaw[:3, :3] = _rot_z(placement.yaw)
        cx, cy, _ = self.workspace_xyz
        yaw[:3, 3] = [cx + placement.x, cy + placement.y, DROP_GAP]
        return yaw @ poses[index], index

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        rng = self._episode_rng
        cfg = self.scene_config
        with torch.device(self.device):
            # (no table_scene.initialize: the table is kinematic and never moves, and its robot set-up would
            # draw from the episode RNG for "panda" only, so the two robot variants would see different episodes)
            qpos = np.array(self.body.home_qpos, dtype=np.float64)
            if self.body.name == "panda":  # a little noise on the arm's joints, as ManiSkill's table-top tasks do
                qpos[:-2] += rng.normal(0, cfg.robot_init_qpos_noise, len(qpos) - 2)
            self.agent.reset(qpos)
            self.agent.robot.set_root_pose(self.base_pose)

            placement = Placement.coerce(options["placement"]) if "placement" in options else self._sample_placement(rng)
            matrix, index = self._rest_matrix(self.rest_poses, self.rest_probs, placement, rng)
            self.obj.set_pose(_pose_from_matrix(matrix))
            # the resolved placement (with the resting pose drawn) rebuilds this episode exactly when passed back
            self.placement = Placement(placement.x, placement.y, placement.yaw, index)
            for actor, (poses, probs), where in zip(
                self.distractor_actors,
                self.distractor_rest,
                _distractor_spots(self.obj_spec, self.distractor_specs, placement, rng),
            ):
                actor.set_pose(_pose_from_matrix(self._rest_matrix(poses, probs, where, rng)[0]))
            self._settle(qpos)
            self.rest_height = float(self._object_com()[0, 2])

    def _settle(self, qpos: np.ndarray):
        """Let the dropped objects come to rest; the robot is put back where it was after."""
        # hold the arm where it is: its drives still aim at the last episode's final (maybe low) action
        robot = self.agent.robot
        robot.set_joint_drive_targets(torch.as_tensor(qpos[None], dtype=torch.float32), joints=robot.active_joints)
        for _ in range(self.scene_config.settle_steps):
            self.scene.step()
        for actor in [self.obj, *self.distractor_actors]:
            actor.set_linear_velocity(torch.zeros(1, 3))
            actor.set_angular_velocity(torch.zeros(1, 3))
        self.agent.reset(qpos)
        self.agent.robot.set_root_pose(self.base_pose)

    # ------------------------------------------------------------------ actions
    def step(self, action):
        if self.body.name != "panda":  # the policy's 12 numbers -> the agent's controllers, held joints filled in
            action = env_action(self.body, np.asarray(action), self._controller_joints())
        return super().step(action)

    def _controller_joints(self) -> list[str]:
        names = []
        for controller in self.agent.controller.controllers.values():
            if int(np.prod(controller.single_action_space.shape)):
                names += [joint.name for joint in controller.joints]
        return names

    # ------------------------------------------------------------------ success
    def is_held(self) -> torch.Tensor:
        """The Panda's own grasp check; for a hand, the object touching a link of every contact group."""
        if self.body.name == "panda":
            return self.agent.is_grasping(self.obj)
        links = self.agent.robot.links_map
        held = torch.ones(1, dtype=torch.bool)
        for group in self.body.contact_links:
            touched = torch.zeros(1, dtype=torch.bool)
            for name in group:
                force = self.scene.get_pairwise_contact_forces(links[name], self.obj)
                touched |= torch.linalg.norm(force, axis=-1).cpu() > 0.05
            held &= touched
        return held.to(self.device)
    def _object_com(self) -> torch.Tensor:
        pose = self.obj.pose
        return pose.p + _quat_rotate(pose.q, torch.as_tensor(self.com_local, device=self.device))

    def evaluate(self):
        height = self._object_com()[:, 2]  # table top is z = 0
        grasped = self.is_held()
        above = height > self.scene_config.success_height
        held_steps = self.hold_counter.update(int(self.elapsed_steps.reshape(-1)[0]), above & grasped)
        return dict(
            success=held_steps >= SUCCESS_HOLD_STEPS,
            above_line=above,
            grasped=grasped,
            held_steps=held_steps,
            object_height=height,
            lifted_height=height - self.rest_height,
        )

    def _get_obs_extra(self, info: dict):
        obs = dict(tcp_pose=self.hand_pose.raw_pose)
        if "state" in self.obs_mode:
            obs.update(obj_pose=self.obj.pose.raw_pose, tcp_to_obj_pos=self.obj.pose.p - self.hand_pose.p)
        return obs

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        reach = 1 - torch.tanh(5 * torch.linalg.norm(self.obj.pose.p - self.hand_pose.p, axis=1))
        lift = torch.clamp(info["lifted_height"] / self.scene_config.success_height, 0, 1)
        return reach + info["grasped"].float() + 2 * lift * info["grasped"].float() + 2 * info["success"].float()

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / 6


# ---------------------------------------------------------------------------------------------------------
# helpers


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _pose_from_matrix(matrix: np.ndarray) -> Pose:
    p = sapien.Pose(matrix)
    return Pose.create_from_pq(p=torch.as_tensor(np.array([p.p]), dtype=torch.float32), q=torch.as_tensor(np.array([p.q]), dtype=torch.float32))


def _quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vector v (3,) by unit quaternions q (B, 4) in (w, x, y, z)."""
    w, xyz = q[:, :1], q[:, 1:]
    v = v.expand_as(xyz).to(q.dtype)
    t = 2 * torch.cross(xyz, v, dim=1)
    return v + w * t + torch.cross(xyz, t, dim=1)


def _distractor_specs(cfg: SceneConfig) -> list[ObjectSpec]:
    if cfg.distractors == 0:
        return []
    from lego_min.toys import sample_toy

    return [ObjectSpec.toy(sample_toy(cfg.distractor_seed + i, toy_id=f"distractor_{i}")) for i in range(cfg.distractors)]


def _reach_radius(spec: ObjectSpec) -> float:
    """Farthest point of the object from its centre of mass, in any pose."""
    geometry = object_geometry(spec)
    return float(np.linalg.norm(geometry.mesh.convex_hull.vertices - geometry.center_mass, axis=1).max())


def _distractor_spots(target: ObjectSpec, distractors: list[ObjectSpec], placement: Placement, rng) -> list[Placement]:
    """Spots around the target, spread in angle and far enough apart that no two objects touch."""
    start = rng.uniform(0, 2 * math.pi)
    r_target = _reach_radius(target)
    spots = []
    for i, spec in enumerate(distractors):
        angle = start + 2 * math.pi * i / len(distractors)
        distance = r_target + _reach_radius(spec) + 0.01
        x, y = placement.x + distance * math.cos(angle), placement.y + distance * math.sin(angle)
        spots.append(Placement(x, y, float(rng.uniform(0, 2 * math.pi))))
    return spots


def make_env(obj=None, config: SceneConfig | None = None, **kwargs):
    """gym.make("LegoPick-v1") for one object; kwargs go to ManiSkill (obs_mode, render_mode, ...)."""
    import gymnasium as gym

    kwargs.setdefault("obs_mode", "rgb+segmentation")
    kwargs.setdefault("control_mode", "pd_joint_pos")
    return gym.make(ENV_ID, obj=_as_spec(obj), scene_config=config if config is not None else SceneConfig(), **kwargs)
