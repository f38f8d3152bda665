"""The ManiSkill side of lego-min (chapter 2): the LegoPick-v1 scene, its objects and cameras.

Names are imported on first use, so `import lego_min.sim` stays cheap (no SAPIEN / ManiSkill start-up).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    # scene (env.py, objects.py, cameras.py, observation.py)
    "Observation": "lego_min.sim.observation",
    "observe": "lego_min.sim.observation",
    "render_camera_grid": "lego_min.sim.observation",
    "ENV_ID": "lego_min.sim.env",
    "LegoPickEnv": "lego_min.sim.env",
    "SceneConfig": "lego_min.sim.env",
    "Placement": "lego_min.sim.env",
    "evaluation_grid": "lego_min.sim.env",
    "make_env": "lego_min.sim.env",
    "ObjectSpec": "lego_min.sim.objects",
    "ycb16_ids": "lego_min.sim.objects",
    "collision_mesh": "lego_min.sim.objects",
    "stable_poses": "lego_min.sim.objects",
    "POLICY_CAMERAS": "lego_min.sim.cameras",
    "ALL_CAMERAS": "lego_min.sim.cameras",
    # demonstrations (grasps.py, planner.py, demos.py, collect.py, recording.py, replay.py, dataset.py)
    "GraspConfig": "lego_min.sim.grasps",
    "Grasp": "lego_min.sim.grasps",
    "sample_grasps": "lego_min.sim.grasps",
    "is_antipodal": "lego_min.sim.grasps",
    "ArmPlanner": "lego_min.sim.planner",
    "PlannerConfig": "lego_min.sim.planner",
    "DemoConfig": "lego_min.sim.demos",
    "CollectConfig": "lego_min.sim.collect",
    "collect_demos": "lego_min.sim.collect",
    "plan_and_execute": "lego_min.sim.demos",
    "render_observations": "lego_min.sim.replay",
    "DemoDataset": "lego_min.sim.dataset",
    "DatasetError": "lego_min.sim.recording",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'lego_min.sim' has no attribute {name!r}")
