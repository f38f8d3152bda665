"""Scripted grasps for the dexterous hand (chapter 7b): one pick of a toy with the Inspire hand, recorded as a demo.

The Panda's demos plan antipodal pinches for a parallel jaw (`lego_min.sim.demos`). A five-fingered hand grasps
differently: palm down over the object, its fingers across the footprint's short axis, the thumb turned into
opposition behind the object and the fingers hooking it from the front. Where the thumb's and the fingertips'
paths cross as the drives close (`benchmarks/hand_geometry.py`: 7 cm below the palm, 12 to 15 cm along it) is the
pinch point; the hand is lowered until the pinch point sits at the object's grasp point, then the closing synergy
moves the fingers and the thumb's pitch together, and the hand lifts slowly.

The thumb starts part-pitched: unpitched, it reaches 10 cm below the palm and meets the table before the pinch
point reaches a small object. The grasp point is the centre of mass, raised for tall objects so that the palm
stays above the object's top.

Every action is absolute, as the policy predicts them: the floating base's 6 joints that put the hand at its pose
(`lego_min.sim.embodiment.floating_base_joints`) and the 6 drive targets.

Status (issue 23 §2, open): this grasp does not lift yet. Over a grid of 162 settings of its parameters on four
primitives (`benchmarks/hand_grasp_search.py`, `results/hand/grasp-search.json`) it lifted 1 of 1,296 trials: with
the thumb as a wall 10-12 cm along the palm and the fingertips' arc reaching back only to 13 cm at the object's
mid-height, a 4-5 cm object has no room between them; the fingers press its top and tilt it. Three more families,
measured by `benchmarks/hand_grasp_families.py` and not used here, do no better on the toys: the hand on its side
with the thumb as a peg lifts a 4 cm cube (9 of 32) but only 3 of 80 course-toy trials (1 of 80 when placed per
object), and a random search over the hand's pose and synergy lifts 3 of 328 trials (`results/hand/README.md`).
The collection, recording and replay around it are the hand's (`lego-min collect --embodiment inspire_left`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from lego_min.sim.embodiment import floating_base_joints


@dataclass
class HandGraspConfig:
    """How one scripted hand grasp is placed and executed (hand base frame: x across the fingers, y along them,
    the palm facing -z)."""

    pinch_point: tuple[float, float, float] = (0.015, 0.15, -0.06)  # m: where the object's grasp point goes
    preshape: tuple[float, ...] = (-1.3, -0.2, 0.0, 0.0, 0.0, 0.0)  # thumb yaw, thumb pitch, index, middle, ring, pinky
    closed: tuple[float, ...] = (-1.3, -0.45, -1.0, -1.0, -1.0, -1.0)
    palm_clearance: float = 0.005  # the palm stays this far above the object's top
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
    """The fingers' direction: across the footprint's short axis (so the hand closes along it), the sign chosen so
    that the fingers point away from the robot's side (+x) as far as possible."""
    from lego_min.sim.grasps import footprint_axes

    short_axis, _ = footprint_axes(points)
    yaw = math.atan2(short_axis[1], short_axis[0])
    return (yaw + math.pi / 2) % math.pi - math.pi / 2  # in [-pi/2, pi/2): the fingers have +x in them


def grasp_point(points: np.ndarray, center_of_mass: np.ndarray, config: HandGraspConfig) -> np.ndarray:
    """The centre of mass, raised where the object is so tall that the palm would meet its top."""
    top = float(points[:, 2].max())
    lowest = top + config.palm_clearance + config.pinch_point[2]  # the pinch point sits 6 cm under the palm
    return np.array([center_of_mass[0], center_of_mass[1], max(float(center_of_mass[2]), lowest)])


def grasp_pose(points: np.ndarray, center_of_mass: np.ndarray, config: HandGraspConfig) -> np.ndarray:
    """4x4 world pose of the hand base that puts the pinch point at the object's grasp point."""
    rotation = palm_down(grasp_yaw(points))
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = grasp_point(points, center_of_mass, config) - rotation @ np.asarray(config.pinch_point)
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
    top[2, 3] += config.lift_to - (pose[2, 3] + config.pinch_point[2])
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


__all__ = ["HandGraspConfig", "collect_hand_toy_demos", "execute_hand_grasp", "grasp_point", "grasp_pose", "grasp_yaw", "palm_down", "scripted_hand_actions"]
