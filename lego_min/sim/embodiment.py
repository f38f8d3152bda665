"""The bodies LegoPick can be played with, one small dataclass each: a third body is one more entry.

The policy sees a body only through its state and action vectors; everything else that differs between a
parallel gripper and a dexterous hand is here: which ManiSkill agent, where its base stands, which joints make
the state and the action (in which order), which joints are held still, where an episode starts, which action
numbers close the hand, and which links must touch the object for it to count as held.

    panda         the Franka Panda (chapters 2-7): 7 arm joints + the gripper (state: the finger opening in m;
                  action: the command, +1 open / -1 closed), 8 + 8
    inspire_left  the Unitree H1-2's left Inspire RH56 hand (chapter 7b), as ManiSkill's floating left hand: 6
                  base degrees of freedom stand for the arm's reach (x, y, z, roll, pitch, yaw about the base
                  pose), then the hand's 6 drives (thumb yaw, thumb pitch, index, middle, ring, pinky; 0 open,
                  negative closed; the coupled joints follow as ManiSkill mimics them), 12 + 12. The wrist's two
                  joints are held at 0: the H1-2 policy of the paper commands the arm and the hand's drives only.
ManiSkill's full H1 with hands is disabled upstream (a simulation bug noted in unitree_h1/h1_dextrous_hand.py),
hence the floating hand as the H1-2's left wrist and hand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lego_min.errors import UserError
from lego_min.sim.panda import PANDA_MAX_OPENING, REST_QPOS


@dataclass(frozen=True)
class Embodiment:
    name: str
    robot_uid: str  # the ManiSkill agent
    base_pose: tuple[float, ...]  # x, y, z, qw, qx, qy, qz of the agent's root in the world (table top z = 0)
    state_joints: tuple[str, ...]  # the joints whose positions are the policy's state, in order
    action_joints: tuple[str, ...]  # the joints whose targets the policy's action sets, in the agent's action order
    home_qpos: tuple[float, ...]  # every active joint (the agent's order) at the start of an episode
    closing_dims: tuple[int, ...]  # action numbers that close the hand (the gripper command; the finger drives)
    hand_link: str  # the link the wrist camera mounts on and whose pose is the "TCP" for the diagnostics
    contact_links: tuple[tuple[str, ...], ...] = ()  # held = the object touches a link of every group (hands)
    held_joints: dict = field(default_factory=dict)  # joint name -> fixed target, filled into the env's action
    # floating bodies: the hand link's 4x4 pose in the frame its six base joints move (all at zero), the held joints
    # at their targets. The base joints are x, y, z along that frame's axes, then turns about its x, y and z axes in
    # turn (each about the axis as the turns before left it); the frame itself sits at `base_pose`.
    root_to_hand: tuple = ()
    # True when the closing numbers are a command of +1 open / -1 closed (the Panda's gripper), which the
    # evaluation and the robot send as its sign; False when they are joint targets (a hand's drives)
    binary_closing: bool = False
    # The largest torque (N m) the closing drives may push with; None keeps the agent's own. ManiSkill gives the
    # Inspire hand's drives 20 N m on finger links of a few grams: closed on an object, a finger then pushes with
    # hundreds of newtons (with SAPIEN's undamped tendons the solver then flung hand and object away:
    # results/hand/finger-force.json).
    drive_force_limit: float | None = None
    # (stiffness, damping) of the tendons that couple the mimic joints (lego_min.sim.tendons); None keeps SAPIEN's
    # (1e5, undamped), on which the Inspire hand's light fingers turn the simulation NaN when pressed into an object
    coupling_tendon: tuple[float, float] | None = None
    state_units: str = ""  # what the state's numbers mean, for the server's metadata
    action_units: str = ""  # what the action's numbers mean, likewise

    @property
    def state_dim(self) -> int:
        return len(self.state_joints)

    @property
    def action_dim(self) -> int:
        return len(self.action_joints)

    @property
    def arm_dims(self) -> tuple[int, ...]:
        """The action numbers that place the hand (every one but the closing ones): the joints a delta action is
        relative to. State number d is the same joint's position (the state and action orders agree there)."""
        return tuple(d for d in range(self.action_dim) if d not in self.closing_dims)


