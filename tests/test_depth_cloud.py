"""The depth-grasp baseline's view of the target (lego_min.sim.depth_cloud): pixels lifted to the world, the table
dropped, the cloud turned into a surface the grasp rule can close on. Depth images are rendered here by ray
casting a mesh through a pinhole camera, so every expected value is known exactly; no simulator."""

import numpy as np
import pytest
import trimesh

from lego_min.errors import UserError
from lego_min.sim.depth_cloud import CloudConfig, extruded_surface, lift_pixels, target_cloud
from lego_min.sim.grasp_rule import rule_grasps
from lego_min.sim.grasps import first_hits


def _camera(eye, target=(0.0, 0.0, 0.02), size=96, fov_deg=38.0):
    """OpenCV intrinsics (3, 3) and world-to-camera extrinsics (3, 4) of a camera at `eye` looking at `target`."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])  # rows: the camera's x, y, z in the world
    focal = size / 2 / np.tan(np.radians(fov_deg) / 2)
    intrinsic = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1.0]])
    return intrinsic, np.column_stack([rotation, -rotation @ eye]), size


def _render(mesh, intrinsic, extrinsic, size):
    """(depth in metres along the optical axis, 0 where the ray misses; the mask of the hits)."""
    rotation, translation = extrinsic[:, :3], extrinsic[:, 3]
    eye = -rotation.T @ translation
    v, u = np.mgrid[0:size, 0:size]
    rays_cam = np.stack([(u.ravel() + 0.5 - intrinsic[0, 2]) / intrinsic[0, 0],
                         (v.ravel() + 0.5 - intrinsic[1, 2]) / intrinsic[1, 1], np.ones(size * size)], axis=1)
    directions = rays_cam @ rotation  # camera to world
    norms = np.linalg.norm(directions, axis=1, keepdims=True)
    distance, face = first_hits(np.repeat(eye[None], len(directions), 0), directions / norms, mesh)
    depth = np.where(face >= 0, distance / norms[:, 0], 0.0).reshape(size, size)  # z = distance x cos(angle)
    return depth, depth > 0


def _views(mesh, eyes=((-0.45, -0.35, 0.4), (-0.45, 0.35, 0.4))):
    return [(*_render(mesh, *_camera(eye)[:2], _camera(eye)[2]), *_camera(eye)[:2]) for eye in eyes]


def _on_table(mesh):
    mesh = mesh.copy()
    mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
    return mesh


def test_lifted_pixels_lie_on_the_surface_the_camera_saw():
    box = _on_table(trimesh.creation.box([0.04, 0.06, 0.05]))
    intrinsic, extrinsic, size = _camera((-0.5, 0.2, 0.45))
    depth, mask = _render(box, intrinsic, extrinsic, size)
    points = lift_pixels(depth, mask, intrinsic, extrinsic)
    assert len(points) == mask.sum() > 100
    # every point of a box's surface has one coordinate on a face: the largest scaled offset is exactly 1
    scaled = np.abs(points - [0, 0, 0.025]) / [0.02, 0.03, 0.025]
    assert np.allclose(scaled.max(axis=1), 1.0, atol=1e-6)
    # a pixel off the mask, or with no depth, gives no point
    assert len(lift_pixels(depth, np.zeros_like(mask), intrinsic, extrinsic)) == 0


def test_the_table_is_dropped_and_the_views_merged():
    box = _on_table(trimesh.creation.box([0.04, 0.06, 0.05]))
    table = trimesh.creation.box([0.3, 0.3, 0.002])
    table.apply_translation([0, 0, -0.001])  # its top at z = 0, the box standing on it
    scene = trimesh.util.concatenate([box, table])
    views = [(depth, np.ones_like(mask), k, e) for depth, mask, k, e in _views(scene)]  # a box prompt: table inside
    cloud = target_cloud(views, table_z=0.0)
    assert len(cloud) > 200 and cloud[:, 2].min() > 0.003 - 1e-9
    scaled = np.abs(cloud - [0, 0, 0.025]) / [0.02, 0.03, 0.025]
    assert np.allclose(scaled.max(axis=1), 1.0, atol=1e-6)  # nothing but the box is left
    # both cameras saw a side the other did not: the merged cloud covers both long sides of the box
    assert cloud[:, 1].min() < -0.029 and cloud[:, 1].max() > 0.029


def test_a_box_seen_by_two_cameras_becomes_a_closed_block_with_its_centre():
    box = _on_table(trimesh.creation.box([0.04, 0.06, 0.05]))
    surface = extruded_surface(target_cloud(_views(box)))
    (x0, y0, z0), (x1, y1, z1) = surface.mesh.bounds
    spacing = CloudConfig().spacing
    assert z1 == pytest.approx(0.05, abs=1e-6) and z0 == pytest.approx(-0.001)
    assert abs(x1 - x0 - 0.04) <= 2 * spacing + 1e-9 and abs(y1 - y0 - 0.06) <= 2 * spacing + 1e-9
    # where the fingers close (half way up) the block is the box's width to within a cell: its sides fall to the
    # table across one cell
    inward = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    distance, _ = first_hits(np.array([[0.0, -0.2, 0.025], [0.0, 0.2, 0.025]]), inward, surface.mesh)
    assert abs((0.4 - distance.sum()) - 0.06) < spacing
    assert surface.mesh.is_watertight
    assert np.allclose(surface.center_of_mass, [0, 0, 0.025], atol=0.004)
    # the rule closes on it as on the true box: top-down, across the short side, near the centre
    grasp = rule_grasps(surface.mesh, surface.center_of_mass)[0]
    assert abs(grasp.closing[0]) > 0.95 and np.linalg.norm(grasp.center[:2]) < 0.01


def test_a_ring_keeps_its_hole_and_is_held_by_its_wall():
    ring = _on_table(trimesh.creation.annulus(r_min=0.045, r_max=0.06, height=0.025, sections=48))
    surface = extruded_surface(target_cloud(_views(ring)))
    down = np.array([[0.0, 0.0, -1.0]])
    hole, _ = first_hits(np.array([[0.0, 0.0, 0.2]]), down, surface.mesh)
    wall, _ = first_hits(np.array([[0.0, -0.0525, 0.2]]), down, surface.mesh)
    assert not np.isfinite(hole[0])  # nothing in the hole: the cameras saw the table there
    assert surface.mesh.is_watertight  # the inner rim falls to the bottom as the outer one does
    assert wall[0] == pytest.approx(0.2 - 0.025, abs=0.003)
    grasp = rule_grasps(surface.mesh, surface.center_of_mass)[0]
    assert 0.045 - 0.006 < np.linalg.norm(grasp.center[:2]) < 0.06 + 0.006  # on the wall, not in the hole


def test_too_little_of_the_target_is_a_clear_error():
    with pytest.raises(UserError, match="cameras see too little"):
        extruded_surface(np.zeros((5, 3)) + [0, 0, 0.02])
