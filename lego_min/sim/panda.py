"""The Franka Panda in plain numpy: its rest pose, its finger opening, and its kinematics (joint angles <-> the
TCP in the robot's base frame). The one definition the simulator, the policy and the robot side all read.

The safety layer checks every command's TCP against a workspace box *before* it is sent, on a robot
computer that has neither the simulator nor a planner; a policy that predicts TCP poses instead of joint
angles (`lego_min.policy.hand_poses`) turns them back into joint targets with `panda_ik`. The parameters
are Franka's published modified Denavit-Hartenberg table (Craig's convention: each link is RotX(alpha) TransX(a) RotZ(theta) TransZ(d)),
then the flange, the hand (turned -45 deg about z) and the TCP between the fingertips, 10.34 cm past the
flange (ManiSkill's `panda_hand_tcp`).
"""

from __future__ import annotations

import numpy as np


# LegoPick's rest pose, where every demo and trial starts: PickSingleYCB's, the hand pointing down 0.32 m above
# the workspace (fingertips ~0.30 m) so that it clears tall objects (the chips can stands 0.25 m), gripper open.
# The jaw opens to 8 cm (each finger 0 .. 4 cm): the range of the policy's state[7].
REST_ARM_QPOS = (0.0, 0.0, 0.0, -np.pi * 2 / 3, 0.0, np.pi * 2 / 3, np.pi / 4)
PANDA_MAX_OPENING = 0.08  # m
REST_QPOS = np.array([*REST_ARM_QPOS, PANDA_MAX_OPENING / 2, PANDA_MAX_OPENING / 2])  # the two finger joints open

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


