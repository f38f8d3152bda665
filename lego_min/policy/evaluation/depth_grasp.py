"""`lego-min eval --policy depth-grasp`: the classical pipeline, no learning, on the evaluation's own trials.

What a roboticist would try before training anything (issue 42): at the first step of a trial the two fixed
cameras' depth is rendered, the target's masked pixels (the simulator's mask, or `--mask-source box` as the
robustness study prompts it) are lifted to a world-frame cloud, the cloud becomes a 2.5-D surface
(`lego_min.sim.depth_cloud`), the demos' grasp choice ranks grasps on that surface and the demos' planner
executes the first plannable one, once. Nothing of the true mesh or pose reaches the choice or the plan: the
planner's obstacles are the observed surface too. The trial is the evaluation's (same objects, placements,
yaws, reset seeds) and so is the success rule (the env's: lifted above the success height and held).

The cameras look once; the plan is executed in a twin of the evaluation's env without cameras, reset with the
same seed and placement (the demonstrator's way), since rendering two cameras at every step of a plan the
baseline never looks at again would cost 10x the trial. The twin's object pose is checked against the camera
env's before anything is executed.

The demonstrator (`lego-min demonstrator`) runs the same choice and planner from the true mesh: the two side
by side say what seeing the object through two cameras costs.
"""

from __future__ import annotations

import time

import numpy as np

from lego_min.errors import UserError
from lego_min.sim.cameras import POLICY_CAMERAS

DEPTH_GRASP = "depth-grasp"  # EvalConfig.policy: this baseline; "checkpoint": a trained policy
OBS_MODE = "rgb+depth+segmentation"  # the colour is for a box-prompted mask, the depth for the cloud
# the camera env and its twin must hold the object where the other does: a wrong scene is centimetres off
POSE_TOLERANCE_M, POSE_TOLERANCE_DEG = 0.002, 2.0


def demo_config(grasp_choice: str, max_steps: int):
    """The demos' settings (their grasp choice, planner and timings), within the evaluation's time limit."""
    from lego_min.sim.demos import DemoConfig, GRASP_CHOICES

    if grasp_choice not in GRASP_CHOICES:
        raise UserError(f"--depth-grasp-choice {grasp_choice!r} is not one of {GRASP_CHOICES}")
    return DemoConfig(grasp_choice=grasp_choice, max_episode_steps=min(DemoConfig.max_episode_steps, int(max_steps)))


def observed_surface(observation, mask_source=None, seed: int = 0, cameras=POLICY_CAMERAS, table_z: float = 0.0):
    """(the extruded surface of the target as the cameras' depth shows it, the cloud's size) of one Observation.

    `mask_source` (lego_min.vision.masks) makes each camera's mask from its image as the policies' evaluation
    does at its first step (the same frame keys); None: the simulator's mask. Raises UserError when the
    cameras see too little of the target to build a surface."""
    from lego_min.sim.depth_cloud import extruded_surface, target_cloud

    views = []
    for i, cam in enumerate(cameras):
        if cam not in observation.depth or cam not in observation.camera_params:
            raise UserError(f"camera {cam!r} gave no depth or pose: make the env with obs_mode={OBS_MODE!r}")
        mask = observation.mask[cam]
        if mask_source is not None:
            mask = mask_source(observation.rgb[cam], gt_mask=mask, frame_key=seed * 1000 + i)
        params = observation.camera_params[cam]
        views.append((observation.depth[cam], mask, params["intrinsic_cv"], params["extrinsic_cv"]))
    cloud = target_cloud(views, table_z)
    return extruded_surface(cloud, table_z), len(cloud)


def acting_twin(spec, scene, max_steps: int):
    """The evaluation env's twin without cameras or rendering, where the baseline's plan is executed."""
    import dataclasses

    from lego_min.sim.env import make_env

    return make_env(spec, dataclasses.replace(scene, cameras=()), obs_mode="none", render_mode=None,
                    max_episode_steps=int(max_steps) + 1)


def run_depth_grasp_episode(env, twin, planner, placement, seed: int, demo, mask_source=None,
                            cameras=POLICY_CAMERAS) -> dict:
    """One trial of the baseline: reset, look once in `env`, choose, plan and execute once in `twin` (the same
    scene without cameras: `acting_twin`). The result has the policies' keys (success, steps, time split) and
    the baseline's own: `outcome` ("ok" or the demos' failure reason: no_cloud, no_grasp, plan_fail,
    approach_fail, lift_plan_fail, slipped, missed), the grasp centre and the cloud's size."""
    from lego_min.sim.demos import object_pose_matrix, ordered_candidates, plan_and_execute
    from lego_min.sim.observation import observe

    t0 = time.perf_counter()
    obs, _ = env.reset(seed=seed, options={"placement": placement})
    twin.reset(seed=seed, options={"placement": placement})
    seen, acted = object_pose_matrix(env), object_pose_matrix(twin)
    # the cameras' scene and the acting scene must be one scene: the object settles on reset, and the two settle
    # alike to a few hundredths of a millimetre and a fraction of a degree, not to the last bit
    turned = np.degrees(np.arccos(np.clip((np.trace(seen[:3, :3].T @ acted[:3, :3]) - 1) / 2, -1.0, 1.0)))
    if np.linalg.norm(seen[:3, 3] - acted[:3, 3]) > POSE_TOLERANCE_M or turned > POSE_TOLERANCE_DEG:
        raise RuntimeError(f"the acting env placed the object at {acted[:3, 3]}, the cameras' env at {seen[:3, 3]}: "
                           "the two envs of the depth-grasp baseline disagree (a scene option not passed to both?)")
    observation = observe(env, obs)
    t1 = time.perf_counter()
    result = {"success": False, "steps": 0, "sum_reward": None, "max_reward": None, "grasp_center": None,
              "cloud_points": 0}
    try:
        surface, result["cloud_points"] = observed_surface(observation, mask_source, seed, cameras)
    except UserError:  # nothing to grasp: the trial fails as a policy's would that never closes
        surface = None
    t2 = time.perf_counter()
    if surface is None:
        return {**result, "outcome": "no_cloud", "env_s": t1 - t0, "encoder_s": t2 - t1, "policy_s": 0.0}
    rng = np.random.default_rng(seed)
    candidates = ordered_candidates(demo.grasp_choice, surface.mesh, surface.center_of_mass, demo.grasp, rng, seed)
    if not candidates:
        return {**result, "outcome": "no_grasp", "env_s": t1 - t0, "encoder_s": t2 - t1,
                "policy_s": time.perf_counter() - t2}
    executed = plan_and_execute(twin, planner, candidates, demo, rng, obstacle_mesh=surface.mesh)
    grasp = executed.grasp
    return {
        **result,
        "success": bool(executed.success),
        "steps": int(executed.steps),
        "outcome": executed.reason,
        "grasp_center": None if grasp is None else [round(float(v), 4) for v in grasp.center],
        "env_s": t1 - t0 + executed.sim_seconds,
        "encoder_s": t2 - t1,  # the cloud and its surface: this baseline's "perception"
        "policy_s": time.perf_counter() - t2 - executed.sim_seconds,  # grasp ranking and motion planning
    }
