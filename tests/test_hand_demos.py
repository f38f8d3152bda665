"""Issue 23 §2: the scripted hand grasp's geometry (where the hand goes for an object) and the collection's
switch to the hand body."""

import numpy as np
import pytest

from lego_min.errors import UserError
from lego_min.sim.embodiment import INSPIRE_LEFT, floating_base_joints, floating_hand_pose
from lego_min.sim.hand_demos import HandGraspConfig, grasp_point, grasp_pose, grasp_yaw, palm_down


def _bar(length=0.12, width=0.04, height=0.03, yaw=0.0, z0=0.0):
    """The eight corners of a bar on the table, its long side along `yaw`."""
    corners = np.array([[x, y, z] for x in (-length / 2, length / 2) for y in (-width / 2, width / 2) for z in (z0, z0 + height)])
    c, s = np.cos(yaw), np.sin(yaw)
    return corners @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])


def test_palm_down_is_a_rotation_with_the_palm_facing_the_table():
    for yaw in (-1.2, 0.0, 0.7):
        rotation = palm_down(yaw)
        assert np.allclose(rotation.T @ rotation, np.eye(3)) and np.linalg.det(rotation) == pytest.approx(1.0)
        assert np.allclose(rotation[:, 2], [0, 0, 1])  # the base frame's +z (away from the palm) points up
        assert np.allclose(rotation[:, 1], [np.cos(yaw), np.sin(yaw), 0])  # the fingers point along yaw


def test_the_fingers_close_across_the_short_side():
    for bar_yaw in (0.0, 0.5, -1.0):
        fingers = grasp_yaw(_bar(yaw=bar_yaw))
        long_side = np.array([np.cos(bar_yaw), np.sin(bar_yaw)])
        assert abs(np.dot(long_side, [np.cos(fingers), np.sin(fingers)])) < 1e-6  # across the bar
        assert -np.pi / 2 <= fingers < np.pi / 2  # pointing away from the robot's side


def test_the_pinch_point_lands_on_the_object_and_the_palm_above_it():
    config = HandGraspConfig()
    low = _bar()
    com = low.mean(0)
    assert np.allclose(grasp_point(low, com, config), com)  # a low bar: at its centre of mass
    tall = _bar(0.05, 0.05, 0.2)
    point = grasp_point(tall, tall.mean(0), config)
    assert point[2] > tall.mean(0)[2] and point[2] == pytest.approx(0.2 + config.palm_clearance + config.pinch_point[2])
    pose = grasp_pose(low, com, config)
    assert np.allclose(pose[:3, :3] @ np.asarray(config.pinch_point) + pose[:3, 3], com)
    # the floating base reaches that pose, and its turns stay away from the Euler angles' singular middle value
    joints = floating_base_joints(INSPIRE_LEFT, pose)
    assert np.allclose(floating_hand_pose(INSPIRE_LEFT, joints), pose) and abs(joints[4]) < 1.0


def test_collecting_hand_demos_refuses_the_pandas_grasp_options(tmp_path):
    from lego_min.sim.collect import CollectConfig, collect_demos

    with pytest.raises(UserError, match="scripted hand grasps"):
        collect_demos(CollectConfig(out=tmp_path / "demos", toys="1", embodiment="inspire_left", grasp_choice="best"))
    with pytest.raises(UserError, match="unknown embodiment"):
        collect_demos(CollectConfig(out=tmp_path / "demos", toys="1", embodiment="shadow_hand"))
    assert not (tmp_path / "demos").exists()  # refused before anything was written


@pytest.mark.sim
def test_a_scripted_hand_attempt_is_recorded_like_a_demo():
    """One reset and one scripted grasp of the default block: 12-number absolute actions that start where the hand is,
    one env state more than actions, and an attempt the statistics count whatever its outcome."""
    from lego_min.sim.demos import make_planning_env
    from lego_min.sim.env import default_object
    from lego_min.sim.hand_demos import collect_hand_toy_demos, execute_hand_grasp

    env = make_planning_env("inspire_left")
    try:
        env.reset(seed=0, options={"object": default_object()})
        home = floating_base_joints(INSPIRE_LEFT, env.unwrapped.hand_pose.sp.to_transformation_matrix())
        actions, states, success, held, point = execute_hand_grasp(env, HandGraspConfig())
        assert actions.shape == (len(success), 12) and len(states) == len(actions) + 1 and len(held) == len(actions)
        assert np.abs(actions[0, :6] - home).max() < 0.2  # the reach starts at the hand, no jump
        assert np.allclose(actions[-1, 6:], HandGraspConfig().closed)  # it ends closed, lifted
        episodes = []
        from lego_min.toys import Toy

        toy = Toy.from_dict(default_object().toy_dict)
        stats = collect_hand_toy_demos(env, toy, 0, 1, 0, HandGraspConfig(), set(), max_attempts_per_demo=1,
                                       on_episode=episodes.append)
        assert stats.attempts == 1 and stats.successes == len(episodes) <= 1
        assert stats.successes or sum(stats.failures.values()) == 1  # a failed attempt names its reason
        for episode in episodes:
            assert episode.env_kwargs["embodiment"] == "inspire_left" and episode.actions.shape[1] == 12
    finally:
        env.close()
