"""Graded tests for chapter 2: antipodal test, approach axis, torque arm, pre-grasp, lift success, subsets, grasp candidates."""

import math

import numpy as np
import pytest


@pytest.fixture(scope="module")
def ch(load_chapter):
    return load_chapter(2)


# --- 2.1 antipodal ----------------------------------------------------------------------------------------


@pytest.mark.ex2_1
@pytest.mark.points(2)
def test_antipodal_accepts_opposite_faces_and_respects_the_cone(ch):
    p1, p2 = np.zeros(3), np.array([0.0, 0.04, 0.0])
    assert ch.is_antipodal(p1, [0, -1, 0], p2, [0, 1, 0], 0.3)
    # a normal tilted by 25 deg: inside the cone for mu = 0.5 (26.6 deg), outside for mu = 0.4 (21.8 deg)
    tilt = math.radians(25)
    n1 = [math.sin(tilt), -math.cos(tilt), 0.0]
    assert ch.is_antipodal(p1, n1, p2, [0, 1, 0], 0.5)
    assert not ch.is_antipodal(p1, n1, p2, [0, 1, 0], 0.4)
    # the second contact is tested too, and normals pointing the wrong way never squeeze
    assert not ch.is_antipodal(p1, [0, -1, 0], p2, n1, 0.4)
    assert not ch.is_antipodal(p1, [0, 1, 0], p2, [0, -1, 0], 2.0)
    assert not ch.is_antipodal(p1, [0, -1, 0], p2, [0, -1, 0], 0.5)


@pytest.mark.ex2_1
@pytest.mark.points(1)
def test_antipodal_agrees_with_the_library_on_random_pairs(ch):
    from lego_min.sim.grasps import is_antipodal as reference

    rng = np.random.default_rng(0)
    for _ in range(300):
        p1, p2 = rng.normal(size=3) * 0.03, rng.normal(size=3) * 0.03
        n1, n2 = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
        mu = rng.uniform(0.1, 2.0)
        assert bool(ch.is_antipodal(p1, n1, p2, n2, mu)) == reference(p1, n1, p2, n2, mu)


# --- 2.2 approach ------------------------------------------------------------------------------------------


@pytest.mark.ex2_2
@pytest.mark.points(3)
def test_top_approach_is_perpendicular_downward_and_limited_by_the_cone(ch):
    a = ch.top_approach([1.0, 0.0, 0.0])
    assert np.allclose(a, [0, 0, -1])
    closing = np.array([0.0, math.cos(math.radians(30)), math.sin(math.radians(30))])  # tilted 30 deg
    a = np.asarray(ch.top_approach(closing * 3.0, cone_deg=40.0))  # not normalised on purpose
    assert np.isclose(np.linalg.norm(a), 1) and abs(a @ closing) < 1e-9 and a[2] < 0
    assert math.degrees(math.acos(-a[2])) == pytest.approx(30, abs=1e-6)
    assert ch.top_approach(closing, cone_deg=25.0) is None
    assert ch.top_approach([0, 0, 1.0]) is None


# --- 2.3 torque arm ---------------------------------------------------------------------------------------


@pytest.mark.ex2_3
@pytest.mark.points(3)
def test_torque_arm_is_the_distance_to_the_closing_line(ch):
    assert ch.torque_arm([0.0, 0.5, 0.0], [0, 0, 0], [0, 2.0, 0]) == pytest.approx(0.0, abs=1e-12)
    assert ch.torque_arm([0.03, 0.01, 0.04], [0, 0, 0], [0, 1, 0]) == pytest.approx(0.05)
    assert ch.torque_arm([1.0, 1.0, 0.0], [0, 0, 0], [1, 1, 0]) == pytest.approx(0.0, abs=1e-12)
    assert ch.torque_arm([1.0, 0.0, 0.0], [0, 0, 0], [1, 1, 0]) == pytest.approx(math.sqrt(0.5))


# --- 2.4 grasp candidates -------------------------------------------------------------------------------


@pytest.fixture
def ch_with_reference_tests(ch, monkeypatch):
    """Chapter 2 with exercises 2.1-2.3 answered by reference code, so 2.4 is graded on its own."""
    from lego_min.sim.grasps import is_antipodal

    def top_approach(closing, cone_deg=40.0):
        c = np.asarray(closing, float) / np.linalg.norm(closing)
        a = np.array([0.0, 0.0, -1.0]) + c[2] * c
        if np.linalg.norm(a) < 1e-6:
            return None
        a /= np.linalg.norm(a)
        return a if math.degrees(math.acos(np.clip(-a[2], -1, 1))) <= cone_deg else None

    def torque_arm(center_of_mass, grasp_center, closing):
        c = np.asarray(closing, float) / np.linalg.norm(closing)
        v = np.asarray(center_of_mass, float) - np.asarray(grasp_center, float)
        return float(np.linalg.norm(v - np.dot(v, c) * c))

    monkeypatch.setattr(ch, "is_antipodal", is_antipodal)
    monkeypatch.setattr(ch, "top_approach", top_approach)
    monkeypatch.setattr(ch, "torque_arm", torque_arm)
    return ch


def _box_pairs(size=(0.04, 0.06, 0.03), z0=0.0):
    half = np.asarray(size) / 2
    middle = np.array([0.0, 0.0, z0 + half[2]])
    return middle, [(middle - half[i] * e, -e, middle + half[i] * e, e) for i, e in enumerate(np.eye(3))]


