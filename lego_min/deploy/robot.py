"""The robot behind the deploy loop, shaped like DROID's robot environment.

A `Robot` gives an observation (the left and right exterior images, the wrist image, 7 joint positions,
the gripper) and takes a command (7 joint targets, a gripper command). Two of them:
  - `SimRobot`: the LegoPick-v1 scene (the chapter 5 evaluation's env) behind that interface, so the whole
    deploy path runs on a laptop and can be checked against `lego-min eval`;
  - `DroidRobot`: a thin adapter to DROID's `RobotEnv` (`droid.robot_env`, installed on the robot's computer,
    not here). Its mapping of keys, units and the gripper convention lives in two pure functions,
    `droid_observation` and `droid_command`, tested against DROID-shaped example dicts.
Units on our side: radians; the gripper as the finger opening in metres (the policy's state[7]) and the
command +1 open / -1 closed (the policy's action[7]).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from lego_min.errors import MissingNameError, UserError
from lego_min.sim.cameras import POLICY_CAMERAS
from lego_min.sim.panda import PANDA_MAX_OPENING, REST_ARM_QPOS


@dataclass
class RobotObservation:
    images: dict[str, np.ndarray]  # "left", "right", "wrist" -> uint8 (H, W, 3) RGB
    joint_positions: np.ndarray  # (7,) rad
    gripper_opening: float  # m, sum of both fingers
    timestamp: float  # time.monotonic() when it was read (seconds)
    masks: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> bool (H, W); only where the robot knows it
    policy_state: np.ndarray | None = None  # a body other than the Panda's gives its policy's state itself (H1-2: 12)

    @property
    def state(self) -> np.ndarray:
        """The policy's state: the Panda's 8 numbers (7 joints, the finger opening), or `policy_state` where given."""
        if self.policy_state is not None:
            return np.asarray(self.policy_state, np.float32)
        return np.concatenate([np.asarray(self.joint_positions, np.float32), [np.float32(self.gripper_opening)]])


class Robot:
    """What the deploy loop needs from a robot."""

    control_hz: float = 15.0
    arm_dims: int = 7  # the leading numbers of the policy's action that place the hand (the Panda's joints)
    rest_action: tuple[float, ...] = (*REST_ARM_QPOS, 1.0)  # where every demo starts: the rest pose, gripper open

    def observe(self) -> RobotObservation:
        raise NotImplementedError

    def command(self, action: np.ndarray) -> None:
        """7 joint targets (rad) + gripper command (+1 open, -1 closed), already through the safety layer."""
        raise NotImplementedError

    def done(self) -> dict | None:
        """None while the episode goes on; else how it ended (the simulator knows; a real robot asks the operator)."""
        return None

    def close(self) -> None:
        pass


class SimRobot(Robot):
    """The evaluation's LegoPick scene as a robot. `start(...)` resets it exactly as `lego-min eval` would."""

    def __init__(self, image_size: int = 128, cameras=POLICY_CAMERAS, max_steps: int = 200):
        self.image_size, self.cameras, self.max_steps = image_size, tuple(cameras), max_steps
        self.control_hz = 20.0  # the env's control rate
        self._env, self._object_id, self._obs, self._info, self._steps = None, None, None, None, 0

    def start(self, object_id: str, placement, seed: int, toys_path=None) -> None:
        from lego_min.policy.evaluation import object_spec
        from lego_min.sim.env import SceneConfig, make_env

        spec = object_spec(object_id, toys_path)
        if self._env is None:
            scene = SceneConfig(image_size=self.image_size, cameras=self.cameras)
            self._env = make_env(spec, scene, max_episode_steps=self.max_steps + 1)
        elif self._object_id != object_id:
            self._env.reset(options={"object": spec})
        self._object_id = object_id
        self._obs, _ = self._env.reset(seed=seed, options={"placement": placement})
        self._info, self._steps = None, 0

    @property
    def env(self):
        return self._env

    def observe(self) -> RobotObservation:
        from lego_min.sim.observation import observe

        observation = observe(self._env, self._obs)
        state = observation.state
        return RobotObservation(images=dict(observation.rgb), joint_positions=state[:7], gripper_opening=float(state[7]),
                                timestamp=time.monotonic(), masks=dict(observation.mask))

    def command(self, action: np.ndarray) -> None:
        self._obs, _, _, truncated, self._info = self._env.step(np.asarray(action, np.float32))
        self._info["truncated"] = truncated
        self._steps += 1

    def done(self) -> dict | None:
        from lego_min.sim.observation import to_bool

        if self._info is None:
            return None
        if to_bool(self._info["success"]):
            return {"success": True, "steps": self._steps}
        if to_bool(self._info["truncated"]) or self._steps >= self.max_steps:
            return {"success": False, "steps": self._steps}
        return None

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


