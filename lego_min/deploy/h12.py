"""The Unitree H1-2 (its left arm and left Inspire hand) behind the deploy loop's `Robot` interface (chapter 7b).

A policy of the hand body `inspire_left` acts in the LegoPick table frame: 6 floating-base joints that place the
hand, then the hand's 6 drive angles (lego_min.sim.embodiment). On the robot:
  - the hand's pose goes through the calibration (where the table frame lies in the torso frame) and the left
    arm's inverse kinematics (lego_min.sim.h12) to 7 joint targets; the measured joints come back the same way,
    so the policy reads the state it was trained on;
  - the drives become Unitree's normalised targets (1 open, 0 closed, their order);
  - `H12Safety` checks every command in the robot's own units before it is sent: the arm's reach (the inverse
    kinematics must land within a centimetre), the H1-2's joint limits, the change per step, the lead over the
    measured joints, a box for the hand above the table, and the drives' range and change per step. The deploy
    loop's watchdog holds the robot when the server is late, as for the Franka.

Unitree's DDS topics (unitree_sdk2py, imported only by `H12Robot`, on the robot's computer; Unitree's
xr_teleoperate drives the same messages):
  rt/lowstate  unitree_hg LowState_: motor_state[i].q of the 35 motors; the left arm is motors 13-19
  rt/arm_sdk   unitree_hg LowCmd_ (motion mode: the locomotion controller keeps the robot balanced and blends the
               arm command in by the weight at motor 27); rt/lowcmd in debug mode (the robot hung: every other
               motor is held at its measured position)
  rt/inspire/state, rt/inspire/cmd  unitree_go MotorStates_ / MotorCmds_: 12 drives, the left hand's are 6-11
The mapping lives in pure functions (`h12_policy_state`, `read_left_arm`, `read_left_hand`, `fill_arm_command`,
`fill_hand_command`), tested against messages shaped like Unitree's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from lego_min.deploy.robot import Robot, RobotObservation, square_resize
from lego_min.deploy.safety import SafetyEvent, clip_joints
from lego_min.errors import UserError
from lego_min.sim.embodiment import INSPIRE_LEFT, Embodiment, floating_base_joints, floating_hand_pose
from lego_min.sim.h12 import (H12_LEFT_ARM_MAX, H12_LEFT_ARM_MIN, INSPIRE_LEFT_IDS, drives_from_unitree, drives_to_unitree,
                              h12_left_arm_ik, h12_left_hand_pose)

H12_MOTORS = 35
LEFT_ARM_MOTORS = tuple(range(13, 20))
RIGHT_ARM_MOTORS = tuple(range(20, 27))
ARM_SDK_WEIGHT_MOTOR = 27  # rt/arm_sdk: q of this motor blends the arm command in (0 .. 1)
# PD gains of xr_teleoperate's H1-2 controller: the shoulder's three joints and the elbow's pitch, then the
# elbow's roll and the wrist's two joints (smaller motors)
LEFT_ARM_KP = (140.0, 140.0, 140.0, 140.0, 50.0, 50.0, 50.0)
LEFT_ARM_KD = (3.0, 3.0, 3.0, 3.0, 2.0, 2.0, 2.0)
LEG_KP, LEG_KD = 300.0, 5.0  # debug mode holds the legs and the waist stiffly; the ankles (4, 10) are smaller
ANKLE_MOTORS = (4, 10)
CHANNELS = {"arm_sdk": "rt/arm_sdk", "lowcmd": "rt/lowcmd"}


# ------------------------------------------------------------------------------------------------ calibration
@dataclass(frozen=True)
class H12Calibration:
    """Where the LegoPick table frame lies in the H1-2's torso frame: the workspace centre on the table top (x, y,
    z, metres) and the turn of the table's x axis about the torso's z axis (rad). Measure it once per set-up:
    `table_from_hand_on_table` turns the arm's joints, read with the palm flat on the workspace centre, into it."""

    x: float
    y: float
    z: float
    yaw: float = 0.0

    def torso_from_table(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = np.eye(4)
        out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        out[:3, 3] = self.x, self.y, self.z
        return out


def table_from_hand_on_table(arm_joints, hand_height: float = 0.0) -> H12Calibration:
    """The calibration from the left arm's joints with the hand held at the workspace centre, its base frame's
    origin `hand_height` above the table top: the table frame's origin lies that far below the hand, its x axis
    along the hand's forward direction (its fingers') projected on the table."""
    hand = h12_left_hand_pose(arm_joints)
    forward = hand[:3, 1]  # the simulated hand's fingers point along its base frame's y axis
    yaw = math.atan2(forward[1], forward[0])
    x, y, z = hand[:3, 3]
    return H12Calibration(float(x), float(y), float(z - hand_height), float(yaw))


# ------------------------------------------------------------------------------------------------ the mapping
def h12_policy_state(arm_joints, hand_normalised, calibration: H12Calibration, body: Embodiment = INSPIRE_LEFT) -> np.ndarray:
    """The robot's measurement -> the policy's 12-number state: the hand's pose as the floating base's 6 joints
    (table frame), then the 6 drive angles in the simulator's radians and order."""
    hand_in_table = np.linalg.inv(calibration.torso_from_table()) @ h12_left_hand_pose(arm_joints)
    return np.concatenate([floating_base_joints(body, hand_in_table), drives_from_unitree(hand_normalised)]).astype(np.float32)


def read_left_arm(lowstate) -> np.ndarray:
    """unitree_hg LowState_ -> the left arm's 7 joint positions (rad)."""
    states = lowstate.motor_state
    if len(states) < H12_MOTORS:
        raise UserError(f"an H1-2 LowState_ has {H12_MOTORS} motor states, this one {len(states)}: is this an H1-2 "
                        "(unitree_hg), not an H1 (unitree_go)?")
    return np.array([states[i].q for i in LEFT_ARM_MOTORS], dtype=float)


def read_left_hand(hand_state) -> np.ndarray:
    """unitree_go MotorStates_ from rt/inspire/state -> the left hand's 6 normalised positions (Unitree's order)."""
    states = hand_state.states
    if len(states) < 12:
        raise UserError(f"rt/inspire/state carries 12 drives (both hands), this message {len(states)}")
    return np.array([states[i].q for i in INSPIRE_LEFT_IDS], dtype=float)


def _hold_gains(motor: int) -> tuple[float, float]:
    """xr_teleoperate's gains for a motor held in place: an arm's like the left arm's, the ankles' softer."""
    if motor in LEFT_ARM_MOTORS or motor in RIGHT_ARM_MOTORS:
        joint = (LEFT_ARM_MOTORS if motor in LEFT_ARM_MOTORS else RIGHT_ARM_MOTORS).index(motor)
        return LEFT_ARM_KP[joint], LEFT_ARM_KD[joint]
    return (140.0, 3.0) if motor in ANKLE_MOTORS else (LEG_KP, LEG_KD)


def fill_arm_command(lowcmd, arm_targets, hold_positions, channel: str = "arm_sdk") -> None:
    """Write the left arm's 7 joint targets into a unitree_hg LowCmd_ (the CRC is the caller's, last).

    `hold_positions` are the 35 measured positions. Channel "arm_sdk": the right arm is held there and the blending
    weight set (1: the arms follow this command); "lowcmd": every other motor is held there, legs included."""
    targets = np.asarray(arm_targets, dtype=float).reshape(-1)
    if targets.shape != (7,):
        raise ValueError(f"the left arm takes 7 joint targets, got {targets.shape[0]}")
    if channel not in CHANNELS:
        raise UserError(f"unknown H1-2 command channel {channel!r}; choose one of {sorted(CHANNELS)}")
    if hold_positions is None or len(hold_positions) < H12_MOTORS:
        raise ValueError("the motors the policy does not drive are held where they are: pass the 35 measured positions")
    motors = lowcmd.motor_cmd
    lowcmd.mode_pr = 0
    held = range(H12_MOTORS) if channel == "lowcmd" else RIGHT_ARM_MOTORS  # arm_sdk: the controller keeps the legs
    for i in held:
        motors[i].mode, motors[i].q, motors[i].dq, motors[i].tau = 1, float(hold_positions[i]), 0.0, 0.0
        motors[i].kp, motors[i].kd = _hold_gains(i)
    if channel == "arm_sdk":
        motors[ARM_SDK_WEIGHT_MOTOR].q = 1.0
    for target, motor, kp, kd in zip(targets, LEFT_ARM_MOTORS, LEFT_ARM_KP, LEFT_ARM_KD):
        motors[motor].mode, motors[motor].q, motors[motor].dq, motors[motor].tau = 1, float(target), 0.0, 0.0
        motors[motor].kp, motors[motor].kd = kp, kd


def fill_hand_command(hand_cmd, normalised) -> None:
    """Write the left hand's 6 normalised targets (Unitree's order, 1 open) into rt/inspire/cmd's MotorCmds_; the
    right hand's six entries are left as they are."""
    values = np.clip(np.asarray(normalised, dtype=float).reshape(-1), 0.0, 1.0)
    if values.shape != (6,):
        raise ValueError(f"the Inspire hand takes 6 drive targets, got {values.shape[0]}")
    if len(hand_cmd.cmds) < 12:
        raise UserError(f"rt/inspire/cmd carries 12 drives (both hands), this message {len(hand_cmd.cmds)}")
    for value, i in zip(values, INSPIRE_LEFT_IDS):
        hand_cmd.cmds[i].q = float(value)


# ------------------------------------------------------------------------------------------------ safety
@dataclass
class H12Limits:
    """The H1-2's limits, checked on every command after the inverse kinematics (robot units)."""

    joint_min: tuple[float, ...] = H12_LEFT_ARM_MIN
    joint_max: tuple[float, ...] = H12_LEFT_ARM_MAX
    max_step_rad: float = 0.15  # per control step (the arm's smaller joints turn at up to 31 rad/s; 3 rad/s at 20 Hz)
    max_lead_rad: float = 0.35  # command minus measured joint
    max_reach_error_m: float = 0.01  # the inverse kinematics must land the hand this close to the policy's pose ...
    max_reach_error_rad: float = 0.1  # ... and turned this close
    hand_min: tuple[float, float, float] = (-0.35, -0.40, 0.02)  # the hand base's origin, table frame (z: above the top)
    hand_max: tuple[float, float, float] = (0.35, 0.40, 0.60)
    max_drive_step: float = 0.25  # normalised drive change per step (the full stroke in 4 steps)

    def __post_init__(self):
        if len(self.joint_min) != 7 or len(self.joint_max) != 7:
            raise UserError("H12Limits.joint_min and joint_max need 7 values each (the left arm's joints)")
        if np.any(np.asarray(self.joint_min) >= np.asarray(self.joint_max)):
            raise UserError("H12Limits: every joint_min must be below its joint_max")
        if np.any(np.asarray(self.hand_min) >= np.asarray(self.hand_max)):
            raise UserError("H12Limits: hand_min must be below hand_max in x, y and z")
        for name in ("max_step_rad", "max_lead_rad", "max_reach_error_m", "max_reach_error_rad", "max_drive_step"):
            if not getattr(self, name) > 0:
                raise UserError(f"H12Limits.{name} must be positive, got {getattr(self, name)}")


class H12Safety:
    """The deploy loop's safety layer for the H1-2 (the interface of `lego_min.deploy.safety.SafetyLayer`): takes
    the policy's 12 numbers and returns the robot's 13 (7 arm joint targets, 6 normalised drives, Unitree's order).

    `measured_arm` returns the arm's joints as last read (the inverse kinematics starts there and the lead is
    checked against them): the policy's state says where the hand is, not which of the arm's postures holds it."""

    def __init__(self, calibration: H12Calibration, measured_arm, limits: H12Limits | None = None,
                 body: Embodiment = INSPIRE_LEFT):
        self.calibration, self.measured_arm, self.body = calibration, measured_arm, body
        self.limits = limits if limits is not None else H12Limits()
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def hold(self, state) -> np.ndarray:
        """The arm where it is, the hand as last commanded (open at the start)."""
        hand = self._previous[7:] if self._previous is not None else np.ones(6)
        self._previous = np.concatenate([self.measured_arm(), hand])
        return self._previous.astype(np.float32)

    def filter(self, action, state, step: int) -> tuple[np.ndarray, list[SafetyEvent]]:
        lim = self.limits
        action = np.asarray(action, dtype=float).reshape(-1)
        if action.shape != (self.body.action_dim,):
            raise UserError(f"an {self.body.name} action has {self.body.action_dim} numbers (6 for the hand's pose, 6 "
                            f"drives), the server sent {action.shape[0]}: is it serving a policy of this body?")
        events: list[SafetyEvent] = []
        if not np.all(np.isfinite(action)):
            events.append(SafetyEvent(step, "nonfinite", "the policy's command holds NaN or infinity; holding"))
            return self.hold(state), events
        measured = np.asarray(self.measured_arm(), dtype=float)
        previous = self._previous if self._previous is not None else np.concatenate([measured, np.ones(6)])
        hand_in_table = floating_hand_pose(self.body, action[:6])
        position = hand_in_table[:3, 3]
        if np.any(position < lim.hand_min) or np.any(position > lim.hand_max):
            events.append(SafetyEvent(step, "workspace", f"the hand's target {np.round(position, 3).tolist()} m lies outside "
                                                         f"the box {list(lim.hand_min)} .. {list(lim.hand_max)}; holding the arm"))
            arm = previous[:7]
        else:
            target = self.calibration.torso_from_table() @ hand_in_table
            arm, position_error, angle_error = h12_left_arm_ik(target, measured)
            if position_error > lim.max_reach_error_m or angle_error > lim.max_reach_error_rad:
                events.append(SafetyEvent(step, "reach", f"the arm cannot put the hand there ({100 * position_error:.1f} cm, "
                                                         f"{angle_error:.2f} rad off); holding the arm"))
                arm = previous[:7]
        arm = clip_joints(arm, np.asarray(lim.joint_min), np.asarray(lim.joint_max), "joint_limit",
                          "outside the H1-2's joint range", step, events)
        arm = clip_joints(arm, previous[:7] - lim.max_step_rad, previous[:7] + lim.max_step_rad, "velocity",
                          f"more than {lim.max_step_rad} rad from the previous command", step, events)
        arm = clip_joints(arm, measured - lim.max_lead_rad, measured + lim.max_lead_rad, "lead",
                          f"more than {lim.max_lead_rad} rad from the measured joint", step, events)
        hand = drives_to_unitree(action[6:])
        stepped = np.clip(hand, previous[7:] - lim.max_drive_step, previous[7:] + lim.max_drive_step)
        if np.any(np.abs(stepped - hand) > 1e-9):
            events.append(SafetyEvent(step, "velocity", f"a drive moves more than {lim.max_drive_step} of its stroke in a step"))
        self._previous = np.concatenate([arm, stepped])
        return self._previous.astype(np.float32), events


# ------------------------------------------------------------------------------------------------ the robot
@dataclass
class H12Cameras:
    """The policy's cameras as video devices (OpenCV indices or paths). A ZED 2i seen as a UVC camera delivers
    both lenses side by side: the left half is the left lens, as DROID uses."""

    left: str
    right: str
    side_by_side: bool = True


class H12Robot(Robot):
    """An H1-2 through Unitree's DDS topics (run this on the robot's computer, where unitree_sdk2py is installed)."""

    control_hz = 20.0  # the simulator's rate, which the hand policy was trained at
    arm_dims = 6  # the policy's hand pose
    rest_action = tuple(0.0 for _ in range(12))  # the body's home: the hand where every demo starts, open

    def __init__(self, cameras: H12Cameras, calibration: H12Calibration, image_size: int = 128,
                 channel: str = "arm_sdk", network_interface: str | None = None, limits: H12Limits | None = None):
        if channel not in CHANNELS:
            raise UserError(f"--h12-channel {channel!r}: choose one of {sorted(CHANNELS)}")
        try:
            from unitree_sdk2py.core.channel import ChannelFactoryInitialize, ChannelPublisher, ChannelSubscriber
            from unitree_sdk2py.idl.default import unitree_go_msg_dds__MotorCmd_, unitree_hg_msg_dds__LowCmd_
            from unitree_sdk2py.idl.unitree_go.msg.dds_ import MotorCmds_, MotorStates_
            from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_, LowState_
            from unitree_sdk2py.utils.crc import CRC
        except ImportError as error:
            raise UserError("--robot h12 needs Unitree's Python SDK (`unitree_sdk2py`, github.com/unitreerobotics/"
                            "unitree_sdk2_python) on the robot's computer; without the robot, run the hand policy in "
                            "the simulator: `lego-min eval --checkpoint <the served checkpoint> --objects val-toys` "
                            "(the deploy loop's --robot sim drives the Panda)") from error
        import cv2

        ChannelFactoryInitialize(0, network_interface) if network_interface else ChannelFactoryInitialize(0)
        self.calibration, self.image_size, self.channel, self.cameras = calibration, image_size, channel, cameras
        self._arm_out = ChannelPublisher(CHANNELS[channel], LowCmd_)
        self._arm_out.Init()
        self._arm_in = ChannelSubscriber("rt/lowstate", LowState_)
        self._arm_in.Init()
        self._hand_out = ChannelPublisher("rt/inspire/cmd", MotorCmds_)
        self._hand_out.Init()
        self._hand_in = ChannelSubscriber("rt/inspire/state", MotorStates_)
        self._hand_in.Init()
        self._crc = CRC()
        self._lowcmd = unitree_hg_msg_dds__LowCmd_()
        self._hand_cmd = MotorCmds_()
        self._hand_cmd.cmds = [unitree_go_msg_dds__MotorCmd_() for _ in range(12)]
        self._captures = {name: cv2.VideoCapture(getattr(cameras, name)) for name in ("left", "right")}
        for name, capture in self._captures.items():
            if not capture.isOpened():
                raise UserError(f"cannot open the {name} camera {getattr(cameras, name)!r}: pass --h12-cameras LEFT RIGHT "
                                "(video device indices or paths)")
        self._lowstate, self._hand_state = self._read_robot(timeout_s=5.0)
        self._lowcmd.mode_machine = self._lowstate.mode_machine
        self.safety = H12Safety(calibration, self.measured_arm, limits)

    def _read_robot(self, timeout_s: float = 0.5):
        deadline = time.monotonic() + timeout_s
        lowstate, hand = None, None
        while time.monotonic() < deadline and (lowstate is None or hand is None):
            lowstate = self._arm_in.Read() or lowstate
            hand = self._hand_in.Read() or hand
            time.sleep(0.002)
        if lowstate is None or hand is None:
            missing = "rt/lowstate" if lowstate is None else "rt/inspire/state"
            raise UserError(f"no message on {missing} within {timeout_s} s: is the robot on, and this computer on its "
                            "network (--h12-network-interface)?")
        return lowstate, hand

    def measured_arm(self) -> np.ndarray:
        return read_left_arm(self._lowstate)

    def observe(self) -> RobotObservation:
        self._lowstate, self._hand_state = self._read_robot()
        images = {}
        for name, capture in self._captures.items():
            ok, frame = capture.read()
            if not ok:
                raise UserError(f"the {name} camera stopped delivering frames")
            if self.cameras.side_by_side:
                frame = frame[:, : frame.shape[1] // 2]
            images[name] = square_resize(np.ascontiguousarray(frame[..., ::-1]), self.image_size)  # BGR -> RGB
        state = h12_policy_state(self.measured_arm(), read_left_hand(self._hand_state), self.calibration)
        # the arm's own joints for the log; the policy reads policy_state (the hand has no gripper opening)
        return RobotObservation(images=images, joint_positions=self.measured_arm(), gripper_opening=0.0,
                                timestamp=time.monotonic(), policy_state=state)

    def command(self, command: np.ndarray) -> None:
        """13 numbers from `H12Safety`: the left arm's 7 joint targets (rad), the hand's 6 normalised targets."""
        command = np.asarray(command, dtype=float).reshape(-1)
        hold = [self._lowstate.motor_state[i].q for i in range(H12_MOTORS)]
        fill_arm_command(self._lowcmd, command[:7], hold, self.channel)
        self._lowcmd.crc = self._crc.Crc(self._lowcmd)
        self._arm_out.Write(self._lowcmd)
        fill_hand_command(self._hand_cmd, command[7:])
        self._hand_out.Write(self._hand_cmd)

    def close(self) -> None:
        for capture in self._captures.values():
            capture.release()


__all__ = ["ARM_SDK_WEIGHT_MOTOR", "CHANNELS", "H12Calibration", "H12Cameras", "H12Limits", "H12Robot", "H12Safety",
           "LEFT_ARM_MOTORS", "fill_arm_command", "fill_hand_command", "h12_policy_state", "read_left_arm", "read_left_hand",
           "table_from_hand_on_table"]
