"""Where the Inspire hand's fingertips and thumb tip go as its drives close (issue 23 §2, the start of hand demos).

Sets the simulated hand's joints kinematically (the drives and the joints ManiSkill couples to them, no physics)
and prints the tips in the hand base frame (x across the fingers, index +x; y along them; the palm faces -z):

    python benchmarks/hand_geometry.py

What it showed (2026-12-18): with the thumb turned into opposition (yaw -1.3) its tip lies 10 cm in front of the
palm and rises toward it as the thumb's pitch closes (z -0.10 -> -0.025 m at y ~ 0.12); the fingertips sweep an
arc from (y 0.18, z -0.015) down to z -0.066 at curl -0.6 and back to y 0.06. The two paths cross near
(0.02, 0.125, -0.07): a pinch 7 cm below the palm, the thumb behind the object and the fingers hooking it from
the front. A palm-down hand whose thumb starts unpitched reaches 10 cm below its palm, so over an object on the
table the thumb lands on the table first: pre-pitch it (-0.2: 7 cm).
"""

from __future__ import annotations

import numpy as np


def main() -> None:
    import torch

    from lego_min.sim.embodiment import INSPIRE_LEFT
    from lego_min.sim.env import Placement, SceneConfig, make_env

    torch.set_num_threads(1)
    env = make_env(None, SceneConfig(cameras=()), embodiment="inspire_left", obs_mode="none")
    env.reset(seed=0, options={"placement": Placement(0.3, 0.3, 0.0)})  # the object out of the hand's way
    robot = env.unwrapped.agent.robot
    names = [joint.name for joint in robot.active_joints]
    links = robot.links_map

    def tips(thumb_yaw: float, thumb_pitch: float, curl: float) -> dict:
        # the coupled joints as ManiSkill's URDF mimics them (multiplier, offset)
        values = {"left_hand_thumb_CMC_yaw_joint": thumb_yaw, "left_hand_thumb_CMC_pitch_joint": thumb_pitch,
                  "left_hand_thumb_MCP_joint": 4 / 3 * thumb_pitch - 0.08144869842640205,
                  "left_hand_thumb_IP_joint": 2 / 3 * thumb_pitch - 0.040724349213201026}
        for finger in ("index", "middle", "ring", "pinky"):
            values[f"left_hand_{finger}_MCP_joint"] = curl
            values[f"left_hand_{finger}_PIP_joint"] = 1.06399 * curl - 0.167348
        qpos = np.array([values.get(name, 0.0) for name in names], dtype=np.float32)
        robot.set_qpos(torch.as_tensor(qpos[None]))
        hand = links[INSPIRE_LEFT.hand_link].pose.sp.inv()
        return {tip: (hand * links[f"left_hand_{tip}"].pose.sp).p for tip in ("thumb_tip", "index_tip", "middle_tip")}

    print("hand base frame: x across the fingers (index +x), y along them, the palm faces -z; metres")
    for yaw in (0.0, -0.4, -0.8, -1.3):
        print(f"thumb yaw {yaw:+.2f} (pitch -0.2): thumb tip {np.round(tips(yaw, -0.2, 0.0)['thumb_tip'], 3)}")
    for pitch in (0.0, -0.1, -0.2, -0.3, -0.4, -0.48):
        print(f"thumb pitch {pitch:+.2f} (yaw -1.3): thumb tip {np.round(tips(-1.3, pitch, 0.0)['thumb_tip'], 3)}")
    for curl in (0.0, -0.3, -0.6, -0.9, -1.1, -1.34):
        at = tips(-1.3, 0.0, curl)
        print(f"finger curl {curl:+.2f}: index tip {np.round(at['index_tip'], 3)}, middle tip {np.round(at['middle_tip'], 3)}")
    env.close()


if __name__ == "__main__":
    main()
