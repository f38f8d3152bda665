"""Issue 23 §2: the scripted hand grasp's geometry (where the hand goes for an object) and the collection's
switch to the hand body."""

import numpy as np
import pytest

from lego_min.errors import UserError
from lego_min.sim.embodiment import INSPIRE_LEFT, floating_base_joints, floating_hand_pose
from lego_min.sim.hand_demos import (FINGERTIPS_OPEN, THUMB_TIP_OPEN, HandGraspConfig, grasp_point, grasp_pose, grasp_yaw,
                                     palm_down)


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


def test_the_tilted_pinch_closes_level_across_the_object_with_the_hand_above():
    config = HandGraspConfig()
    low = _bar(yaw=0.5)
    com = low.mean(0)
    assert np.allclose(grasp_point(low, com, config), com)  # a low bar: at its centre of mass
    tall = _bar(0.05, 0.05, 0.2)
    assert grasp_point(tall, tall.mean(0), config)[2] == pytest.approx(0.2 - config.below_top)  # the knuckles clear its top
    flat = _bar(0.1, 0.05, 0.01)
    assert grasp_point(flat, flat.mean(0), config)[2] == config.lowest  # the open fingertips clear the table
    pose = grasp_pose(low, com, config)
    assert np.allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3)) and np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    thumb, fingers, pinch = (pose[:3, :3] @ np.asarray(p) + pose[:3, 3] for p in (THUMB_TIP_OPEN, FINGERTIPS_OPEN, config.pinch_point))
    line = fingers - thumb
    assert abs(line[2]) < 0.004 and np.linalg.norm(line) > 0.1  # open, the tips stand level, more than 10 cm apart
    short_axis = np.array([-np.sin(0.5), np.cos(0.5)])
    assert abs(abs(line[:2] @ short_axis) / np.linalg.norm(line[:2]) - 1) < 1e-3  # ... across the bar's short side
    # the pinch point `shift` short of the centre along the line (to 0.5 mm: the tips differ by 3 mm across the hand)
    assert np.linalg.norm(pinch + config.shift * line / np.linalg.norm(line) - com) < 5e-4
    assert pose[2, 3] > com[2] + 0.1  # the hand base well above the object
    # the floating base reaches that pose
    joints = floating_base_joints(INSPIRE_LEFT, pose)
    assert np.allclose(floating_hand_pose(INSPIRE_LEFT, joints), pose)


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


def test_the_part_pinch_takes_the_narrow_part_nearest_the_centre_of_mass():
    import sys

    from lego_min.paths import REPO_ROOT

    sys.path.insert(0, str(REPO_ROOT / "benchmarks"))
    from hand_grasp_families import pinched_part  # the benchmark's measured, not adopted, variant of the pinch

    def block(center, size):
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) / 2
        return np.asarray(center) + corners * np.asarray(size)

    wide = block((0.0, 0.0, 0.03), (0.12, 0.10, 0.06))  # 10 cm across its short axis: too wide for the pinch
    near, far = block((0.05, 0.0, 0.02), (0.03, 0.08, 0.04)), block((0.2, 0.0, 0.02), (0.03, 0.08, 0.04))
    points, centre = pinched_part([wide, far, near], np.array([0.0, 0.0, 0.03]))
    assert points is near and np.allclose(centre, (0.05, 0.0, 0.02))
    points, _ = pinched_part([wide], np.zeros(3))  # nothing narrow enough: the nearest part all the same
    assert points is wide
