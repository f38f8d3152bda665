"""One closed-loop episode: render, encode, act every step; run each chunk open loop between replans."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from lego_min.errors import UserError
from lego_min.policy.evaluation.protocol import chunk_schedule, executed_action
from lego_min.sim.observation import to_bool, to_float  # numpy only: the env's flags and numbers as Python values


def placement_dict(placement) -> dict:
    """A grid placement as JSON-ready numbers (eval_info's placement_pose)."""
    if dataclasses.is_dataclass(placement):
        return {k: float(v) if np.isscalar(v) else v for k, v in dataclasses.asdict(placement).items()}
    return {"value": repr(placement)}


def run_episode(
    env, runner, placement, seed: int, execute_steps: int, max_steps: int, record: bool = False, video_stride: int = 2,
    binarize_gripper: bool = False, on_chunk=None, mask_source=None, on_step=None,
) -> dict:
    """Run one closed-loop trial; returns success, steps, sum_reward, a time split and (if record) video frames.

    The runner sees every step (its C-step history must be consecutive, as in training); the chunk it
    returns is used only at the replanning steps of `chunk_schedule`. `on_chunk(t, chunk)`, if given, is
    called with each chunk taken (benchmarks/chunk_consistency.py compares successive ones); `on_step(t, action)`
    just before step t executes `action`, with the env still in the state observation t was rendered in
    (lego_min.experiments.dagger keeps the visited states). `mask_source`
    (lego_min.vision.masks) makes the target's mask from the image and the simulator's mask (default: the
    simulator's mask itself).
    """
    from lego_min.sim.observation import observe

    cameras = runner.cameras
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=seed, options={"placement": placement})
    runner.reset()
    timing = {"env_s": time.perf_counter() - t0, "encoder_s": 0.0, "policy_s": 0.0}
    frames: list[np.ndarray] = []
    chunk = None
    success, sum_reward, max_reward, steps, diverged = False, 0.0, -math.inf, 0, None
    trace = GraspTrace(env)
    for t in range(max_steps):
        t0 = time.perf_counter()
        observation = observe(env, obs)  # the images rendered by the last reset/step
        rgb = {cam: observation.rgb[cam] for cam in cameras}
        mask = {cam: observation.mask[cam] for cam in cameras}
        if mask_source is not None:  # e.g. the ground-truth box perturbed to an IoU: the paper's mask-noise test
            mask = {cam: mask_source(rgb[cam], gt_mask=mask[cam], frame_key=seed * 1000 + t * 8 + i)
                    for i, cam in enumerate(cameras)}
        features = runner.encode(rgb, mask)
        t1 = time.perf_counter()
        _, action_ix = chunk_schedule(t, execute_steps)
        if action_ix == 0:  # a new chunk starts: predict; in between the runner only extends its history
            chunk = np.asarray(runner.act_features(features, observation.state))
            if execute_steps > len(chunk):
                raise UserError(f"execute_steps={execute_steps} is longer than the policy's chunk K={len(chunk)}")
            if on_chunk is not None:
                on_chunk(t, chunk)
        else:
            runner.observe_features(features, observation.state)
        t2 = time.perf_counter()
        action = executed_action(chunk[action_ix], binarize_gripper)
        if not np.all(np.isfinite(action)):
            # the physics diverged (a hand pressed into the table can do it: the state turns NaN) or the policy
            # answered NaN: the trial ends there, a failure, instead of ending the whole evaluation
            diverged = not np.all(np.isfinite(observation.state))
            steps = t
            break
        if on_step is not None:
            on_step(t, action)
        obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
        t3 = time.perf_counter()
        timing["encoder_s"] += t1 - t0
        timing["policy_s"] += t2 - t1
        timing["env_s"] += t3 - t2  # physics and the rendering of the next observation
        steps = t + 1
        trace.after_step(action, steps)
        if reward is not None:
            sum_reward += to_float(reward)
            max_reward = max(max_reward, to_float(reward))
        if record and t % max(1, video_stride) == 0:
            frames.append(np.concatenate([rgb[cam] for cam in cameras], axis=1))
        success = to_bool(info["success"])
        if success or to_bool(truncated):
            break
    result = {"success": success, "steps": steps, "sum_reward": sum_reward,
              "max_reward": max_reward if steps else None, **trace.summary(), **timing}
    if diverged is not None:  # ended by a non-finite action: True when the simulated state itself was not finite
        result["diverged"] = diverged
    if record:
        result["frames"] = frames
    return result


class GraspTrace:
    """Where a trial went wrong: how close the gripper came, where it was when the policy first commanded it
    closed (the object's centre of mass relative to the TCP, in the world frame), and how high the object rose.

    Reads the TCP and the target's centre of mass from LegoPick-v1 (a mesh's origin can lie far from its
    centre of mass: 2.5 cm on average for ycb16, 10.5 cm for the drill); an env without them yields no
    diagnostics.
    """

    def __init__(self, env):
        base = env.unwrapped
        self._tcp = getattr(getattr(base, "agent", None), "tcp", None)
        self._object_com = getattr(base, "_object_com", None)
        self.enabled = self._tcp is not None and self._object_com is not None
        self.start_z = self._positions()[1][2] if self.enabled else None
        self.min_distance, self.max_lift, self.close_offset, self.close_step = math.inf, 0.0, None, None

    def _positions(self) -> tuple[np.ndarray, np.ndarray]:
        from lego_min.sim.observation import first_env_numpy  # first env of a batched tensor, as numpy

        return first_env_numpy(self._tcp.pose.p).astype(np.float64), first_env_numpy(self._object_com()).astype(np.float64)

    def after_step(self, action: np.ndarray, step: int) -> None:
        """Record the poses after control step `step` (1-based), which executed `action`."""
        if not self.enabled:
            return
        tcp, obj = self._positions()
        self.min_distance = min(self.min_distance, float(np.linalg.norm(obj - tcp)))
        self.max_lift = max(self.max_lift, float(obj[2] - self.start_z))
        if self.close_offset is None and float(action[-1]) < 0:  # gripper command: +1 open, -1 closed
            self.close_offset, self.close_step = (obj - tcp).round(4).tolist(), step

    def summary(self) -> dict:
        if not self.enabled:
            return {}
        return {"min_tcp_distance_m": round(self.min_distance, 4), "max_lift_m": round(self.max_lift, 4),
                "close_step": self.close_step, "close_offset_m": self.close_offset}
