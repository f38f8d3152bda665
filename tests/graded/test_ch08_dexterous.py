"""Graded tests for chapter 8 (7b): a body's state and action layout, the floating base, the grasp direction, the
drive torque, and the real hand's commands. Each is checked against hand values and against the library's own."""

import math

import numpy as np
import pytest

from lego_min.sim import embodiment as library
from lego_min.sim.embodiment import INSPIRE_LEFT, PANDA, floating_hand_pose
from lego_min.sim.h12 import SIM_DRIVE_CLOSED, drives_to_unitree as library_drives_to_unitree
from lego_min.sim.hand_demos import grasp_yaw as library_grasp_yaw

# the hand agent's 20 active joints as ManiSkill lists them: the base, the wrist, then the fingers' joints
HAND_JOINTS = [*INSPIRE_LEFT.state_joints[:6], "left_hand_wrist_pitch_joint", "left_hand_wrist_yaw_joint",
               *INSPIRE_LEFT.state_joints[6:], *(f"left_hand_coupled_{i}" for i in range(6))]


@pytest.fixture(scope="module")
def ch(load_chapter):
    return load_chapter(8)


def _bar(length=0.12, width=0.04, height=0.03, yaw=0.0):
    corners = np.array([[x, y, z] for x in (-length / 2, length / 2) for y in (-width / 2, width / 2) for z in (0.0, height)])
    c, s = np.cos(yaw), np.sin(yaw)
    return corners @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + [0.03, -0.02, 0.0]


@pytest.mark.ex8_1
@pytest.mark.points(2)
def test_the_hands_state_is_picked_by_name_from_any_joint_order(ch):
    rng = np.random.default_rng(0)
    for _ in range(5):
        names = list(rng.permutation(HAND_JOINTS))
        qpos = rng.normal(size=len(names))
        state = ch.policy_state(INSPIRE_LEFT, names, qpos)
        assert state.dtype == np.float32 and state.shape == (12,)
        assert np.allclose(state, [qpos[names.index(j)] for j in INSPIRE_LEFT.state_joints], atol=1e-6)
        assert np.allclose(state, library.robot_state(INSPIRE_LEFT, names, qpos))


@pytest.mark.ex8_1
@pytest.mark.points(1)
def test_the_pandas_state_ends_with_the_finger_opening(ch):
    qpos = np.array([0.1, -0.2, 0.3, -1.9, 0.0, 2.1, 0.8, 0.015, 0.02])
    state = ch.policy_state(PANDA, [f"panda_joint{i}" for i in range(1, 8)] + ["finger1", "finger2"], qpos)
    assert state.dtype == np.float32 and state.shape == (8,)
    assert np.allclose(state[:7], qpos[:7]) and state[7] == pytest.approx(0.035)


@pytest.mark.ex8_2
@pytest.mark.points(2)
def test_the_hands_action_follows_the_controllers_order_with_the_wrist_held(ch):
    rng = np.random.default_rng(1)
    controlled = [*INSPIRE_LEFT.action_joints, *INSPIRE_LEFT.held_joints]
    for _ in range(5):
        controller = list(rng.permutation(controlled))
        action = rng.normal(size=12).astype(np.float32)
        sent = ch.env_action(INSPIRE_LEFT, action, controller)
        assert sent.dtype == np.float32 and sent.shape == (14,)
        assert np.allclose(sent, library.env_action(INSPIRE_LEFT, action, controller))
        for name, value in INSPIRE_LEFT.held_joints.items():
            assert sent[controller.index(name)] == value
    panda = np.arange(8, dtype=np.float32)
    assert np.array_equal(ch.env_action(PANDA, panda, []), panda)


@pytest.mark.ex8_2
@pytest.mark.points(1)
def test_an_action_of_the_wrong_width_is_refused_naming_the_body_and_both_counts(ch):
    controller = [*INSPIRE_LEFT.action_joints, *INSPIRE_LEFT.held_joints]
    with pytest.raises(ValueError) as error:
        ch.env_action(INSPIRE_LEFT, np.zeros(8), controller)
    assert "inspire_left" in str(error.value) and "12" in str(error.value) and "8" in str(error.value)
    with pytest.raises(ValueError) as error:
        ch.env_action(PANDA, np.zeros(12), [])
    assert "panda" in str(error.value) and "8" in str(error.value) and "12" in str(error.value)


@pytest.mark.ex8_3
@pytest.mark.points(2)
def test_base_joints_to_hand_pose_and_back(ch):
    rng = np.random.default_rng(2)
    for _ in range(20):
        joints = np.concatenate([rng.uniform(-0.2, 0.2, 3), rng.uniform(-1.4, 1.4, 3)])
        back = ch.floating_base_joints(INSPIRE_LEFT, floating_hand_pose(INSPIRE_LEFT, joints))
        assert np.allclose(back, joints, atol=1e-9)


