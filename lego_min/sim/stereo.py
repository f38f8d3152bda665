"""Where the target is, from the two tabletop cameras' masks alone: the triangulated centroid of its silhouettes.

Each fixed camera (lego_min.sim.cameras) is a pinhole looking at a known point: a mask's centroid pixel is a ray
from the camera's eye. The point nearest both rays (the midpoint of their common perpendicular) is where the
object's silhouettes meet: not its centre of mass, but the same function of what the cameras see in training
and in the closed loop, which is what an anchor for relative actions needs. numpy only; the camera model is
checked against ManiSkill's own intrinsics and extrinsics (tests/test_stereo.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lego_min.errors import UserError
from lego_min.sim.cameras import DEFAULT_TABLETOP_CAMERAS, POLICY_CAMERAS

CAMERA_TARGET_HEIGHT = 0.04  # m: the tabletop cameras look at the workspace centre this far above the table (env.py)


@dataclass(frozen=True)
class PinholeCamera:
    """A fixed camera: eye, unit forward / left / up axes (SAPIEN's convention: x forward, y left, z up), the focal
    length in pixels and the square image's side."""

    eye: np.ndarray
    forward: np.ndarray
    left: np.ndarray
    up: np.ndarray
    focal: float
    size: int

    @classmethod
    def looking_at(cls, eye, target, fov: float, size: int) -> "PinholeCamera":
        """sapien_utils.look_at's frame (world z up) and a vertical field of view `fov` (radians)."""
        eye, target = np.asarray(eye, float), np.asarray(target, float)
        forward = (target - eye) / np.linalg.norm(target - eye)
        left = np.cross([0.0, 0.0, 1.0], forward)
        left /= np.linalg.norm(left)
        up = np.cross(forward, left)
        return cls(eye, forward, left, up, (size / 2) / math.tan(fov / 2), int(size))

    def project(self, point) -> np.ndarray:
        """(u, v) pixel coordinates (u right, v down, pixel centres at +0.5) of a world point."""
        d = np.asarray(point, float) - self.eye
        depth = d @ self.forward
        return np.array([self.size / 2 - self.focal * (d @ self.left) / depth,
                         self.size / 2 - self.focal * (d @ self.up) / depth])

    def ray(self, u: float, v: float) -> np.ndarray:
        """The unit direction from the eye through pixel coordinates (u, v)."""
        direction = self.forward + (self.size / 2 - u) / self.focal * self.left + (self.size / 2 - v) / self.focal * self.up
        return direction / np.linalg.norm(direction)


def tabletop_cameras(image_size: int, workspace_center=(0.0, 0.0), names=POLICY_CAMERAS) -> dict[str, PinholeCamera]:
    """The scene's fixed policy cameras as pinholes (the same placement as lego_min.sim.env's sensors)."""
    target = np.array([workspace_center[0], workspace_center[1], CAMERA_TARGET_HEIGHT])
    return {name: PinholeCamera.looking_at(DEFAULT_TABLETOP_CAMERAS[name].eye(target), target,
                                           DEFAULT_TABLETOP_CAMERAS[name].fov, image_size) for name in names}


def mask_centroid(mask) -> np.ndarray | None:
    """(u, v) of a boolean mask's centroid in pixel coordinates, None when the mask is empty."""
    rows, cols = np.nonzero(np.asarray(mask, bool))
    if not len(rows):
        return None
    return np.array([cols.mean() + 0.5, rows.mean() + 0.5])


def triangulate(cameras: dict[str, PinholeCamera], pixels: dict[str, np.ndarray]) -> np.ndarray:
    """The world point nearest the rays through the given pixels (least squares over two or more cameras)."""
    if len(pixels) < 2:
        raise UserError(f"triangulating needs the target in two cameras, got {sorted(pixels)}")
    a, b = np.zeros((3, 3)), np.zeros(3)
    for name, (u, v) in pixels.items():
        camera = cameras[name]
        d = camera.ray(u, v)
        projector = np.eye(3) - np.outer(d, d)  # distance to the ray, squared, is |P (x - eye)|^2
        a += projector
        b += projector @ camera.eye
    return np.linalg.solve(a, b)


def mask_anchor(masks: dict, image_size: int, workspace_center=(0.0, 0.0)) -> np.ndarray | None:
    """The target's triangulated silhouette centroid (world, m) from the policy cameras' masks; None when a camera
    does not see it."""
    cameras = tabletop_cameras(image_size, workspace_center)
    pixels = {name: mask_centroid(masks[name]) for name in cameras if name in masks}
    if len(pixels) < 2 or any(p is None for p in pixels.values()):
        return None
    return triangulate(cameras, pixels)