# ---------------------------------------------------------------------------------------------------- DROID
# DROID's RobotEnv.get_observation(): {"robot_state": {"joint_positions": 7, "gripper_position": 0 open .. 1
# closed, ...}, "image": {"<camera serial>_left": (H, W, 4) BGRA uint8, "<serial>_right": ...}, "timestamp":
# {"robot_state": {"read_start": ms, ...}, "cameras": {...}}}. Commands: RobotEnv.update_robot(8 values,
# action_space="joint_position", gripper_action_space="position"), the gripper again 0 open .. 1 closed.


@dataclass
class DroidCameras:
    """The serial numbers of the DROID cameras (printed on the ZEDs; the same ids as in DROID's parameters.py)."""

    left: str
    right: str
    wrist: str


def square_resize(image: np.ndarray, size: int) -> np.ndarray:
    """Centre-crop to a square, then resize to size x size (area filter): the policy's square camera images."""
    import cv2

    h, w = image.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    crop = np.ascontiguousarray(image[top:top + side, left:left + side])
    return cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)


def droid_observation(obs: dict, cameras: DroidCameras, image_size: int) -> RobotObservation:
    """DROID's observation dict -> ours: the left lens of each ZED, BGR(A) -> RGB, square at image_size;
    gripper_position (0 open .. 1 closed, of the Robotiq 2F-85) -> the Panda finger opening the policy knows."""
    try:
        state = obs["robot_state"]
        joints = np.asarray(state["joint_positions"], dtype=np.float32)
        closure = float(state["gripper_position"])
        images_in = obs["image"]
    except KeyError as error:
        raise MissingNameError(f"DROID observation lacks {error}; expected RobotEnv.get_observation()'s dict") from None
    if joints.shape != (7,):
        raise UserError(f"DROID robot_state.joint_positions: expected 7 values, got {joints.shape}")
    images = {}
    for name in ("left", "right", "wrist"):
        serial = getattr(cameras, name)
        key = f"{serial}_left"
        if key not in images_in:
            raise MissingNameError(f"DROID observation has no image {key!r} for the {name} camera; it has {sorted(images_in)}")
        frame = np.asarray(images_in[key])
        images[name] = square_resize(np.ascontiguousarray(frame[..., :3][..., ::-1]), image_size)
    stamp_ms = obs.get("timestamp", {}).get("robot_state", {}).get("read_start")
    # DROID stamps in wall-clock ms; the loop compares against time.monotonic(), so convert by the offset now
    timestamp = time.monotonic() - (time.time() - stamp_ms / 1000.0) if stamp_ms is not None else time.monotonic()
    opening = (1.0 - np.clip(closure, 0.0, 1.0)) * PANDA_MAX_OPENING
    return RobotObservation(images=images, joint_positions=joints, gripper_opening=float(opening), timestamp=timestamp)


def droid_command(action: np.ndarray) -> np.ndarray:
    """Our command (7 joints, +1 open / -1 closed) -> DROID's joint_position action (7 joints, 0 open / 1 closed)."""
    action = np.asarray(action, dtype=np.float64).reshape(-1)
    if action.shape != (8,):
        raise UserError(f"a command is 7 joint targets + a gripper command, got {action.shape[0]} values")
    return np.concatenate([action[:7], [0.0 if action[7] > 0 else 1.0]])


class DroidRobot(Robot):
    """A Franka in the DROID set-up, through DROID's RobotEnv (run this on the robot's control computer)."""

    control_hz = 15.0  # DROID's rate

    def __init__(self, cameras: DroidCameras, image_size: int = 128, env=None):
        if env is None:
            try:
                from droid.robot_env import RobotEnv
            except ImportError as error:
                raise ImportError("DroidRobot needs DROID's software (`droid`, github.com/droid-dataset/droid) on the "
                                  "robot's computer; here use --robot sim") from error
            env = RobotEnv(action_space="joint_position", gripper_action_space="position")
        self.env, self.cameras, self.image_size = env, cameras, image_size

    def observe(self) -> RobotObservation:
        return droid_observation(self.env.get_observation(), self.cameras, self.image_size)

    def command(self, action: np.ndarray) -> None:
        self.env.update_robot(droid_command(action), action_space="joint_position", gripper_action_space="position")

    def close(self) -> None:
        if hasattr(self.env, "close"):
            self.env.close()
