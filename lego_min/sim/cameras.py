"""The three cameras of the LEGO scene: two fixed tabletop cameras and one on the wrist.

As in DROID (the paper's real set-up), two cameras stand to the left and right of the robot and look at the
workspace; a third rides on the hand. The robot's base is at x = -0.615 looking along +x, so its left is +y.
Only "left" and "right" feed the policy (paper, App. "Training details"); "wrist" is recorded too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lego_min.errors import UserError

POLICY_CAMERAS: tuple[str, ...] = ("left", "right")
ALL_CAMERAS: tuple[str, ...] = ("left", "right", "wrist")


@dataclass(frozen=True)
class TabletopCamera:
    """A fixed camera looking at `target`, placed on a sphere around it (angles in radians)."""

    azimuth: float  # around z from +x (the robot looks along +x); positive is the robot's left
    elevation: float  # above the table plane
    distance: float  # metres from the target
    fov: float = math.radians(38)  # vertical field of view; small-ish so a 5-10 cm object covers several patches

    def eye(self, target) -> np.ndarray:
        c = math.cos(self.elevation)
        direction = np.array([c * math.cos(self.azimuth), c * math.sin(self.azimuth), math.sin(self.elevation)])
        return np.asarray(target, dtype=float) + self.distance * direction


# Beside and slightly in front of the robot's base (azimuth +-120 deg), like DROID's two ZED cameras.
DEFAULT_TABLETOP_CAMERAS: dict[str, TabletopCamera] = {
    "left": TabletopCamera(azimuth=math.radians(120), elevation=math.radians(40), distance=0.6),
    "right": TabletopCamera(azimuth=math.radians(-120), elevation=math.radians(40), distance=0.6),
}

# The wrist camera sits where the Panda's RealSense mount is (panda_v3.urdf: camera_link relative to panda_hand)
# and looks along the hand's +z, between the fingers.
WRIST_MOUNT_XYZ = (0.035 + 0.0115, -0.02, 0.036)  # hand frame: the mount's offset, then the camera's own offset
WRIST_FOV = math.radians(70)


def wrist_mount_pose():
    """Pose of the wrist camera in the panda_hand frame (SAPIEN camera convention: x forward, z up)."""
    import sapien
    from transforms3d.euler import euler2quat

    # rpy = (0, -pi/2, pi) is the RealSense joint of panda_v3.urdf: it turns the camera's forward (x) onto the hand's z.
    return sapien.Pose(p=list(WRIST_MOUNT_XYZ), q=euler2quat(0.0, -math.pi / 2, math.pi))


def camera_configs(
    cameras, image_size: int, target, hand_link=None, tabletop=None, shader: str = "minimal"
) -> list:
    """ManiSkill CameraConfigs for the named cameras; `hand_link` is the link the wrist camera is mounted on."""
    from mani_skill.sensors.camera import CameraConfig
    from mani_skill.utils import sapien_utils

    tabletop = DEFAULT_TABLETOP_CAMERAS if tabletop is None else tabletop
    configs = []
    for name in cameras:
        if name in tabletop:
            cam = tabletop[name]
            pose = sapien_utils.look_at(eye=cam.eye(target).tolist(), target=list(target))
            configs.append(CameraConfig(name, pose, image_size, image_size, cam.fov, 0.01, 10, shader_pack=shader))
        elif name == "wrist":
            if hand_link is None:
                raise UserError("the wrist camera needs the robot's hand link to mount on")
            configs.append(
                CameraConfig(
                    "wrist", wrist_mount_pose(), image_size, image_size, WRIST_FOV, 0.01, 10, mount=hand_link, shader_pack=shader
                )
            )
        else:
            raise UserError(f"unknown camera {name!r}; choose from {sorted(set(tabletop) | {'wrist'})}")
    return configs
