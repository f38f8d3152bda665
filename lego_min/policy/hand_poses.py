"""Hand poses and joint targets, both ways, for the Panda: what an action frame in the hand's space needs.

A hand-pose action is 8 numbers, laid out like a joint action so the gripper stays last (normalize.GRIPPER_DIM):
the TCP position in the robot's base frame (m, 3), its orientation as a unit quaternion w, x, y, z (4) and the
gripper command (1). A quaternion and its negative are the same orientation; the sign is chosen on the rest
pose's side, which keeps the grasps (hand pointing down, wrist within pi/2 of home) continuous. Going back, each
step's inverse kinematics (`lego_min.sim.panda.panda_ik`) is seeded by the previous step's solution, so what
leaves a runner is still a chunk of absolute joint targets (the env, the safety layer and the wire format do not
change). Used by the course's action frame (lego_min.policy.anchored_actions) and the ladder's `tcp` rung.
"""

from __future__ import annotations

import numpy as np
from transforms3d.quaternions import mat2quat, quat2mat

from lego_min.sim.panda import REST_ARM_QPOS, panda_ik, panda_tcp_pose, panda_tcp_poses

# The hand's orientation at LegoPick's rest pose: the quaternions' sign reference.
REST_JOINTS = REST_ARM_QPOS
REST_QUATERNION = mat2quat(panda_tcp_pose(REST_JOINTS)[:3, :3])


def joints_to_tcp(actions) -> np.ndarray:
    """(..., 8) joint actions (7 angles + gripper) -> (..., 8) TCP actions (position, quaternion, gripper)."""
    actions = np.asarray(actions, dtype=np.float32)
    if actions.shape[-1] != 8:
        raise ValueError(f"joint actions must have 8 numbers (7 joints + gripper), got shape {actions.shape}.")
    flat = actions.reshape(-1, 8)
    poses = panda_tcp_poses(flat[:, :7])
    quaternions = np.stack([mat2quat(rotation) for rotation in poses[:, :3, :3]])
    quaternions *= np.where(quaternions @ REST_QUATERNION < 0, -1.0, 1.0)[:, None]
    tcp = np.concatenate([poses[:, :3, 3], quaternions, flat[:, 7:]], axis=1)
    return tcp.reshape(actions.shape).astype(np.float32)


def tcp_to_joints(chunk, joints) -> np.ndarray:
    """(K, 8) TCP actions -> (K, 8) joint actions, by inverse kinematics from the current 7 joint angles.

    Each step's solution seeds the next, so the chunk follows one continuous joint path.
    """
    chunk = np.asarray(chunk, dtype=np.float64)
    if chunk.ndim != 2 or chunk.shape[1] != 8:
        raise ValueError(f"a TCP action chunk must be (K, 8), got shape {chunk.shape}.")
    seed = np.asarray(joints, dtype=float).reshape(-1)[:7]
    out = np.zeros((len(chunk), 8), np.float32)
    for k, action in enumerate(chunk):
        target = np.eye(4)
        target[:3, 3] = action[:3]
        target[:3, :3] = quat2mat(action[3:7] / max(np.linalg.norm(action[3:7]), 1e-8))
        seed, _, _ = panda_ik(target, seed)
        out[k, :7], out[k, 7] = seed, action[7]
    return out
