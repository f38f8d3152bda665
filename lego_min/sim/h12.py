"""The Unitree H1-2's left arm and its Inspire hand in plain numpy: the arm's kinematics (7 joint angles <-> the
hand's pose in the torso frame), the hand's drives in the simulator's radians and in Unitree's normalised units,
and the mount that relates the simulated floating hand (chapter 7b) to the real arm's wrist.

The simulated body `inspire_left` (lego_min.sim.embodiment) is ManiSkill's floating Inspire hand: its six base
joints place the hand anywhere, which a real H1-2 does with its 7-joint left arm. The robot side
(lego_min.deploy.h12) therefore turns the policy's hand pose into arm joints (`h12_left_arm_ik`) and the arm's
measured joints back into the hand pose the policy knows (`h12_left_hand_pose`), both in the torso frame, through
a calibration that says where the LegoPick table frame lies in the torso frame.

Sources (public): the arm's chain and joint limits are those of Unitree's H1-2 URDF (`assets/h1_2/h1_2.urdf` of
unitreerobotics/avp_teleoperate: joint origins xyz / rpy, axes, limits); the drive order, ranges and the [0, 1]
normalisation (1 open, 0 closed) are those of Unitree's Inspire controller (xr_teleoperate,
`teleop/robot_control/robot_hand_inspire.py`, after Unitree's Inspire DFX documentation).
"""

from __future__ import annotations

import numpy as np

from lego_min.sim.panda import damped_least_squares