@pytest.mark.ex2_4
@pytest.mark.points(2)
def test_grasp_candidates_keep_the_pairs_a_top_grasp_can_use(ch_with_reference_tests):
    ch = ch_with_reference_tests
    middle, pairs = _box_pairs()
    grasps = ch.grasp_candidates(pairs, middle)
    assert [round(g["width"], 4) for g in grasps] == [0.04, 0.06]  # the vertical pair has no top approach
    for g in grasps:
        assert np.allclose(g["center"], middle) and np.isclose(np.linalg.norm(g["closing"]), 1.0)
        assert np.allclose(g["approach"], [0, 0, -1]) and abs(np.dot(g["approach"], g["closing"])) < 1e-9
        assert g["torque_arm"] == pytest.approx(0.0, abs=1e-12)
    assert ch.grasp_candidates(pairs, middle, max_width=0.05)[0]["width"] == pytest.approx(0.04)
    assert len(ch.grasp_candidates(pairs, middle, max_width=0.05)) == 1  # 6 cm does not fit a 5 cm jaw
    tilted = (pairs[0][0], [-math.cos(0.6), math.sin(0.6), 0.0], pairs[0][2], pairs[0][3])
    assert [g["width"] for g in ch.grasp_candidates([tilted], middle, friction=0.5)] == []  # outside the cone
    assert len(ch.grasp_candidates([tilted], middle, friction=0.8)) == 1


@pytest.mark.ex2_4
@pytest.mark.points(1)
def test_grasp_candidates_respect_the_table_and_rank_by_torque_arm(ch_with_reference_tests):
    ch = ch_with_reference_tests
    # a 1 cm thin plate: its midpoint is 5 mm up, the fingertips would reach 5 mm below the table
    middle, pairs = _box_pairs(size=(0.04, 0.06, 0.01))
    assert ch.grasp_candidates(pairs, middle, finger_depth=0.01) == []
    assert len(ch.grasp_candidates(pairs, middle, finger_depth=0.004)) == 2
    # three parallel pairs across a bar at different heights: the one through the centre of mass comes first
    pairs = [([-0.02, 0.0, z], [-1, 0, 0], [0.02, 0.0, z], [1, 0, 0]) for z in (0.05, 0.03, 0.04)]
    grasps = ch.grasp_candidates(pairs, center_of_mass=[0.0, 0.0, 0.031])
    assert [round(g["center"][2], 3) for g in grasps] == [0.03, 0.04, 0.05]
    assert [g["torque_arm"] for g in grasps] == pytest.approx([0.001, 0.009, 0.019])


# --- 2.5 pre-grasp ----------------------------------------------------------------------------------------


@pytest.mark.ex2_5
@pytest.mark.points(3)
def test_pregrasp_backs_off_along_the_approach_axis(ch):
    from scipy.spatial.transform import Rotation

    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("xyz", [2.9, 0.3, 1.1]).as_matrix()
    pose[:3, 3] = [0.1, -0.05, 0.03]
    before = pose.copy()
    pre = np.asarray(ch.pregrasp_pose(pose, 0.08))
    assert np.array_equal(pose, before), "do not modify the grasp pose in place"
    assert np.allclose(pre[:3, :3], pose[:3, :3]) and np.allclose(pre[3], [0, 0, 0, 1])
    assert np.allclose(pre[:3, 3], pose[:3, 3] - 0.08 * pose[:3, 2])


# --- 2.6 lift success -------------------------------------------------------------------------------------


@pytest.mark.ex2_6
@pytest.mark.points(3)
def test_lift_success_needs_a_held_lift_for_consecutive_steps(ch):
    heights = [0.02, 0.1, 0.25, 0.31, 0.33, 0.34, 0.35, 0.36]
    held = [False, True, True, True, True, True, True, True]
    assert ch.lift_success(heights, held, 0.3)  # five steps above the line and held
    assert ch.lift_success(heights, held, 0.3, hold_steps=3)
    assert not ch.lift_success(heights, held, 0.3, hold_steps=6)
    assert not ch.lift_success(heights, [False] * 8, 0.3)  # knocked or flung up, never held
    assert not ch.lift_success([0.4] * 4 + [0.2] + [0.4] * 4, [True] * 9, 0.3)  # two runs of four are not five
    assert ch.lift_success([0.4] * 4 + [0.2] + [0.4] * 5, [True] * 10, 0.3)
    assert not ch.lift_success([0.3] * 6, [True] * 6, 0.3)  # strictly above
    assert not ch.lift_success([], [], 0.3)
    assert not ch.lift_success([0.4], [True], 0.3, hold_steps=2)


# --- 2.7 subsets ------------------------------------------------------------------------------------------


@pytest.mark.ex2_7
@pytest.mark.points(3)
def test_first_k_per_toy_is_nested_and_keeps_order(ch):
    rng = np.random.default_rng(1)
    # 4 toys x 10 demos, interleaved, each toy's demo indices in a shuffled order
    orders = [rng.permutation(10) for _ in range(4)]
    records = [dict(episode_id=i, toy_id=f"t{i % 4}", demo_index=int(orders[i % 4][i // 4])) for i in range(40)]
    one = ch.first_k_per_toy(records, 1)
    two = ch.first_k_per_toy(records, 2)
    assert len(one) == 4 and len(two) == 8
    assert {r["episode_id"] for r in one} < {r["episode_id"] for r in two}
    assert [r["episode_id"] for r in two] == sorted(r["episode_id"] for r in two)  # input order kept
    for toy in {r["toy_id"] for r in records}:
        smallest = sorted(r["demo_index"] for r in records if r["toy_id"] == toy)[:2]
        assert sorted(r["demo_index"] for r in two if r["toy_id"] == toy) == smallest
    assert len(ch.first_k_per_toy(records, 100)) == 40