@pytest.mark.ex8_3
@pytest.mark.points(1)
def test_any_hand_pose_is_reached_with_the_middle_turn_within_a_quarter(ch):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pose = library._pose_matrix((*rng.uniform(-0.3, 0.3, 3), *q))
        joints = ch.floating_base_joints(INSPIRE_LEFT, pose)
        assert -math.pi / 2 <= joints[4] <= math.pi / 2
        assert np.allclose(floating_hand_pose(INSPIRE_LEFT, joints), pose, atol=1e-9)
        assert np.allclose(joints, library.floating_base_joints(INSPIRE_LEFT, pose), atol=1e-9)


@pytest.mark.ex8_4
@pytest.mark.points(2)
def test_the_pinch_line_lies_across_the_bar_and_points_away_from_the_hands_side(ch):
    for bar_yaw in (0.0, 0.5, -1.0, 2.0, 3.0):
        yaw = ch.grasp_yaw(_bar(yaw=bar_yaw))
        assert -math.pi / 2 <= yaw < math.pi / 2
        long_side = np.array([np.cos(bar_yaw), np.sin(bar_yaw)])
        assert abs(long_side @ [np.cos(yaw), np.sin(yaw)]) < 1e-6  # across the bar
    assert ch.grasp_yaw(_bar(yaw=math.pi / 2)) == pytest.approx(0.0, abs=1e-9)  # a bar along y: the line along +x


@pytest.mark.ex8_4
@pytest.mark.points(1)
def test_the_pinch_line_matches_the_librarys_on_random_clouds(ch):
    rng = np.random.default_rng(4)
    for _ in range(10):
        points = rng.normal(size=(50, 3)) * [0.06, 0.02, 0.03] @ np.diag([1.0, 1.0, 1.0])
        turn = rng.uniform(0, 2 * np.pi)
        points = points @ np.array([[np.cos(turn), np.sin(turn), 0], [-np.sin(turn), np.cos(turn), 0], [0, 0, 1]]) + rng.normal(size=3)
        assert ch.grasp_yaw(points) == pytest.approx(library_grasp_yaw(points), abs=1e-9)


@pytest.mark.ex8_5
@pytest.mark.points(2)
def test_drive_torque_is_a_spring_and_damper_cut_off_at_the_limit(ch):
    assert ch.drive_torque(1000.0, 100.0, target=-1.0, position=-0.99, velocity=0.0, force_limit=20.0) == pytest.approx(-10.0)
    assert ch.drive_torque(1000.0, 100.0, target=0.0, position=0.0, velocity=0.05, force_limit=20.0) == pytest.approx(-5.0)
    assert ch.drive_torque(10.0, 2.0, target=0.5, position=0.2, velocity=0.5, force_limit=20.0) == pytest.approx(2.0)
    assert ch.drive_torque(1000.0, 100.0, target=-1.0, position=-0.6, velocity=0.0, force_limit=20.0) == pytest.approx(-20.0)
    assert ch.drive_torque(1000.0, 100.0, target=1.0, position=0.6, velocity=0.0, force_limit=0.1) == pytest.approx(0.1)


@pytest.mark.ex8_5
@pytest.mark.points(1)
def test_maniskills_drive_pushes_a_fingertip_two_hundred_times_harder_than_the_kits(ch):
    pushes = [ch.fingertip_push(ch.drive_torque(1000.0, 100.0, -1.0, -0.6, 0.0, limit), 0.04)
              for limit in (20.0, INSPIRE_LEFT.drive_force_limit)]
    assert pushes[0] == pytest.approx(500.0) and pushes[1] == pytest.approx(2.5)


@pytest.mark.ex8_6
@pytest.mark.points(2)
def test_drive_angles_become_unitrees_open_one_closed_zero_in_its_order(ch):
    assert np.allclose(ch.drives_to_unitree(np.zeros(6)), np.ones(6))
    assert np.allclose(ch.drives_to_unitree(SIM_DRIVE_CLOSED), np.zeros(6))
    half_index = np.array([0.0, 0.0, SIM_DRIVE_CLOSED[2] / 2, 0.0, 0.0, 0.0])
    assert np.allclose(ch.drives_to_unitree(half_index), [1, 1, 1, 0.5, 1, 1])  # Unitree: pinky, ring, middle, index, ...
    thumb_yaw = np.array([SIM_DRIVE_CLOSED[0], 0, 0, 0, 0, 0])
    assert np.allclose(ch.drives_to_unitree(thumb_yaw), [1, 1, 1, 1, 1, 0])  # ... thumb bend, thumb rotation
    rng = np.random.default_rng(5)
    for _ in range(10):
        drives = rng.uniform(0, 1, 6) * np.asarray(SIM_DRIVE_CLOSED)
        assert np.allclose(ch.drives_to_unitree(drives), library_drives_to_unitree(drives))


@pytest.mark.ex8_6
@pytest.mark.points(1)
def test_drive_angles_beyond_the_hands_range_are_clipped_and_a_wrong_count_refused(ch):
    beyond = np.array([0.3, -0.9, -2.0, 0.1, -1.34, -0.2])
    out = ch.drives_to_unitree(beyond)
    assert out.min() >= 0.0 and out.max() <= 1.0 and np.allclose(out, library_drives_to_unitree(beyond))
    with pytest.raises(ValueError):
        ch.drives_to_unitree(np.zeros(5))
