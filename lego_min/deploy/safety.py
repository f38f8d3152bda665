"""The safety layer: every command passes it on its way from the policy to a robot, in simulation too.

In order, for each control step:
  1. a command with NaN or infinity is not sent: the robot holds where it is;
  2. each joint target is clipped to the Panda's joint limits;
  3. each joint target moves at most `max_step_rad` from the previous command (a velocity clamp);
  4. each joint target lies at most `max_lead_rad` from the measured joint (the arm cannot be told to be
     far from where it is, for example after a collision stopped it);
  5. the TCP of the command (forward kinematics, before anything moves) must lie in the workspace box;
     if not, the robot holds its previous command;
  6. the gripper command is binarised: +1 open or -1 closed.
The watchdog (in the deploy loop) holds the robot when the server's answer is late or the observation stale.
Every limit that fires is returned as an event, and the deploy log says which limit fired at which step.
The defaults never fire on the course's demos or policies in the LegoPick scene: they are there for the
command that would hurt a real robot, not to shape the motion.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lego_min.errors import UserError
from lego_min.sim.panda import PANDA_JOINT_MAX, PANDA_JOINT_MIN, panda_tcp_position

GRIPPER_OPEN, GRIPPER_CLOSED = 1.0, -1.0


@dataclass
class SafetyLimits:
    """The limits, in the robot's base frame. The workspace box fits the LegoPick table (its top at z = 0)."""

    joint_min: tuple[float, ...] = PANDA_JOINT_MIN
    joint_max: tuple[float, ...] = PANDA_JOINT_MAX
    max_step_rad: float = 0.15  # per control step: 2.25 rad/s at 15 Hz, under the Panda's 2.6 rad/s (demos: <= 0.08)
    max_lead_rad: float = 0.35  # command minus measured joint (demos: <= 0.2 while the PD arm catches up)
    workspace_min: tuple[float, float, float] = (0.15, -0.45, 0.0)  # TCP, metres; z = 0 is the table top here
    workspace_max: tuple[float, float, float] = (0.85, 0.45, 0.75)
    max_reply_s: float = 0.25  # the watchdog: a server answer later than this holds the robot for the step
    max_observation_age_s: float = 0.2  # ... and so does an observation older than this

    def __post_init__(self):
        if len(self.joint_min) != 7 or len(self.joint_max) != 7:
            raise UserError("SafetyLimits.joint_min and joint_max need 7 values each (the Panda's arm joints)")
        if np.any(np.asarray(self.joint_min) >= np.asarray(self.joint_max)):
            raise UserError("SafetyLimits: every joint_min must be below its joint_max")
        if np.any(np.asarray(self.workspace_min) >= np.asarray(self.workspace_max)):
            raise UserError("SafetyLimits: workspace_min must be below workspace_max in x, y and z")
        for name in ("max_step_rad", "max_lead_rad", "max_reply_s", "max_observation_age_s"):
            if not getattr(self, name) > 0:
                raise UserError(f"SafetyLimits.{name} must be positive, got {getattr(self, name)}")


@dataclass
class SafetyEvent:
    step: int
    limit: str  # "nonfinite", "joint_limit", "velocity", "lead", "workspace", "watchdog", "stop"
    detail: str

    def to_dict(self) -> dict:
        return {"step": self.step, "limit": self.limit, "detail": self.detail}


def clip_joints(values, low, high, limit: str, what: str, step: int, events: list) -> np.ndarray:
    """Joint targets clipped to [low, high]; an event naming each joint moved is appended to `events`."""
    clipped = np.clip(values, low, high)
    moved = np.flatnonzero(np.abs(clipped - values) > 1e-9)
    if len(moved):
        joints = ", ".join(f"q{j + 1} {values[j]:+.3f} -> {clipped[j]:+.3f}" for j in moved)
        events.append(SafetyEvent(step, limit, f"{what}: {joints}"))
    return clipped


@dataclass
class SafetyLayer:
    limits: SafetyLimits = field(default_factory=SafetyLimits)

    def __post_init__(self):
        self._previous: np.ndarray | None = None  # the last command sent (8,)

    def reset(self) -> None:
        self._previous = None

    def hold(self, measured: np.ndarray) -> np.ndarray:
        """A command that keeps the arm where it is and the gripper as last commanded (open at the start)."""
        gripper = self._previous[7] if self._previous is not None else GRIPPER_OPEN
        command = np.concatenate([np.asarray(measured, float)[:7], [gripper]])
        self._previous = command
        return command.astype(np.float32)

    def filter(self, command, measured, step: int) -> tuple[np.ndarray, list[SafetyEvent]]:
        """(the command to send (8,), the limits that fired); `measured` is the robot's state (8,) now."""
        lim = self.limits
        command = np.asarray(command, dtype=float).reshape(-1)
        measured = np.asarray(measured, dtype=float).reshape(-1)
        events: list[SafetyEvent] = []
        if command.shape != (8,):
            raise ValueError(f"a command is 7 joint targets + a gripper command, got {command.shape[0]} values")
        if not np.all(np.isfinite(command)):
            events.append(SafetyEvent(step, "nonfinite", "the policy's command holds NaN or infinity; holding"))
            return self.hold(measured), events
        previous = self._previous if self._previous is not None else np.concatenate([measured[:7], [GRIPPER_OPEN]])
        arm = command[:7].copy()

        arm = clip_joints(arm, np.asarray(lim.joint_min), np.asarray(lim.joint_max), "joint_limit",
                          "outside the Panda's joint range", step, events)
        arm = clip_joints(arm, previous[:7] - lim.max_step_rad, previous[:7] + lim.max_step_rad, "velocity",
                          f"more than {lim.max_step_rad} rad from the previous command", step, events)
        arm = clip_joints(arm, measured[:7] - lim.max_lead_rad, measured[:7] + lim.max_lead_rad, "lead",
                          f"more than {lim.max_lead_rad} rad from the measured joint", step, events)
        tcp = panda_tcp_position(arm)
        low, high = np.asarray(lim.workspace_min), np.asarray(lim.workspace_max)
        if np.any(tcp < low) or np.any(tcp > high):
            events.append(SafetyEvent(step, "workspace", f"the command's TCP {np.round(tcp, 3).tolist()} m lies outside "
                                                         f"the box {list(low)} .. {list(high)}; holding the previous command"))
            arm = previous[:7] if np.all(panda_tcp_position(previous[:7]) >= low) and \
                np.all(panda_tcp_position(previous[:7]) <= high) else measured[:7]
        gripper = GRIPPER_OPEN if command[7] > 0 else GRIPPER_CLOSED
        self._previous = np.concatenate([arm, [gripper]])
        return self._previous.astype(np.float32), events
