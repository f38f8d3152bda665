"""A small motion-planning interface over mplib 0.1.1 for the Panda in a ManiSkill env.

mplib is pinned at 0.1.1 by mani-skill 3.0.1, and its API changed in 0.2 (Planner arguments, pose
objects, collision worlds), so every mplib call of lego_min lives in this file. The rest of the kit sees
`ArmPlanner.plan_to(pose, qpos) -> Plan` with joint-space waypoints at the env's control rate.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import numpy as np
from transforms3d.quaternions import mat2quat


ARM_DOF = 7
MOVE_GROUP = "panda_hand_tcp"


@dataclass
class PlannerConfig:
    """Speed limits and collision settings for planning."""

    # Time parameterisation limits (rad/s, rad/s^2) for every arm joint. mplib 0.1.1 defaults to 1 and 1
    # (not the URDF's limits); ManiSkill's examples use 0.9 (~125-step demos); 1.5 and 2.5 give ~85 steps with the same success. Faster paths mean shorter demos, fewer frames.
    joint_vel_limit: float = 1.5  # the Panda's own limits are 2.2-2.6 rad/s
    joint_acc_limit: float = 2.5
    obstacle_radius: float = 0.002  # buffer around each obstacle point, metres
    rrt_time: float = 1.0  # seconds RRTConnect may search when a straight screw motion is blocked
    ik_restarts: int = 8


@dataclass
class Plan:
    """Result of one planning call. `positions` is (N, 7) arm joint targets, one per control step."""

    status: str  # "ok", "ik_fail", "plan_fail"
    positions: np.ndarray
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def pose_to_vector(pose) -> np.ndarray:
    """A 4x4 matrix, a sapien.Pose or a 7-vector (x, y, z, qw, qx, qy, qz) -> 7-vector."""
    if hasattr(pose, "p") and hasattr(pose, "q"):
        return np.concatenate([np.asarray(pose.p, float).reshape(3), np.asarray(pose.q, float).reshape(4)])
    pose = np.asarray(pose, float)
    if pose.shape == (4, 4):
        return np.concatenate([pose[:3, 3], mat2quat(pose[:3, :3])])
    if pose.shape == (7,):
        return pose
    raise ValueError(f"expected a 4x4 pose, a sapien.Pose or a 7-vector, got shape {pose.shape}")


@contextlib.contextmanager
def _quiet_stdout():
    """Silence mplib/OMPL's console chatter ("Invalid start state!" ...), printed from C++ as well as Python."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no real file descriptor (some notebook front-ends): leave output alone
        yield
        return
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), 1)
        try:
            with contextlib.redirect_stdout(devnull):
                yield
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)


def planning_urdf(agent) -> str:
    """The URDF mplib loads: the agent's own when an SRDF sits beside it, else ManiSkill's Panda.

    The scene's low-poly Panda (lowpoly.py) only decimates visual meshes; kinematics and collision meshes
    are the standard Panda's, so planning on the standard files is exact (and its SRDF exists).
    """
    own = str(agent.urdf_path)
    if os.path.exists(own.replace(".urdf", ".srdf")):
        return own
    from mani_skill.agents.robots.panda.panda import Panda

    return str(Panda.urdf_path)


class ArmPlanner:
    """mplib planner for the env's Panda; obstacles are point clouds in the world frame."""

    def __init__(self, env, config: PlannerConfig = PlannerConfig()):
        import mplib  # imported here: mplib loads pinocchio/ompl, which only planning needs

        base = env.unwrapped
        robot = base.agent.robot
        self.config = config
        self.time_step = float(base.control_timestep)
        urdf = planning_urdf(base.agent)
        self.planner = mplib.Planner(
            urdf=urdf,
            srdf=urdf.replace(".urdf", ".srdf"),
            user_link_names=[link.get_name() for link in robot.get_links()],
            user_joint_names=[joint.get_name() for joint in robot.get_active_joints()],
            move_group=MOVE_GROUP,
        )
        root = robot.pose.sp
        self.planner.set_base_pose(np.concatenate([root.p, root.q]))
        self.planner.joint_vel_limits = np.full(ARM_DOF, config.joint_vel_limit)
        self.planner.joint_acc_limits = np.full(ARM_DOF, config.joint_acc_limit)
        self._has_obstacles = False

    def set_obstacles(self, points: np.ndarray | None) -> None:
        """Replace the obstacle point cloud (None clears it)."""
        if points is None or len(points) == 0:
            self._has_obstacles = False
            return
        self.planner.update_point_cloud(np.asarray(points, float), radius=self.config.obstacle_radius)
        self._has_obstacles = True

    def ik(self, pose, qpos: np.ndarray, avoid_obstacles: bool = True) -> list[np.ndarray]:
        """Collision-free joint solutions (full qpos, 9-D) reaching `pose` with the TCP."""
        goal = self.planner.transform_goal_to_wrt_base(pose_to_vector(pose))
        self.planner.planning_world.set_use_point_cloud(avoid_obstacles and self._has_obstacles)
        status, solutions = self.planner.IK(goal, np.asarray(qpos, float).copy(), n_init_qpos=self.config.ik_restarts)
        return solutions if status == "Success" else []

    def plan_to(self, pose, qpos: np.ndarray, avoid_obstacles: bool = True, allow_rrt: bool = True) -> Plan:
        """Joint path from qpos (9-D) to a TCP pose: a straight screw motion first, RRTConnect if blocked."""
        target = pose_to_vector(pose)
        qpos = np.asarray(qpos, float).copy()
        use_pc = avoid_obstacles and self._has_obstacles
        result = self.planner.plan_screw(target, qpos.copy(), time_step=self.time_step, use_point_cloud=use_pc)
        if result["status"] == "Success":
            return Plan("ok", np.asarray(result["position"])[:, :ARM_DOF])
        if not allow_rrt:
            return Plan("plan_fail", np.zeros((0, ARM_DOF)), result["status"])
        goals = self.ik(target, qpos, avoid_obstacles)
        if not goals:
            return Plan("ik_fail", np.zeros((0, ARM_DOF)), "no collision-free IK solution")
        with _quiet_stdout():
            result = self.planner.plan_qpos_to_qpos(
                goals, qpos.copy(), time_step=self.time_step, planning_time=self.config.rrt_time, use_point_cloud=use_pc
            )
        if result["status"] != "Success":
            return Plan("plan_fail", np.zeros((0, ARM_DOF)), result["status"])
        return Plan("ok", np.asarray(result["position"])[:, :ARM_DOF])
