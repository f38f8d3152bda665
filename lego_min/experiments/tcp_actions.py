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

The conversions live in lego_min.policy.hand_poses (the course's anchored action frame uses them too).
"""

from __future__ import annotations

from lego_min.policy.actions import ActionCodec, register_codec
from lego_min.policy.hand_poses import REST_JOINTS, REST_QUATERNION, joints_to_tcp, tcp_to_joints  # noqa: F401

@register_codec
class TcpCodec(ActionCodec):
    """Targets: the joint targets' hand poses; decoded by inverse kinematics from the measured joints."""

    name = "tcp"

    def episode(self, source, episode_id, state, action):
        return state, joints_to_tcp(action)

    def decode(self, chunk, state):
        return tcp_to_joints(chunk, state[:7])
