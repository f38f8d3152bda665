"""What the fixed cameras' depth says the target is: a world-frame point cloud and a surface to grasp.

The classical alternative to a learned policy (issue 42: the depth-grasp baseline) sees the object only
through the cameras. Each camera's masked depth pixels are lifted to the world with its intrinsics and pose
(OpenCV convention, as ManiSkill's `intrinsic_cv` and `extrinsic_cv`), the table plane is dropped, and the
two clouds are merged. The grasp sampler and the rule cast rays on a mesh, so the cloud becomes a 2.5-D
surface: a height map on a grid (the highest point in each cell), extruded down to the table and closed
below. What the cameras do not see (an overhang, the far side of a tall object) is filled as if it were
solid to the table: the sampler's usual guess for a single view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage

from lego_min.errors import UserError


@dataclass
class CloudConfig:
    """How the cloud is cleaned and turned into a surface."""

    table_clearance: float = 0.003  # m: points this close to the table plane are the table (a box mask's background)
    spacing: float = 0.004  # m: the height map's cells (about the cameras' pixel at the workspace: 3 mm)
    fill_gaps: int = 1  # cells: holes this narrow between seen cells are filled (wider ones, a ring's, stay open)
    min_points: int = 20  # fewer points than this is no object


def lift_pixels(depth_m: np.ndarray, mask: np.ndarray, intrinsic_cv: np.ndarray, extrinsic_cv: np.ndarray) -> np.ndarray:
    """World points (N, 3) of the pixels where `mask` holds and the depth (H, W, metres along the optical axis) is
    valid. `intrinsic_cv` (3, 3) and `extrinsic_cv` (3, 4) (world to camera) in OpenCV's convention: x right, y
    down, z forward, the pixel (u, v) covering [u, u + 1) x [v, v + 1)."""
    rows, cols = np.nonzero(np.asarray(mask, bool) & (np.asarray(depth_m) > 0))
    z = np.asarray(depth_m, float)[rows, cols]
    k = np.asarray(intrinsic_cv, float)
    camera = np.stack([(cols + 0.5 - k[0, 2]) * z / k[0, 0], (rows + 0.5 - k[1, 2]) * z / k[1, 1], z], axis=1)
    rotation, translation = np.asarray(extrinsic_cv, float)[:3, :3], np.asarray(extrinsic_cv, float)[:3, 3]
    return (camera - translation) @ rotation  # x_world = R^T (x_camera - t)


def target_cloud(views: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], table_z: float = 0.0,
                 config: CloudConfig = CloudConfig()) -> np.ndarray:
    """The target's merged world cloud from several views (depth_m, mask, intrinsic_cv, extrinsic_cv), the table
    plane removed."""
    points = np.concatenate([lift_pixels(*view) for view in views]) if views else np.zeros((0, 3))
    return points[points[:, 2] > table_z + config.table_clearance]


@dataclass
class ExtrudedSurface:
    """The height map of a cloud extruded to the table: the mesh the grasp tools read, and its volume's centroid."""

    mesh: trimesh.Trimesh
    center_of_mass: np.ndarray  # (3,) of the extruded volume, uniform density
    cells: int  # occupied cells of the height map


def extruded_surface(points: np.ndarray, table_z: float = 0.0, config: CloudConfig = CloudConfig()) -> ExtrudedSurface:
    """A closed 2.5-D mesh of `points` (N, 3): the top of each `spacing` cell at the highest point in it, the sides
    falling to the table within one cell, a bottom just under the table plane."""
    points = np.asarray(points, float)
    if len(points) < config.min_points:
        raise UserError(f"the target's cloud has {len(points)} points (fewer than {config.min_points}): the cameras "
                        "see too little of it (is it masked? is it on the table?)")
    s = config.spacing
    origin = points[:, :2].min(axis=0) - 2 * s  # two empty cells around: the sides fall to the table inside the grid
    index = np.floor((points[:, :2] - origin) / s).astype(int)
    shape = tuple(index.max(axis=0) + 3)
    top = np.full(shape, -np.inf)
    np.maximum.at(top, (index[:, 0], index[:, 1]), points[:, 2])
    seen = np.isfinite(top)
    if config.fill_gaps:
        structure = np.ones((2 * config.fill_gaps + 1,) * 2, bool)
        filled = ndimage.binary_closing(seen, structure) & ~seen
        neighbour = ndimage.grey_dilation(np.where(seen, top, -np.inf), footprint=structure)
        top[filled] = neighbour[filled]
        seen |= filled & np.isfinite(top)
    height = np.where(seen, top, table_z)

    # vertices at the cell centres; a grid square becomes two triangles when one of its corners is seen, split
    # along a diagonal through a seen corner so that no triangle lies flat on the table
    nx, ny = shape
    vid = np.arange(nx * ny).reshape(nx, ny)
    xy = origin + (np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1).reshape(-1, 2) + 0.5) * s
    top_vertices = np.column_stack([xy, height.reshape(-1)])
    a, b, c, d = vid[:-1, :-1], vid[1:, :-1], vid[1:, 1:], vid[:-1, 1:]  # counter-clockwise seen from above
    sa, sb, sc, sd = seen[:-1, :-1], seen[1:, :-1], seen[1:, 1:], seen[:-1, 1:]
    used = (sa | sb | sc | sd).reshape(-1)
    through_bd = ((sb | sd) & ~sa & ~sc).reshape(-1)  # the seen corners lie on the b-d diagonal only
    a, b, c, d = (v.reshape(-1)[used] for v in (a, b, c, d))
    split_bd = through_bd[used]
    faces = np.concatenate([
        np.where(split_bd[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1)),
        np.where(split_bd[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1)),
    ])
    # the bottom: the same triangles just under the table, facing down, joined to the top along its rim
    n = len(top_vertices)
    bottom_vertices = np.column_stack([xy, np.full(n, table_z - 0.001)])
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    unique, counts = np.unique(np.sort(edges, axis=1), axis=0, return_counts=True)
    rim = {tuple(e) for e in unique[counts == 1]}
    rim_edges = np.array([e for e in edges if tuple(sorted(e)) in rim]).reshape(-1, 2)  # in the top's own orientation
    p, q = rim_edges[:, 0], rim_edges[:, 1]
    skirt = np.concatenate([np.stack([q, p, p + n], 1), np.stack([q, p + n, q + n], 1)])
    mesh = trimesh.Trimesh(np.concatenate([top_vertices, bottom_vertices]),
                           np.concatenate([faces, faces[:, ::-1] + n, skirt]), process=True)

    cell_xy = origin + (np.argwhere(seen) + 0.5) * s
    column = height[seen] - table_z
    center = np.concatenate([(cell_xy * column[:, None]).sum(0) / column.sum(),
                             [table_z + (column ** 2 / 2).sum() / column.sum()]])
    return ExtrudedSurface(mesh=mesh, center_of_mass=center, cells=int(seen.sum()))