PANDA = Embodiment(
    name="panda",
    robot_uid="panda_lowpoly",
    base_pose=(-0.615, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
    state_joints=tuple(f"panda_joint{i}" for i in range(1, 8)) + ("gripper_opening",),
    action_joints=tuple(f"panda_joint{i}" for i in range(1, 8)) + ("gripper_command",),
    home_qpos=tuple(REST_QPOS),
    closing_dims=(7,),
    hand_link="panda_hand",
    binary_closing=True,
    state_units="7 arm joint positions (rad) + finger opening (m, sum of both fingers)",
    action_units="7 arm joint targets (rad, absolute) + gripper command (+1 open, -1 closed)",
)

_ROOT = ("root_x_axis_joint", "root_y_axis_joint", "root_z_axis_joint", "root_x_rot_joint", "root_y_rot_joint",
         "root_z_rot_joint")
_LEFT_DRIVES = tuple(f"left_hand_{j}" for j in ("thumb_CMC_yaw_joint", "thumb_CMC_pitch_joint", "index_MCP_joint",
                                                 "middle_MCP_joint", "ring_MCP_joint", "pinky_MCP_joint"))
INSPIRE_LEFT = Embodiment(
    name="inspire_left",
    robot_uid="floating_inspire_hand_left",
    # the hand 0.30 m above the workspace centre on its side: palm toward +x, fingers along -y, thumb down (measured)
    base_pose=(0.0, 0.0, 0.30, 0.5, 0.5, 0.5, -0.5),
    state_joints=_ROOT + _LEFT_DRIVES,
    action_joints=_ROOT + _LEFT_DRIVES,
    # the drives at 0 (open); the coupled joints where their mimic constraints put them (ManiSkill's keyframe)
    home_qpos=(0.0,) * 14 + (-0.16734816, -0.16734803, -0.16734798, -0.167348, -0.08147363, -0.07234851),
    closing_dims=tuple(range(6, 12)),
    hand_link="left_hand_hand_base_link",
    contact_links=(("left_hand_thumb_distal", "left_hand_thumb_proximal", "left_hand_thumb_tip"),
                   ("left_hand_index_middle", "left_hand_middle_middle", "left_hand_ring_middle", "left_hand_pinky_middle",
                    "left_hand_index_tip", "left_hand_middle_tip", "left_hand_ring_tip", "left_hand_pinky_tip",
                    "left_hand_index_proximal", "left_hand_middle_proximal")),
    held_joints={"left_hand_wrist_pitch_joint": 0.0, "left_hand_wrist_yaw_joint": 0.0},
    # 0.1 N m: a fingertip push of about 2.5 N, the real hand's order (6-13 N); chosen by results/hand/finger-force.json
    # when SAPIEN's tendons threw the object at 20 N m; with the damped tendons 20 N m lifts 108 of 108 primitives and
    # 0.1 N m 103 (results/hand/tilted-pinch-damped-tendons-*.json): the cap costs little and keeps forces real
    drive_force_limit=0.1,
    coupling_tendon=(1000.0, 100.0),  # the finger drives' own gains: no NaN in results/hand/divergence.json
    # the wrist pitch joint's origin (xyz 0, 0, 0.0785; rpy pi/2, 0, pi/2), then the wrist yaw joint's (rpy 0, -pi/2, 0)
    root_to_hand=((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -1.0, 0.0), (0.0, 1.0, 0.0, 0.0785), (0.0, 0.0, 0.0, 1.0)),
    state_units="6 base joint positions (m, rad) + 6 drive angles (rad, 0 open, negative closed)",
    action_units="6 base joint targets (m, rad, absolute) + 6 drive targets (rad, 0 open, negative closed)",
)

EMBODIMENTS = {e.name: e for e in (PANDA, INSPIRE_LEFT)}


def embodiment(name: str) -> Embodiment:
    if name not in EMBODIMENTS:
        raise UserError(f"unknown embodiment {name!r}; choose one of {sorted(EMBODIMENTS)}")
    return EMBODIMENTS[name]


def robot_state(body: Embodiment, joint_names: list[str], qpos: np.ndarray) -> np.ndarray:
    """The policy's state from the agent's joint positions (`joint_names` in the agent's active-joint order)."""
    index = {name: i for i, name in enumerate(joint_names)}
    if body.name == "panda":  # the two finger joints summed: the opening in metres
        return np.concatenate([qpos[:7], [qpos[7] + qpos[8]]]).astype(np.float32)
    return np.asarray([qpos[index[j]] for j in body.state_joints], np.float32)


def env_action(body: Embodiment, action: np.ndarray, controller_joints: list[str]) -> np.ndarray:
    """The policy's action -> the env's, in the agent controller's order, with the held joints filled in."""
    action = np.asarray(action, np.float32).reshape(-1)
    if action.shape != (body.action_dim,):
        raise ValueError(f"{body.name} actions have {body.action_dim} numbers, got {action.shape}")
    if body.name == "panda":
        return action
    given = dict(zip(body.action_joints, action))
    return np.asarray([given[j] if j in given else body.held_joints[j] for j in controller_joints], np.float32)


def _pose_matrix(pose: tuple[float, ...]) -> np.ndarray:
    """x, y, z, qw, qx, qy, qz -> 4x4."""
    x, y, z, w, i, j, k = pose
    out = np.eye(4)
    out[:3, :3] = [[1 - 2 * (j * j + k * k), 2 * (i * j - k * w), 2 * (i * k + j * w)],
                   [2 * (i * j + k * w), 1 - 2 * (i * i + k * k), 2 * (j * k - i * w)],
                   [2 * (i * k - j * w), 2 * (j * k + i * w), 1 - 2 * (i * i + j * j)]]
    out[:3, 3] = x, y, z
    return out


def _turns(a: float, b: float, c: float) -> np.ndarray:
    """Rx(a) Ry(b) Rz(c): the base joints' three turns in their order."""
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    return rx @ ry @ rz


def _floating(body: Embodiment) -> np.ndarray:
    if not body.root_to_hand:
        raise ValueError(f"{body.name} has no floating base: its hand is placed by its arm's joints")
    return np.asarray(body.root_to_hand, dtype=float)


def floating_hand_pose(body: Embodiment, base_joints) -> np.ndarray:
    """4x4 world pose of a floating body's hand link for its six base joint positions."""
    joints = np.asarray(base_joints, dtype=float).reshape(-1)
    if joints.shape != (6,):
        raise ValueError(f"a floating base has 6 joints, got {joints.shape[0]} values")
    moved = np.eye(4)
    moved[:3, :3] = _turns(*joints[3:])
    moved[:3, 3] = joints[:3]
    return _pose_matrix(body.base_pose) @ moved @ _floating(body)


def floating_base_joints(body: Embodiment, hand_pose: np.ndarray) -> np.ndarray:
    """The six base joint positions that put a floating body's hand link at the 4x4 world `hand_pose`.

    The turns are the decomposition Rx(a) Ry(b) Rz(c) with b in [-pi/2, pi/2]: a body whose home has all turns at 0
    keeps them small over the poses its demos visit (near b = +-pi/2 two of its axes line up)."""
    relative = np.linalg.inv(_pose_matrix(body.base_pose)) @ np.asarray(hand_pose, dtype=float) @ np.linalg.inv(_floating(body))
    r = relative[:3, :3]
    b = np.arcsin(np.clip(r[0, 2], -1.0, 1.0))
    a = np.arctan2(-r[1, 2], r[2, 2])
    c = np.arctan2(-r[0, 1], r[0, 0])
    return np.array([*relative[:3, 3], a, b, c])


__all__ = ["EMBODIMENTS", "INSPIRE_LEFT", "PANDA", "PANDA_MAX_OPENING", "Embodiment", "embodiment", "env_action", "floating_base_joints", "floating_hand_pose",
           "robot_state"]
