"""Scripted grasps for the dexterous hand (chapter 7b): one pick of a toy with the Inspire hand, recorded as a demo.

The Panda's demos plan antipodal pinches for a parallel jaw (`lego_min.sim.demos`). The Inspire hand pinches
between the thumb's tip and the index and middle fingertips. With the thumb turned into opposition, those tips
meet 12.7 cm along the palm and 6 cm in front of it as the drives close (`benchmarks/hand_geometry.py`); open,
they lie on one line through that point, the thumb 5 cm to one side and the fingertips 7 cm to the other. The
*tilted pinch* turns the hand (fingers about 45 degrees down) so that this line is level, at the object's
mid-height and across its footprint's short axis, with the rest of the hand above it; the hand comes straight
down around the object, the thumb and the fingers close together, and the hand lifts slowly.

Every action is absolute, as the policy predicts them: the floating base's 6 joints that put the hand at its pose
(`lego_min.sim.embodiment.floating_base_joints`) and the 6 drive targets.

How it was chosen (issue 23 §2, `results/hand/README.md`): a palm-down pinch lifted 1 of 1,296 primitive trials
(`benchmarks/hand_grasp_search.py`), the hand on its side with the thumb as a peg 11 of 128, a power grasp
against the palm none, all with ManiSkill's drives pushing up to 20 N m. Most of those trials ended with the
object (and often the hand) thrown away by the solver. With the drives capped (`INSPIRE_LEFT.drive_force_limit`)
the same grasps hold, and the tilted pinch lifts the most: `results/hand/finger-force.json`. Most of the throws
were in fact the undamped tendons behind the fingers' mimic joints; built damped (`INSPIRE_LEFT.coupling_tendon`)
the tilted pinch lifts 103 of 108 primitive trials at the cap: `results/hand/tilted-pinch-damped-tendons-*.json`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from lego_min.sim.embodiment import floating_base_joints


# In the hand base frame (x across the fingers, y along them, the palm facing -z; metres): the thumb's tip (yaw -1.3,
# pitch 0) and the mean of the index and middle fingertips (curl 0) with the hand open, and where they meet at
# pitch -0.3 and curl -0.6 (benchmarks/hand_geometry.py)
THUMB_TIP_OPEN = (0.022, 0.098, -0.102)
FINGERTIPS_OPEN = (0.019, 0.182, -0.0155)
PINCH_POINT = (0.02, 0.127, -0.062)


@dataclass
class HandGraspConfig:
    """How one scripted hand grasp is placed and executed."""

    pinch_point: tuple[float, float, float] = PINCH_POINT  # hand frame: where the object's grasp point goes
    shift: float = 0.01  # m: the object's centre this far from the pinch point toward the fingertips
    tilt: float = 0.0  # rad about the hand's x axis from the pinch line lying level (+: the fingertips lower)
    below_top: float = 0.05  # m: the pinch line at most this far below the object's top (the knuckles stay clear)
    lowest: float = 0.015  # m: and at least this high (the open fingertips stay off the table)
    preshape: tuple[float, ...] = (-1.3, 0.0, 0.0, 0.0, 0.0, 0.0)  # thumb yaw, thumb pitch, index, middle, ring, pinky
    closed: tuple[float, ...] = (-1.3, -0.35, -0.7, -0.7, -0.7, -0.7)
    above: float = 0.06  # the pre-grasp: this far above the grasp
    reach_steps: int = 20  # control steps (20 Hz) from the home pose to the pre-grasp
    descent_steps: int = 10
    settle_steps: int = 3
    close_steps: int = 10
    squeeze_steps: int = 4  # closed, before lifting
    lift_steps: int = 40
    lift_to: float = 0.36  # m: the grasp point's height at the top (the success line is 0.3 m)
    hold_steps: int = 8  # at the top: the success rule needs 5 held steps in a row


def palm_down(yaw: float) -> np.ndarray:
    """3x3 orientation of the hand base: palm facing down, fingers pointing along the world direction `yaw`."""
    fingers = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    palm_normal_out = np.array([0.0, 0.0, 1.0])  # the base frame's +z points away from the palm: up
    across = np.cross(fingers, palm_normal_out)
    return np.stack([across, fingers, palm_normal_out], axis=1)


def grasp_yaw(points: np.ndarray) -> float:
    """The direction across the footprint's short axis, the sign chosen to have +x in it (away from the robot's
    side) as far as possible: the fingers' direction for a palm-down hand, the pinch line's for the tilted pinch."""
    from lego_min.sim.grasps import footprint_axes

    short_axis, _ = footprint_axes(points)
    yaw = math.atan2(short_axis[1], short_axis[0])
    return (yaw + math.pi / 2) % math.pi - math.pi / 2  # in [-pi/2, pi/2)


def tilted_pinch(yaw: float, tilt: float = 0.0) -> np.ndarray:
    """3x3 orientation of the hand base: the open tips' line level along the world direction `yaw` (from the thumb
    to the fingertips), the palm and the wrist above it."""
    line = np.asarray(FINGERTIPS_OPEN) - np.asarray(THUMB_TIP_OPEN)
    line[0] = 0.0  # the tips differ across the hand by 3 mm: the line is taken in the hand's y-z plane
    line /= np.linalg.norm(line)
    up = np.array([0.0, -line[2], line[1]])  # in the y-z plane, at right angles to the line, toward the hand base
    if up @ -np.asarray(PINCH_POINT) < 0:
        up = -up
    in_hand = np.stack([np.cross(line, up), line, up], axis=1)
    across = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    world = np.stack([np.cross(across, [0.0, 0.0, 1.0]), across, [0.0, 0.0, 1.0]], axis=1)
    c, s = math.cos(tilt), math.sin(tilt)
    return world @ in_hand.T @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def grasp_point(points: np.ndarray, center_of_mass: np.ndarray, config: HandGraspConfig) -> np.ndarray:
    """The centre of mass, its height kept within `below_top` of the object's top and above `lowest`."""
    height = max(float(center_of_mass[2]), float(points[:, 2].max()) - config.below_top, config.lowest)
    return np.array([center_of_mass[0], center_of_mass[1], height])


