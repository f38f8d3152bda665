"""TCP actions: the policy says where the hand should go, inverse kinematics finds the joint angles.

The paper's policy predicts absolute joint angles. Chapter 5's ladder measured what that costs at course
scale: a small network asked for the seven joint angles of a grasp misses it by 4.3 cm horizontally on new
toys, the same network asked for the hand's *position* by 3.0 cm (`benchmarks/grasp_predictability.py`).
A grasp is "the object's centre of mass plus an offset" in the hand's space and a curved, arm-specific
function of it in joint space. With `action_mode="tcp"` the policy learns the former and the runner turns
each predicted pose into joint targets with `lego_min.sim.panda.panda_ik` (the codec below), so what leaves the runner
is still a chunk of absolute joint targets (the env, the safety layer and the wire format do not change).
This goes beyond the paper, which compared absolute with delta joint angles only. Measured on chapter 5's
ladder: the oracle 25.0 % on the validation toys against 22.9 % with joint angles, so no profile uses it.

An action is 8 numbers, laid out like a joint action so the gripper stays last (normalize.GRIPPER_DIM):
the TCP position in the robot's base frame (m, 3), its orientation as a unit quaternion w, x, y, z (4) and
the gripper command (1). A quaternion and its negative are the same orientation; the sign is chosen on the
rest pose's side, which keeps the grasps (hand pointing down, wrist within pi/2 of home) continuous.
"""

from __future__ import annotations

import numpy as np
from transforms3d.quaternions import mat2quat, quat2mat

from lego_min.policy.actions import ActionCodec, register_codec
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


@register_codec
class TcpCodec(ActionCodec):
    """Targets: the joint targets' hand poses; decoded by inverse kinematics from the measured joints."""

    name = "tcp"

    def episode(self, source, episode_id, state, action):
        return state, joints_to_tcp(action)

    def decode(self, chunk, state):
        return tcp_to_joints(chunk, state[:7])
