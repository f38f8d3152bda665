"""What the policy sees: camera images, the target's mask, and the robot's 8-D state."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lego_min.errors import UserError


@dataclass
class Observation:
    rgb: dict[str, np.ndarray]  # camera -> uint8 (H, W, 3)
    mask: dict[str, np.ndarray]  # camera -> bool (H, W), the target object only
    state: np.ndarray  # float32 (8,): 7 arm joint positions + gripper opening (sum of both fingers, m)
    camera_params: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # intrinsic_cv, extrinsic_cv, cam2world_gl
    depth: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> float32 (H, W) m along the optical axis, 0: none


def robot_state(env) -> np.ndarray:
    """The policy's state of the env's body (lego_min.sim.embodiment): the Panda's 7 arm joint positions and its
    gripper opening (the two finger joints summed), float32 (8,); a hand's base and drive positions."""
    from lego_min.sim.embodiment import PANDA, robot_state as body_state

    base = env.unwrapped
    robot = base.agent.robot
    qpos = robot.get_qpos()[0].cpu().numpy()
    return body_state(getattr(base, "body", PANDA), [j.name for j in robot.active_joints], qpos)


def first_env_numpy(x) -> np.ndarray:
    """The first environment's entry of a batched ManiSkill tensor (or array), as numpy."""
    return x[0].cpu().numpy() if hasattr(x, "cpu") else np.asarray(x[0])


def to_bool(value) -> bool:
    """A flag from the env (a tensor, an array or a plain value; the first env of a batch)."""
    return bool(np.asarray(value.cpu() if hasattr(value, "cpu") else value).reshape(-1)[0])


def to_float(value) -> float:
    """A number from the env (a tensor, an array or a plain value; the first env of a batch)."""
    return float(np.asarray(value.cpu() if hasattr(value, "cpu") else value, dtype=float).reshape(-1)[0])


def observe(env, obs: dict | None = None) -> Observation:
    """Images, target masks and state of a LegoPick env (pass `obs` from reset/step to skip re-rendering)."""
    base = env.unwrapped
    if obs is None:
        obs = base.get_obs()
    if "sensor_data" not in obs:
        raise UserError(f"observe() needs camera images: make the env with obs_mode='rgb+segmentation' (it has {base.obs_mode!r})")
    rgb, mask, params, depth = {}, {}, {}, {}
    for name, data in obs["sensor_data"].items():
        if "rgb" not in data:
            continue
        if "segmentation" not in data:
            raise UserError(f"observe() needs the target masks: make the env with obs_mode='rgb+segmentation' (it has {base.obs_mode!r})")
        rgb[name] = first_env_numpy(data["rgb"])[..., :3].astype(np.uint8)
        mask[name] = first_env_numpy(data["segmentation"])[..., 0] == base.target_seg_id
        if "depth" in data:  # obs_mode with "+depth": ManiSkill's int16 millimetres
            depth[name] = first_env_numpy(data["depth"])[..., 0].astype(np.float32) / 1000.0
        if "sensor_param" in obs and name in obs["sensor_param"]:
            params[name] = {k: first_env_numpy(v) for k, v in obs["sensor_param"][name].items()}
    return Observation(rgb=rgb, mask=mask, state=robot_state(env), camera_params=params, depth=depth)


def render_camera_grid(env, observation: Observation | None = None, show_mask: bool = True) -> np.ndarray:
    """One image: each camera's RGB side by side, and below it the target mask tinted over the image."""
    observation = observation if observation is not None else observe(env)
    rows = [np.concatenate([observation.rgb[c] for c in observation.rgb], axis=1)]
    if show_mask and observation.mask:
        tinted = []
        for c, image in observation.rgb.items():
            overlay = (image * 0.35).astype(np.uint8)
            overlay[observation.mask[c]] = (0.5 * image[observation.mask[c]] + [0, 127, 0]).astype(np.uint8)
            tinted.append(overlay)
        rows.append(np.concatenate(tinted, axis=1))
    return np.concatenate(rows, axis=0)