def _links(a: float, d: float, alpha: float, theta: np.ndarray) -> np.ndarray:
    """(N, 4, 4) transforms of one link, RotX(alpha) TransX(a) RotZ(theta) TransZ(d), for N joint angles."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    out = np.zeros((len(theta), 4, 4))
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 3] = ct, -st, a
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2], out[:, 1, 3] = st * ca, ct * ca, -sa, -d * sa
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2], out[:, 2, 3] = st * sa, ct * sa, ca, d * ca
    out[:, 3, 3] = 1.0
    return out


def _link(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """(4, 4) transform of one link for one joint angle."""
    return _links(a, d, alpha, np.array([theta], dtype=float))[0]


# the last joint's frame -> the flange -> the hand, turned about z -> the TCP between the fingertips
FLANGE_TO_TCP = _link(0.0, FLANGE_D, 0.0, 0.0) @ _link(0.0, TCP_FROM_FLANGE, 0.0, HAND_ROTATION)


def panda_tcp_pose(joints) -> np.ndarray:
    """4x4 pose of the TCP in the base frame for 7 joint angles (rad)."""
    joints = np.asarray(joints, dtype=float).reshape(-1)
    if joints.shape != (7,):
        raise ValueError(f"the Panda has 7 arm joints, got {joints.shape[0]} values")
    pose = np.eye(4)
    for (a, d, alpha), theta in zip(PANDA_DH, joints):
        pose = pose @ _link(a, d, alpha, theta)
    return pose @ FLANGE_TO_TCP


def panda_tcp_position(joints) -> np.ndarray:
    """(3,) TCP position in the base frame, metres."""
    return panda_tcp_pose(joints)[:3, 3]


PANDA_JOINT_MIN = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)  # rad (Franka's datasheet)
PANDA_JOINT_MAX = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)


def panda_tcp_poses(joints) -> np.ndarray:
    """(N, 4, 4) TCP poses for (N, 7) joint angles: panda_tcp_pose for a whole batch at once."""
    joints = np.asarray(joints, dtype=float)
    if joints.ndim != 2 or joints.shape[1] != 7:
        raise ValueError(f"expected (N, 7) joint angles, got {joints.shape}")
    pose = np.broadcast_to(np.eye(4), (len(joints), 4, 4))
    for (a, d, alpha), theta in zip(PANDA_DH, joints.T):
        pose = pose @ _links(a, d, alpha, theta)
    return pose @ FLANGE_TO_TCP


def _pose_and_jacobian(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TCP pose (4, 4) and the geometric Jacobian (6, 7): rows 0-2 linear, 3-5 angular velocity."""
    frames, pose = [], np.eye(4)
    for (a, d, alpha), theta in zip(PANDA_DH, joints):
        pose = pose @ _link(a, d, alpha, theta)
        frames.append(pose)  # in Craig's convention joint i turns about the z axis of frame i
    tcp = pose @ FLANGE_TO_TCP
    jacobian = np.zeros((6, 7))
    for i, frame in enumerate(frames):
        axis = frame[:3, 2]
        jacobian[:3, i] = np.cross(axis, tcp[:3, 3] - frame[:3, 3])
        jacobian[3:, i] = axis
    return tcp, jacobian


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """(3,) rotation vector that turns rotation matrix `current` into `target` (world frame)."""
    relative = target @ current.T
    cos = np.clip((np.trace(relative) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.array([relative[2, 1] - relative[1, 2], relative[0, 2] - relative[2, 0], relative[1, 0] - relative[0, 1]])
    if angle < 1e-6:
        return axis / 2  # small angles: the skew part is the rotation vector
    return axis * angle / (2 * np.sin(angle)) if angle < np.pi - 1e-6 else _half_turn_axis(relative) * angle


def _half_turn_axis(relative: np.ndarray) -> np.ndarray:
    """Axis of a rotation by pi, from R = 2 a a^T - I."""
    column = np.argmax(np.diag(relative))
    axis = (relative[:, column] + np.eye(3)[column]) / 2
    return axis / np.linalg.norm(axis)


def panda_ik(target: np.ndarray, seed, iterations: int = 50, damping: float = 0.02,
             tolerance: tuple[float, float] = (2e-4, 2e-3)) -> tuple[np.ndarray, float, float]:
    """Joint angles (7,) whose TCP reaches the 4x4 `target`, by damped least squares from `seed` (7,).

    Starting from the robot's current joints, the solution is the nearest one in joint space (the arm's
    seventh, redundant degree of freedom stays where it was), inside the joint limits. Returns the joints and
    the remaining position (m) and rotation (rad) errors, which are large when the target is out of reach.
    """
    return damped_least_squares(_pose_and_jacobian, target, seed, PANDA_JOINT_MIN, PANDA_JOINT_MAX, iterations,
                                damping, tolerance)


def damped_least_squares(pose_and_jacobian, target: np.ndarray, seed, lower, upper, iterations: int, damping: float,
                         tolerance: tuple[float, float]) -> tuple[np.ndarray, float, float]:
    """Inverse kinematics of any arm: `pose_and_jacobian(q)` gives its 4x4 end pose and (6, n) geometric Jacobian.
    From `seed`, steps clipped to the joint limits [lower, upper] until the 4x4 `target` is reached within
    `tolerance` (m, rad) or `iterations` run out; returns the joints and the remaining position and rotation errors."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    q = np.clip(np.asarray(seed, dtype=float).reshape(len(lower)), lower, upper)
    target = np.asarray(target, dtype=float)
    for step_index in range(iterations + 1):  # the last pass only measures the final errors
        pose, jacobian = pose_and_jacobian(q)
        error = np.concatenate([target[:3, 3] - pose[:3, 3], rotation_error(target[:3, :3], pose[:3, :3])])
        position_error, angle_error = np.linalg.norm(error[:3]), np.linalg.norm(error[3:])
        if (position_error < tolerance[0] and angle_error < tolerance[1]) or step_index == iterations:
            break
        step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping**2 * np.eye(6), error)
        q = np.clip(q + step, lower, upper)
    return q, float(position_error), float(angle_error)
