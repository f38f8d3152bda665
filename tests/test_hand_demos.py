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
