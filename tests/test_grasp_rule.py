"""The rule's grasp (lego_min.sim.grasp_rule): no generator in it, where it closes, and what it does when nothing
top-down fits. Meshes only, no simulator."""

import numpy as np
import pytest
import trimesh

from lego_min.sim.demos import ordered_candidates
from lego_min.sim.grasp_rule import RuleConfig, footprint, rule_grasps
from lego_min.sim.grasps import GraspConfig


def _on_table(mesh: trimesh.Trimesh, x=0.0, y=0.0, yaw=0.0) -> trimesh.Trimesh:
    mesh = mesh.copy()
    mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
    mesh.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    mesh.apply_translation([x, y, 0])
    return mesh


def _ring(outer=0.12, wall=0.015, height=0.02) -> trimesh.Trimesh:
    return _on_table(trimesh.creation.annulus(r_min=outer / 2 - wall, r_max=outer / 2, height=height, sections=32))


def _choice(mesh, **kw):
    return rule_grasps(mesh, mesh.center_mass, **kw)[0]


def test_the_rule_draws_nothing_the_same_object_gets_the_same_grasp():
    box = _on_table(trimesh.creation.box([0.03, 0.08, 0.05]))
    first = rule_grasps(box, box.center_mass)
    np.random.seed(123)  # nothing global either
    again = ordered_candidates("rule", box, box.center_mass, rng=np.random.default_rng(99), seed=7)
    assert len(first) == len(again) > 0
    for a, b in zip(first, again):
        assert np.allclose(a.center, b.center) and np.allclose(a.closing, b.closing)


def test_a_box_is_closed_top_down_across_its_short_side_near_its_centre():
    box = _on_table(trimesh.creation.box([0.03, 0.08, 0.05]), yaw=0.6)
    grasp = _choice(box)
    short_side = np.array([np.cos(0.6), np.sin(0.6), 0.0])
    assert np.allclose(grasp.approach, [0, 0, -1])
    assert abs(np.dot(grasp.closing, short_side)) > 0.99
    assert np.linalg.norm(grasp.center[:2] - box.center_mass[:2]) < 0.004
    assert grasp.width == pytest.approx(0.03, abs=1e-3)
    assert 0.05 - 0.045 < grasp.center[2] < 0.05  # below the top, the fingertips above the table
    assert grasp.terms["fallback"] is False


def test_the_grasp_moves_with_the_object():
    mesh = _on_table(trimesh.creation.box([0.03, 0.08, 0.05]), yaw=0.3)
    here = _choice(mesh)
    moved = _choice(_on_table(trimesh.creation.box([0.03, 0.08, 0.05]), x=0.05, y=-0.02, yaw=0.3))
    assert np.allclose(moved.center - here.center, [0.05, -0.02, 0.0], atol=1.5e-3)
    assert abs(np.dot(moved.closing, here.closing)) > 0.999


def test_a_ring_is_held_by_the_wall_nearest_the_robot_closing_across_the_wall():
    ring = _ring()
    grasp = _choice(ring)
    radial = grasp.center[:2] / np.linalg.norm(grasp.center[:2])
    assert np.linalg.norm(grasp.center[:2]) == pytest.approx(0.06 - 0.0075, abs=0.004)  # in the wall
    assert radial[0] < -0.9  # the robot stands at -x
    assert abs(np.dot(grasp.closing[:2], radial)) > 0.85  # across the wall (within the 22.5 degree steps), not along it
    for yaw in (0.4, 1.3, 2.9):  # the ring looks the same turned: the same grasp in the world
        turned = _choice(_on_table(trimesh.creation.annulus(r_min=0.045, r_max=0.06, height=0.02, sections=32), yaw=yaw))
        assert np.linalg.norm(turned.center - grasp.center) < 0.01


def test_a_round_object_keeps_the_rest_pose_wrist():
    cylinder = _on_table(trimesh.creation.cylinder(radius=0.025, height=0.06, sections=32))
    grasp = _choice(cylinder)
    assert abs(grasp.closing[1]) > 0.99 and grasp.closing[1] < 0  # world -y: the rest pose's closing axis


def test_nothing_top_down_falls_back_to_the_sampler_ranked_by_the_same_cost():
    wide = _on_table(trimesh.creation.box([0.1, 0.1, 0.04]))  # wider than the jaw every way
    assert rule_grasps(wide, wide.center_mass) == []
    bar = _on_table(trimesh.creation.box([0.2, 0.03, 0.004]))  # too low to close on top-down
    grasps = rule_grasps(bar, bar.center_mass, config=GraspConfig(approach_cone_deg=40))
    assert all(g.terms["fallback"] for g in grasps)
    costs = [g.terms["cost"] for g in grasps]
    assert costs == sorted(costs)


def test_the_footprint_grid_turns_with_the_object():
    box = trimesh.creation.box([0.02, 0.06, 0.01])
    a = footprint(trimesh.sample.sample_surface(_on_table(box), 4000, seed=0)[0], 0.005)
    b = footprint(trimesh.sample.sample_surface(_on_table(box, yaw=0.7), 4000, seed=0)[0], 0.005)
    assert a.anisotropy == pytest.approx(b.anisotropy, abs=0.05) and a.anisotropy > 0.5
    assert abs(len(a.cells) - len(b.cells)) <= 0.1 * len(a.cells)
    assert abs(np.dot(b.short_axis, [np.cos(0.7), np.sin(0.7)])) > 0.999


def test_an_unknown_choice_is_named():
    box = _on_table(trimesh.creation.box([0.03, 0.03, 0.03]))
    with pytest.raises(ValueError, match="grasp choice 'nearest'"):
        ordered_candidates("nearest", box, box.center_mass)
    assert RuleConfig().n_yaws == 8
