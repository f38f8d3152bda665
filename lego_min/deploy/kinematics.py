"""Forward kinematics of the Franka Panda in plain numpy: joint angles -> the TCP in the robot's base frame.

The safety layer checks every command's TCP against a workspace box *before* it is sent, on a robot
computer that has neither the simulator nor a planner. The parameters are Franka's published modified
Denavit-Hartenberg table (Craig's convention: each link is RotX(alpha) TransX(a) RotZ(theta) TransZ(d)),
then the flange, the hand (turned -45 deg about z) and the TCP between the fingertips, 10.34 cm past the
flange (ManiSkill's `panda_hand_tcp`).
"""

from __future__ import annotations

import numpy as np

from lego_min.errors import UserError

# (a, d, alpha) per joint, metres and radians (Franka Control Interface documentation)
PANDA_DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FLANGE_D = 0.107
TCP_FROM_FLANGE = 0.1034
HAND_ROTATION = -np.pi / 4


def _link(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([
        [ct, -st, 0.0, a],
        [st * ca, ct * ca, -sa, -d * sa],
        [st * sa, ct * sa, ca, d * ca],
        [0.0, 0.0, 0.0, 1.0],
    ])


def panda_tcp_pose(joints) -> np.ndarray:
    """4x4 pose of the TCP in the base frame for 7 joint angles (rad)."""
    joints = np.asarray(joints, dtype=float).reshape(-1)
    if joints.shape != (7,):
        raise UserError(f"the Panda has 7 arm joints, got {joints.shape[0]} values")
    pose = np.eye(4)
    for (a, d, alpha), theta in zip(PANDA_DH, joints):
        pose = pose @ _link(a, d, alpha, theta)
    pose = pose @ _link(0.0, FLANGE_D, 0.0, 0.0) @ _link(0.0, TCP_FROM_FLANGE, 0.0, HAND_ROTATION)
    return pose


def panda_tcp_position(joints) -> np.ndarray:
    """(3,) TCP position in the base frame, metres."""
    return panda_tcp_pose(joints)[:3, 3]