def grasp_pose(points: np.ndarray, center_of_mass: np.ndarray, config: HandGraspConfig) -> np.ndarray:
    """4x4 world pose of the hand base that puts the pinch point `shift` short of the grasp point, on the line."""
    yaw = grasp_yaw(points)
    rotation = tilted_pinch(yaw, config.tilt)
    target = grasp_point(points, center_of_mass, config) - config.shift * np.array([math.cos(yaw), math.sin(yaw), 0.0])
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = target - rotation @ np.asarray(config.pinch_point)
    return pose


def scripted_hand_actions(env, pose: np.ndarray, config: HandGraspConfig):
    """Yield the demo's actions (12 numbers each) for a hand grasp at the 4x4 `pose`, starting where the hand is."""
    body = env.unwrapped.body
    here = env.unwrapped.hand_pose.sp.to_transformation_matrix()
    above = pose.copy()
    above[2, 3] += config.above
    preshape, closed = np.asarray(config.preshape), np.asarray(config.closed)

    def action(hand_pose: np.ndarray, drives: np.ndarray) -> np.ndarray:
        return np.concatenate([floating_base_joints(body, hand_pose), drives]).astype(np.float32)

    start_joints, above_joints = floating_base_joints(body, here), floating_base_joints(body, above)
    for t in np.linspace(0.0, 1.0, config.reach_steps + 1)[1:]:  # in joint space: the turns interpolate smoothly
        yield np.concatenate([start_joints + t * (above_joints - start_joints), t * preshape]).astype(np.float32)
    for t in np.linspace(0.0, 1.0, config.descent_steps + 1)[1:]:
        moving = pose.copy()
        moving[:3, 3] = above[:3, 3] + t * (pose[:3, 3] - above[:3, 3])
        yield action(moving, preshape)
    for _ in range(config.settle_steps):
        yield action(pose, preshape)
    for t in np.linspace(0.0, 1.0, config.close_steps + 1)[1:]:
        yield action(pose, preshape + t * (closed - preshape))
    for _ in range(config.squeeze_steps):
        yield action(pose, closed)
    top = pose.copy()
    top[2, 3] += config.lift_to - (pose[:3, :3] @ np.asarray(config.pinch_point) + pose[:3, 3])[2]  # the pinch, lifted
    for t in np.linspace(0.0, 1.0, config.lift_steps + 1)[1:]:
        moving = pose.copy()
        moving[2, 3] = pose[2, 3] + t * (top[2, 3] - pose[2, 3])
        yield action(moving, closed)
    for _ in range(config.hold_steps):
        yield action(top, closed)