def _rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _transform(xyz, rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = _rpy(*rpy)
    out[:3, 3] = xyz
    return out


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """4x4 rotation by `angle` about the unit `axis` (Rodrigues)."""
    x, y, z = axis
    c, s, t = np.cos(angle), np.sin(angle), 1 - np.cos(angle)
    out = np.eye(4)
    out[:3, :3] = [[t * x * x + c, t * x * y - s * z, t * x * z + s * y],
                   [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
                   [t * x * z - s * y, t * y * z + s * x, t * z * z + c]]
    return out


# ------------------------------------------------------------------------------------------------ the left arm
# (name, origin xyz, origin rpy, axis, lower, upper) from the torso link to the wrist's yaw link (h1_2.urdf)
H12_LEFT_ARM = (
    ("left_shoulder_pitch_joint", (0.0, 0.14806, 0.42333), (0.2618, 0.0, 0.0), (0, 1, 0), -3.14, 1.57),
    ("left_shoulder_roll_joint", (0.0342, 0.061999, -0.0060011), (-0.2618, 0.0, 0.0), (1, 0, 0), -0.38, 3.4),
    ("left_shoulder_yaw_joint", (-0.0342, 0.0, -0.1456), (0.0, 0.0, 0.0), (0, 0, 1), -2.66, 3.01),
    ("left_elbow_pitch_joint", (0.006, 0.0329, -0.182), (0.0, 0.0, 0.0), (0, 1, 0), -0.95, 3.18),
    ("left_elbow_roll_joint", (0.121, -0.0329, -0.011), (0.0, 0.0, 0.0), (1, 0, 0), -3.01, 2.75),
    ("left_wrist_pitch_joint", (0.085, 0.0, 0.0), (0.0, 0.0, 0.0), (0, 1, 0), -0.47, 0.47),
    ("left_wrist_yaw_joint", (0.020, 0.0, 0.0), (0.0, 0.0, 0.0), (0, 0, 1), -1.27, 1.27),
)
H12_LEFT_ARM_JOINTS = tuple(joint[0] for joint in H12_LEFT_ARM)
H12_LEFT_ARM_MIN = tuple(joint[4] for joint in H12_LEFT_ARM)
H12_LEFT_ARM_MAX = tuple(joint[5] for joint in H12_LEFT_ARM)
_ORIGINS = tuple(_transform(joint[1], joint[2]) for joint in H12_LEFT_ARM)
_AXES = tuple(np.asarray(joint[3], dtype=float) for joint in H12_LEFT_ARM)
# the wrist's yaw link -> Unitree's hand base link (the fixed joint L_base_link_joint)
WRIST_TO_UNITREE_HAND = _transform((0.054, 0.0, 0.0), (0.0, 0.0, np.pi / 2))

# ------------------------------------------------------------------------------------------------ the hand mount
# The same hand is described by two URDFs whose base frames differ: ManiSkill's RH56DFX (the simulator's
# left_hand_hand_base_link) and Unitree's (L_hand_base_link). The joints at the base of the four fingers and of
# the thumb, in each frame, fix the transform between them: both files lay the fingers out along their frame's
# axes, so the rotation is the axis permutation nearest the least-squares fit (the fit itself tilts 2 degrees
# toward the thumb, which Unitree's hand puts 8 mm from where ManiSkill's does), and the translation is the fit
# of the points under that rotation (the finger bases then agree within 2.5 mm).
_FINGER_BASES_MANISKILL = np.array([(0.027071, 0.10464, 0.0020953), (0.00775, 0.105, 0.0020953),
                                    (-0.011479, 0.1045, 0.0020953), (-0.030655, 0.10299, 0.0020953),
                                    (0.02125, 0.0285, -0.01515)])
_FINGER_BASES_UNITREE = np.array([(0.00028533, -0.13653, 0.032268), (0.00028533, -0.1371, 0.01295),
                                  (0.00028533, -0.13691, -0.0062872), (0.00028533, -0.13571, -0.025488),
                                  (-0.01696, -0.0691, 0.02045)])


def rigid_fit(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4x4 T minimising sum |T source_i - target_i|^2 (Kabsch), for (N, 3) point sets."""
    source, target = np.asarray(source, dtype=float), np.asarray(target, dtype=float)
    source_mean, target_mean = source.mean(0), target.mean(0)
    u, _, vt = np.linalg.svd((source - source_mean).T @ (target - target_mean))
    flip = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    out = np.eye(4)
    out[:3, :3] = vt.T @ flip @ u.T
    out[:3, 3] = target_mean - out[:3, :3] @ source_mean
    return out


def nearest_axis_permutation(rotation: np.ndarray) -> np.ndarray:
    """The signed permutation matrix (a rotation that maps axes onto axes) nearest a 3x3 rotation."""
    out = np.zeros((3, 3))
    for column in range(3):
        row = int(np.argmax(np.abs(rotation[:, column])))
        out[row, column] = np.sign(rotation[row, column])
    if not np.isclose(abs(np.linalg.det(out)), 1.0):
        raise ValueError(f"no axis permutation near {np.round(rotation, 3).tolist()}")
    return out


def _mount() -> np.ndarray:
    rotation = nearest_axis_permutation(rigid_fit(_FINGER_BASES_MANISKILL, _FINGER_BASES_UNITREE)[:3, :3])
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = (_FINGER_BASES_UNITREE - _FINGER_BASES_MANISKILL @ rotation.T).mean(0)
    return out


# the simulator's hand base frame expressed in Unitree's hand base frame
UNITREE_HAND_FROM_SIM_HAND = _mount()
WRIST_TO_SIM_HAND = WRIST_TO_UNITREE_HAND @ UNITREE_HAND_FROM_SIM_HAND


def _frames(joints: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Each joint's frame (after its origin, before its rotation) and the simulator-hand pose, in the torso frame."""
    pose, frames = np.eye(4), []
    for origin, axis, angle in zip(_ORIGINS, _AXES, joints):
        pose = pose @ origin
        frames.append(pose)
        pose = pose @ _axis_rotation(axis, angle)
    return frames, pose @ WRIST_TO_SIM_HAND


def h12_left_hand_pose(joints) -> np.ndarray:
    """4x4 pose of the hand (the simulator's hand base frame) in the torso frame, for the left arm's 7 joints."""
    joints = np.asarray(joints, dtype=float).reshape(-1)
    if joints.shape != (7,):
        raise ValueError(f"the H1-2's left arm has 7 joints, got {joints.shape[0]} values")
    return _frames(joints)[1]


def _pose_and_jacobian(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    frames, hand = _frames(joints)
    jacobian = np.zeros((6, 7))
    for i, (frame, axis) in enumerate(zip(frames, _AXES)):
        world_axis = frame[:3, :3] @ axis
        jacobian[:3, i] = np.cross(world_axis, hand[:3, 3] - frame[:3, 3])
        jacobian[3:, i] = world_axis
    return hand, jacobian


def h12_left_arm_ik(target: np.ndarray, seed, iterations: int = 100, damping: float = 0.02,
                    tolerance: tuple[float, float] = (5e-4, 5e-3)) -> tuple[np.ndarray, float, float]:
    """The left arm's 7 joints (rad) that put the hand at the 4x4 `target` (torso frame), by damped least squares
    from `seed` (the arm's measured joints: the nearest solution, inside the URDF's limits). Returns the joints and
    the remaining position (m) and rotation (rad) errors, large when the target is out of the arm's reach."""
    return damped_least_squares(_pose_and_jacobian, target, seed, H12_LEFT_ARM_MIN, H12_LEFT_ARM_MAX, iterations,
                                damping, tolerance)


# ------------------------------------------------------------------------------------------------ the hand's drives
# The policy's drive order (the simulator's, lego_min.sim.embodiment.INSPIRE_LEFT) and each drive's closed end in
# the simulator (ManiSkill's URDF limits; 0 is open everywhere).
SIM_DRIVES = ("thumb_yaw", "thumb_pitch", "index", "middle", "ring", "pinky")
SIM_DRIVE_CLOSED = (-1.3089969389957472, -0.4799655442984406, -1.34, -1.34, -1.34, -1.34)
# Unitree's order on rt/inspire/cmd and rt/inspire/state: the right hand's drives are ids 0-5, the left's 6-11,
# each pinky, ring, middle, index, thumb bend, thumb rotation; q in [0, 1], 1 open and 0 closed.
UNITREE_DRIVES = ("pinky", "ring", "middle", "index", "thumb_pitch", "thumb_yaw")
INSPIRE_LEFT_IDS = tuple(range(6, 12))
_UNITREE_FROM_SIM = tuple(SIM_DRIVES.index(name) for name in UNITREE_DRIVES)
_SIM_FROM_UNITREE = tuple(UNITREE_DRIVES.index(name) for name in SIM_DRIVES)


def drives_to_unitree(drives) -> np.ndarray:
    """The policy's 6 drive angles (rad, simulator order) -> Unitree's 6 normalised targets (their order)."""
    drives = np.asarray(drives, dtype=float).reshape(-1)
    if drives.shape != (6,):
        raise ValueError(f"the Inspire hand has 6 drives, got {drives.shape[0]} values")
    closed_fraction = np.clip(drives / np.asarray(SIM_DRIVE_CLOSED), 0.0, 1.0)
    return (1.0 - closed_fraction)[list(_UNITREE_FROM_SIM)]


def drives_from_unitree(normalised) -> np.ndarray:
    """Unitree's 6 normalised drive positions (their order, 1 open) -> the policy's 6 angles (rad, its order)."""
    normalised = np.asarray(normalised, dtype=float).reshape(-1)
    if normalised.shape != (6,):
        raise ValueError(f"the Inspire hand has 6 drives, got {normalised.shape[0]} values")
    closed_fraction = 1.0 - np.clip(normalised, 0.0, 1.0)
    return (closed_fraction * np.asarray(SIM_DRIVE_CLOSED)[list(_UNITREE_FROM_SIM)])[list(_SIM_FROM_UNITREE)]


__all__ = ["H12_LEFT_ARM_JOINTS", "H12_LEFT_ARM_MAX", "H12_LEFT_ARM_MIN", "INSPIRE_LEFT_IDS", "SIM_DRIVES",
           "SIM_DRIVE_CLOSED", "UNITREE_DRIVES", "UNITREE_HAND_FROM_SIM_HAND", "WRIST_TO_SIM_HAND", "drives_from_unitree",
           "drives_to_unitree", "h12_left_arm_ik", "h12_left_hand_pose", "nearest_axis_permutation", "rigid_fit"]