def execute_hand_grasp(env, config: HandGraspConfig):
    """Run one scripted grasp on the env's object as it lies now. Returns (actions (T, 12), env states (T+1),
    success per step, held per step, the grasp point in the world)."""
    from lego_min.sim.demos import object_world_mesh

    mesh, com = object_world_mesh(env)
    pose = grasp_pose(mesh.vertices, com, config)
    actions, states, success, held = [], [env.unwrapped.get_state_dict()], [], []
    for action in scripted_hand_actions(env, pose, config):
        _, _, _, _, info = env.step(action)
        actions.append(action)
        states.append(env.unwrapped.get_state_dict())
        success.append(bool(np.asarray(info["success"]).reshape(-1)[0]))
        held.append(bool(np.asarray(info["grasped"]).reshape(-1)[0]))
    return np.stack(actions), states, np.asarray(success), np.asarray(held), grasp_point(mesh.vertices, com, config)


def collect_hand_toy_demos(env, toy, toy_index: int, demos_per_toy: int, first_episode_id: int, config: HandGraspConfig,
                           skip: set[int], base_seed: int = 0, max_attempts_per_demo: int = 6, on_episode=None,
                           first_demo_index: int = 0, give_up_after: int = 8):
    """`lego_min.sim.demos.collect_toy_demos` for the hand: the same resets (demo_seed), episodes and statistics;
    an attempt is one reset and one scripted grasp, kept when the env's success rule held at its end."""
    from lego_min.sim import recording
    from lego_min.sim.demos import ToyStats, demo_seed, env_kwargs_for, object_pose_matrix, resolved_placement
    from lego_min.sim.objects import ObjectSpec

    spec = ObjectSpec.toy(toy)
    stats = ToyStats(toy.toy_id, toy.n_primitives)
    first_reset = True
    for demo_index in range(first_demo_index, first_demo_index + demos_per_toy):
        episode_id = first_episode_id + demo_index - first_demo_index
        if episode_id in skip:
            continue
        if stats.successes == 0 and stats.attempts >= give_up_after:
            break
        for attempt in range(max_attempts_per_demo):
            seed = demo_seed(base_seed, toy_index, demo_index, attempt)
            env.reset(seed=seed, options={"object": spec} if first_reset else {})
            first_reset = False
            placement = resolved_placement(env)
            t0 = time.perf_counter()
            actions, states, success, held, point = execute_hand_grasp(env, config)
            stats.attempts += 1
            stats.sim_seconds += time.perf_counter() - t0
            if not success[-1]:
                reason = "slipped" if held.any() else "missed"
                stats.failures[reason] = stats.failures.get(reason, 0) + 1
                continue
            stats.successes += 1
            local = np.linalg.inv(object_pose_matrix(env)) @ np.append(point, 1.0)  # the object has moved: approximate
            kwargs = env_kwargs_for(spec, env.unwrapped.scene_config)
            kwargs["embodiment"] = env.unwrapped.body.name
            episode = recording.Episode(
                episode_id=episode_id, toy_id=toy.toy_id, n_primitives=toy.n_primitives, demo_index=demo_index,
                reset_kwargs={"seed": seed, "options": {"placement": placement}}, env_kwargs=kwargs,
                actions=actions, env_states=recording.stack_states(states), success=success,
                info=dict(attempt=attempt, grasp=dict(point_world=point.tolist(), point_object_at_end=local[:3].tolist()),
                          sim_seconds=stats.sim_seconds),
            )
            if on_episode is not None:
                on_episode(episode)
            break
    return stats


__all__ = ["FINGERTIPS_OPEN", "PINCH_POINT", "THUMB_TIP_OPEN", "HandGraspConfig", "collect_hand_toy_demos", "execute_hand_grasp",
           "grasp_point", "grasp_pose", "grasp_yaw", "palm_down", "scripted_hand_actions", "tilted_pinch"]
