"""More families of scripted hand grasps, in physics (issue 23 §2, after `hand_grasp_search.py`'s pinch).

`lego_min.sim.hand_demos`' palm-down pinch lifted 1 of 1,296 trials. This script measures the designs tried
next, on the same four primitives as `hand_grasp_search.py` (a 4 cm cube, a 5 cm sphere, a 5 x 8 cm cylinder
standing, a 12 x 4 x 3 cm bar) and, for the side cages, on the course's training toys:

- `side-cage`: the hand turned on its side (palm vertical, fingers horizontal, the index finger lowest, 2 cm
  above the table) and lowered from above so that the object stands between the thumb, turned into opposition
  and held straight as a peg 10-12 cm along the palm, and the fingertips; the fingers then curl and press the
  object against the peg, squeezing it horizontally along the footprint's short axis, and the hand lifts. It
  removes the table from the pinch's way: palm down, the 10 cm thumb meets the table before the fingertips reach
  the object's middle.
- `side-cage-fit`: the side cage placed per object: of 24 hand yaws and squeeze centres on a 1.5 cm grid over the
  footprint, the placement nearest the centre of mass where no surface point lies where the hand, the thumb peg or
  the fingertips' descent will be and some part stands in the cage (no physics); a trial without one is skipped.
- `palm-wrap`: a power grasp against the palm. The hand on its side with the thumb up (the pinky lowest, 1.2-2 cm
  above the table), the palm facing the object from 0.5-1.5 cm; it comes in horizontally along the palm's normal,
  the fingers curl fully around the object's far side and press it into the palm, and the thumb swings down over
  its top. The object sits 6-10 cm along the fingers from the hand base.
- `tilted-pinch`: `lego_min.sim.hand_demos`' grasp (the collection's): the thumb's tip against the index and middle
  fingertips, the hand tilted (fingers about 45 degrees down) so that the line along which those tips close is
  level, at the object's mid-height and across its footprint's short axis, the rest of the hand above it; 18
  settings of where the object sits on that line, the tilt and how far the drives close.
- `random`: the hand's orientation (the fingers tilted down 0-80 degrees, rolled about their own axis up to
  +-103 degrees, along or across the short axis), where the object's centre of mass sits in the hand frame, the
  thumb's yaw and pre-pitch, how far fingers and thumb close and in which order, drawn at random; settings whose
  open hand would reach into the table are skipped before any physics. The approach comes along the palm's
  normal from 6 cm and 3 cm above.

Every trial: reach above, descend, close, lift 0.34 m, hold; success is the env's rule (held above 0.3 m).
No cameras: about 1.5 s a trial. Writes one JSON with every trial's outcome and the successes per shape:

    python benchmarks/hand_grasp_families.py --family side-cage --out results/hand/side-cage.json
    python benchmarks/hand_grasp_families.py --family side-cage --toys data/runs/course/toys/toys.json --n-toys 40 \
        --out results/hand/side-cage-toys.json
    python benchmarks/hand_grasp_families.py --family side-cage-fit --toys data/runs/course/toys/toys.json --n-toys 40 \
        --out results/hand/side-cage-fit-toys.json
    python benchmarks/hand_grasp_families.py --family palm-wrap --out results/hand/palm-wrap.json
    python benchmarks/hand_grasp_families.py --family random --settings 150 --out results/hand/random-search.json
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

BENCHMARKS = Path(__file__).resolve().parent
REPO = BENCHMARKS.parent
sys.path.insert(0, str(BENCHMARKS))
from hand_grasp_search import SHAPES  # noqa: E402  the same four primitives as the pinch's grid

SIDE_CAGE_GRID = {
    "reach": (0.135, 0.15),  # m along the fingers from the hand base to the object's centre (the peg: 0.10-0.12)
    "depth": (0.05, 0.065),  # m in front of the palm, at least (more where the object reaches toward the palm)
    "thumb_close": (-0.2, -0.4),
    "finger_close": (-0.8, -1.2),
}
# one of the three settings that lifted the 4 cm cube at both placements (results/hand/side-cage.json)
SIDE_CAGE_TOY_SETTING = {"reach": 0.135, "depth": 0.05, "thumb_close": -0.2, "finger_close": -0.8}
INDEX_HEIGHT = 0.02  # m: the lowest finger's line above the table (1.2 cm let fingers into the table and fling objects)
INDEX_OFFSET = 0.03  # m: the index finger lies this far along the hand base's x axis


def _ry(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rx(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def side_cage_pose(vertices: np.ndarray, com: np.ndarray, reach: float, depth: float) -> np.ndarray:
    """4x4 hand base pose of the side cage: palm vertical, fingers along the footprint's short axis, index lowest."""
    from lego_min.sim.hand_demos import grasp_yaw

    rotation = _side_rotation(grasp_yaw(vertices))
    toward_palm = float(((vertices - com) @ rotation[:, 2]).max())  # how far the object reaches toward the palm
    in_hand = np.array([INDEX_HEIGHT + INDEX_OFFSET - com[2], reach, -min(max(toward_palm + 0.01, depth), 0.075)])
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = com - rotation @ in_hand
    return pose


# Where the side cage's hand is, in its base frame (x down, y along the fingers, the palm facing -z), for the fit:
PEG_Y = 0.118  # the thumb peg's far side along the fingers: no object between the wrist and here, in front of the palm
PEG_DEPTH = 0.105  # how far in front of the palm the peg reaches
PALM_SLAB = 0.025  # the palm and the straight fingers: no object this close in front of the palm (or behind it)
TIPS_Y = 0.17  # beyond this along the fingers the fingertips come down, to HOOK_DEPTH in front of the palm
HOOK_DEPTH = 0.075
CAGE = ((0.12, 0.17), (-0.075, -0.03), (0.01, 0.05))  # y, z in the hand; world height: where the cage must hold


def side_cage_fit_pose(com: np.ndarray, surface: np.ndarray, reach: float = 0.135, depth: float = 0.05,
                       yaws: int = 24, spacing: float = 0.015) -> np.ndarray | None:
    """The side cage placed per object: of the hand yaws (every 15 degrees) and squeeze centres on a grid over the
    footprint, those where no surface point lies where the hand, the peg or the fingertips' descent will be and
    some part stands in the cage; the one nearest the centre of mass. None when no placement fits."""
    lo, hi = surface[:, :2].min(0), surface[:, :2].max(0)
    xs, ys = np.arange(lo[0], hi[0] + 1e-9, spacing), np.arange(lo[1], hi[1] + 1e-9, spacing)
    centres = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    centres = centres[np.argsort(np.linalg.norm(centres - com[:2], axis=1))]
    height = surface[:, 2]
    in_band = (height > CAGE[2][0]) & (height < CAGE[2][1])
    above_floor = height > 0.008  # the hand's lowest finger runs 1.1 cm above the table: a thin plate can pass under it
    rotations = [_side_rotation(2 * math.pi * k / yaws) for k in range(yaws)]
    for centre in centres:
        for rotation in rotations:
            base = np.array([*centre, 0.0]) - rotation @ np.array([0.0, reach, -depth])
            base[2] = INDEX_HEIGHT + INDEX_OFFSET
            q = (surface - base) @ rotation  # the points in the hand frame
            y, z = q[:, 1], q[:, 2]
            near_hand = (z < 0.03) & (y > -0.1) & above_floor  # the back of the hand is at z ~ 0.03, the wrist at y < 0
            blocked = near_hand & (((y < PEG_Y) & (z > -PEG_DEPTH)) | ((z > -PALM_SLAB) & (y < TIPS_Y + 0.02))
                                   | ((y >= TIPS_Y) & (y < TIPS_Y + 0.03) & (z > -HOOK_DEPTH)))
            if blocked.any():
                continue
            caged = in_band & (y > CAGE[0][0]) & (y < CAGE[0][1]) & (z > CAGE[1][0]) & (z < CAGE[1][1])
            if caged.sum() < 20:
                continue
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = rotation, base
            return pose
    return None


def _side_rotation(yaw: float) -> np.ndarray:
    """The side cage's hand orientation: fingers along `yaw`, palm vertical, base x down (the index finger lowest)."""
    from lego_min.sim.hand_demos import palm_down

    return palm_down(yaw) @ _ry(math.pi / 2)


PALM_WRAP_GRID = {
    "reach": (0.06, 0.08, 0.10),  # m along the fingers from the hand base to the object's centre
    "gap": (0.005, 0.015),  # m between the palm's plane and the object's nearest point
    "pinky_height": (0.012, 0.02),  # m: the lowest finger's line above the table
    "thumb_close": ((-0.6, -0.2), (-1.0, -0.3), (-1.3, -0.4)),  # thumb yaw, pitch at the end (from 0, 0: beside the index)
}
PINKY_OFFSET = 0.033  # m: the pinky lies this far along the hand base's -x axis


def palm_wrap_trial(trials: HandTrials, setting: dict) -> dict:
    from lego_min.sim.demos import object_world_mesh
    from lego_min.sim.hand_demos import grasp_yaw, palm_down

    mesh, com = object_world_mesh(trials.env)
    rotation = palm_down(grasp_yaw(mesh.vertices)) @ _ry(-math.pi / 2)  # fingers along the yaw, base x up, palm sideways
    toward_palm = float(((mesh.vertices - com) @ rotation[:, 2]).max())
    in_hand = np.array([com[2] - (setting["pinky_height"] + PINKY_OFFSET), setting["reach"], -(toward_palm + setting["gap"])])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, com - rotation @ in_hand
    thumb_yaw, thumb_pitch = setting["thumb_close"]
    approach = rotation[:, 2] * 0.06 + np.array([0.0, 0.0, 0.01])  # from behind the back of the hand, a little high
    return trials.attempt(pose, (0.0, 0.0, 0, 0, 0, 0), (thumb_yaw, thumb_pitch, -1.34, -1.34, -1.34, -1.34), approach)


TILTED_PINCH_GRID = {
    "shift": (-0.01, 0.0, 0.01),  # m: the object's centre from the tips' meeting point, toward the fingertips
    "tilt": (-0.15, 0.0, 0.15),  # rad about the hand's x axis from the pinch line lying level (+: fingertips lower)
    "squeeze": ((-0.35, -0.7), (-0.45, -0.9)),  # thumb pitch and finger curl at the end of the closing
}


MAX_PART_WIDTH = 0.07  # m: --target part takes a part wider than this across its short axis only if none is narrower


def object_parts(env) -> list[np.ndarray]:
    """The target's parts as world points: each primitive's surface for a toy, the whole surface otherwise."""
    import trimesh

    from lego_min.sim.demos import object_pose_matrix, object_world_mesh
    from lego_min.toys import Toy
    from lego_min.toys.meshes import COARSE, primitive_mesh

    spec = env.unwrapped.obj_spec
    if spec.source != "toy":
        return [object_world_mesh(env)[0].vertices]
    pose = object_pose_matrix(env)
    return [trimesh.transform_points(primitive_mesh(p, COARSE).vertices, pose) for p in Toy.from_dict(spec.toy_dict).primitives]


def pinched_part(parts: list[np.ndarray], center_of_mass: np.ndarray,
                 max_width: float = MAX_PART_WIDTH) -> tuple[np.ndarray, np.ndarray]:
    """(points, centre) of the part `--target part` pinches: of the parts narrow enough across their footprint's
    short axis (all of them if none is), the one whose centre lies nearest the centre of mass in the table's plane."""
    from lego_min.sim.grasps import footprint_axes

    def width(points):
        axis, _ = footprint_axes(points)
        return float(np.ptp(points[:, :2] @ axis[:2]))

    def centre(points):
        return (points.min(axis=0) + points.max(axis=0)) / 2

    narrow = [p for p in parts if width(p) <= max_width] or list(parts)
    best = min(narrow, key=lambda p: float(np.linalg.norm((centre(p) - center_of_mass)[:2])))
    return best, centre(best)


def tilted_pinch_trial(trials: HandTrials, setting: dict) -> dict:
    """`lego_min.sim.hand_demos`' tilted pinch (the collection's grasp) at one setting of its shift, tilt and squeeze."""
    from dataclasses import replace

    from lego_min.sim.demos import object_world_mesh
    from lego_min.sim.hand_demos import HandGraspConfig, grasp_pose

    mesh, com = object_world_mesh(trials.env)
    thumb_pitch, finger_curl = setting["squeeze"]
    config = replace(HandGraspConfig(), shift=setting["shift"], tilt=setting["tilt"],
                     closed=(-1.3, thumb_pitch, *[finger_curl] * 4))
    points, centre = mesh.vertices, com
    if setting.get("target", "com") == "part":
        points, centre = pinched_part(object_parts(trials.env), com)
    pose = grasp_pose(points, centre, config)
    if trials.lowest_point(pose, config.preshape) < 0.004:
        return {"skipped": "the open hand reaches into the table"}
    return trials.attempt(pose, config.preshape, config.closed, np.array([0.0, 0.0, config.above]))


def random_setting(rng: np.random.Generator) -> dict:
    return {"tilt": float(rng.uniform(0, 1.4)), "roll": float(rng.uniform(-1.8, 1.8)),
            "across": bool(rng.integers(2)),
            "in_hand": [float(rng.uniform(-0.03, 0.05)), float(rng.uniform(0.04, 0.17)), float(rng.uniform(-0.10, -0.015))],
            "thumb_yaw": float(rng.uniform(-1.3, 0.0)), "thumb_prepitch": float(rng.uniform(-0.3, 0.0)),
            "thumb_close": float(rng.uniform(-0.5, -0.1)), "finger_close": float(rng.uniform(-1.34, -0.4)),
            "order": str(rng.choice(["together", "fingers_first", "thumb_first"]))}


def random_pose(vertices: np.ndarray, com: np.ndarray, setting: dict) -> np.ndarray:
    from lego_min.sim.hand_demos import grasp_yaw, palm_down

    yaw = grasp_yaw(vertices) + (math.pi / 2 if setting["across"] else 0.0)
    rotation = palm_down(yaw) @ _rx(-setting["tilt"]) @ _ry(setting["roll"])
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = com - rotation @ np.asarray(setting["in_hand"])
    return pose


class HandTrials:
    """One env with the Inspire hand; `attempt` runs one scripted grasp on the object as it lies."""

    def __init__(self, sim_freq: int | None = None, finger_force_limit: float | None = None,
                 solver_iterations: tuple[int, int] | None = None, armature: tuple[float, float] | None = None):
        import torch

        from lego_min.sim.env import SceneConfig, make_env

        torch.set_num_threads(1)
        # sim_freq: physics steps a second (ManiSkill's default 100, five per 20 Hz control step)
        sim_config = {"sim_freq": sim_freq} if sim_freq else {}
        if solver_iterations:  # PhysX's position and velocity iterations (ManiSkill's: 15 and 1)
            sim_config["scene_config"] = {"solver_position_iterations": solver_iterations[0],
                                          "solver_velocity_iterations": solver_iterations[1]}
        physics = {"sim_config": sim_config} if sim_config else {}
        from lego_min.sim.embodiment import INSPIRE_LEFT

        # the six drives' largest torque (N m): the env sets the body's cap at every load of the hand
        body = INSPIRE_LEFT if finger_force_limit is None else dataclasses.replace(INSPIRE_LEFT, drive_force_limit=finger_force_limit)
        self.env = make_env(None, SceneConfig(cameras=()), embodiment=body, obs_mode="none", **physics)
        self.body = self.env.unwrapped.body
        self.armature = armature
        self._hand_loaded()

    def load(self, spec) -> None:
        """Put `spec` on the table. A new object rebuilds the scene, and with it the hand's articulation: what is
        set on the hand's joints is set again, on the new one."""
        self.env.reset(seed=0, options={"object": spec})
        self._hand_loaded()

    def _hand_loaded(self) -> None:
        self.robot = self.env.unwrapped.agent.robot
        self.names = [joint.name for joint in self.robot.active_joints]
        if self.armature is not None:  # joint-space inertia added to the base's and the hand's joints (ManiSkill's: 0)
            for joint in self.robot.active_joints:
                value = self.armature[0] if joint.name.startswith("root") else self.armature[1]
                joint._objs[0].set_armature(np.array([value], dtype=np.float32))

    def lowest_point(self, pose: np.ndarray, drives: np.ndarray) -> float:
        """The lowest link origin of the hand set kinematically at `pose` with `drives` (the sim state restored)."""
        import torch

        from lego_min.sim.embodiment import floating_base_joints

        thumb_yaw, thumb_pitch, *fingers = drives
        values = dict(zip(self.names[:6], floating_base_joints(self.body, pose)))
        values.update({"left_hand_thumb_CMC_yaw_joint": thumb_yaw, "left_hand_thumb_CMC_pitch_joint": thumb_pitch,
                       "left_hand_thumb_MCP_joint": 4 / 3 * thumb_pitch - 0.0814487,  # ManiSkill's mimic joints
                       "left_hand_thumb_IP_joint": 2 / 3 * thumb_pitch - 0.0407243})
        for finger, curl in zip(("index", "middle", "ring", "pinky"), fingers):
            values[f"left_hand_{finger}_MCP_joint"] = curl
            values[f"left_hand_{finger}_PIP_joint"] = 1.06399 * curl - 0.167348
        state = self.env.unwrapped.get_state_dict()
        self.robot.set_qpos(torch.tensor([[values.get(name, 0.0) for name in self.names]], dtype=torch.float32))
        low = min(float(link.pose.p[0, 2]) for name, link in self.robot.links_map.items() if name.startswith("left_hand"))
        self.env.unwrapped.set_state_dict(state)
        return low

    def attempt(self, pose: np.ndarray, preshape, closed, approach: np.ndarray, order: str = "together") -> dict:
        from lego_min.sim.embodiment import floating_base_joints

        preshape, closed = np.asarray(preshape, float), np.asarray(closed, float)
        above = pose.copy()
        above[:3, 3] += approach
        here = self.env.unwrapped.hand_pose.sp.to_transformation_matrix()
        start_xy = np.asarray(self.env.unwrapped.obj.pose.p[0, :2]).copy()
        start, over, at = (floating_base_joints(self.body, m) for m in (here, above, pose))
        info = {}

        def step(joints, drives):
            nonlocal info
            _, _, _, _, info = self.env.step(np.concatenate([joints, drives]).astype(np.float32))

        for t in np.linspace(0, 1, 16)[1:]:
            step(start + t * (over - start), t * preshape)
        for t in np.linspace(0, 1, 13)[1:]:
            step(over + t * (at - over), preshape)
        for _ in range(3):
            step(at, preshape)
        first = preshape.copy()
        if order == "fingers_first":
            first[2:] = closed[2:]
        elif order == "thumb_first":
            first[:2] = closed[:2]
        else:
            first = closed
        for t in np.linspace(0, 1, 9)[1:]:
            step(at, preshape + t * (first - preshape))
        for t in np.linspace(0, 1, 7)[1:]:
            step(at, first + t * (closed - first))
        for _ in range(4):
            step(at, closed)
        held_when_closed = bool(np.asarray(info["grasped"]).reshape(-1)[0])
        top = pose.copy()
        top[2, 3] += 0.34
        lifted = floating_base_joints(self.body, top)
        highest = -math.inf
        for t in np.linspace(0, 1, 41)[1:]:
            step(at + t * (lifted - at), closed)
            highest = max(highest, float(np.asarray(info["object_height"]).reshape(-1)[0]))
        for _ in range(8):
            step(lifted, closed)
        # a solver blow-up throws the object (often with the hand) up or away, a lift brings it 0.34 m up
        moved = float(np.linalg.norm(np.asarray(self.env.unwrapped.obj.pose.p[0, :2]) - start_xy))
        return {"held_when_closed": held_when_closed, "highest_m": round(highest, 3),
                "flung": bool(highest > 1.0 or moved > 1.0),
                "success": bool(np.asarray(info["success"]).reshape(-1)[0])}


def primitive_specs() -> dict:
    from lego_min.sim.objects import ObjectSpec
    from lego_min.toys import Primitive, Toy

    return {name: ObjectSpec.toy(Toy(toy_id=name, seed=0, color="red", primitives=[Primitive(k, p) for k, p in parts]))
            for name, parts in SHAPES.items()}


def placements(n: int):
    from lego_min.sim.env import Placement

    rng = np.random.default_rng(0)
    return [Placement(float(x), float(y), float(yaw)) for x, y, yaw in
            zip(rng.uniform(-0.05, 0.05, n), rng.uniform(-0.05, 0.05, n), rng.uniform(0, 2 * np.pi, n))]


def side_cage_trial(trials: HandTrials, setting: dict) -> dict:
    from lego_min.sim.demos import object_world_mesh

    mesh, com = object_world_mesh(trials.env)
    return _side_cage_attempt(trials, mesh, side_cage_pose(mesh.vertices, com, setting["reach"], setting["depth"]), setting)


def side_cage_fit_trial(trials: HandTrials, setting: dict) -> dict:
    import trimesh

    from lego_min.sim.demos import object_world_mesh

    mesh, com = object_world_mesh(trials.env)
    surface = np.concatenate([mesh.vertices, trimesh.sample.sample_surface(mesh, 3000, seed=0)[0]])
    pose = side_cage_fit_pose(com, surface)
    if pose is None:
        return {"skipped": "no placement of the side cage fits the object"}
    return _side_cage_attempt(trials, mesh, pose, setting)


def _side_cage_attempt(trials: HandTrials, mesh, pose: np.ndarray, setting: dict) -> dict:
    """The side cage at `pose`: lowered from above the object's top, the thumb a straight peg, then closed."""
    drop = max(0.08, float(mesh.vertices[:, 2].max()) + 0.02 - INDEX_HEIGHT)
    return trials.attempt(pose, (-1.3, 0.0, 0, 0, 0, 0), (-1.3, setting["thumb_close"], *[setting["finger_close"]] * 4),
                          np.array([0.0, 0.0, drop]))


def random_trial(trials: HandTrials, setting: dict) -> dict:
    from lego_min.sim.demos import object_world_mesh

    mesh, com = object_world_mesh(trials.env)
    pose = random_pose(mesh.vertices, com, setting)
    preshape = (setting["thumb_yaw"], setting["thumb_prepitch"], 0, 0, 0, 0)
    if trials.lowest_point(pose, preshape) < 0.004:
        return {"skipped": "the open hand reaches into the table"}
    closed = (setting["thumb_yaw"], setting["thumb_close"], *[setting["finger_close"]] * 4)
    approach = pose[:3, :3] @ np.array([0.0, 0.0, 0.06]) + np.array([0.0, 0.0, 0.03])
    return trials.attempt(pose, preshape, closed, approach, setting["order"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--family", choices=("side-cage", "side-cage-fit", "palm-wrap", "tilted-pinch", "random"), required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--placements", type=int, default=2, help="placements per object and setting")
    parser.add_argument("--settings", type=int, default=150, help="random settings drawn (--family random)")
    parser.add_argument("--toys", type=Path, default=None, help="a toys.json: grasp its toys instead of the primitives "
                        "(side-cage: at a setting that lifted the cube; tilted-pinch: at the collection's own setting)")
    parser.add_argument("--target", choices=("com", "part"), default=None,
                        help="tilted-pinch on --toys: pinch at the whole toy's centre of mass (com) or on the primitive "
                        "nearest it that fits the pinch (part; measured, not adopted by the collection) (default: com)")
    parser.add_argument("--squeeze", type=float, nargs=2, metavar=("THUMB_PITCH", "FINGER_CURL"), default=None,
                        help="tilted-pinch on --toys: the drives' targets at the end of the closing (default: the "
                             "collection's, HandGraspConfig.closed)")
    parser.add_argument("--n-toys", type=int, default=40, help="toys taken evenly spaced through the file (it is "
                        "ordered by the number of primitives)")
    parser.add_argument("--sim-freq", type=int, default=None, help="physics steps a second (default: ManiSkill's 100); "
                        "a multiple of the 20 Hz control rate")
    parser.add_argument("--finger-force-limit", type=float, default=None, help="the six drives' largest torque in "
                        "N m (default: the embodiment's, INSPIRE_LEFT.drive_force_limit; ManiSkill's own is 20)")
    parser.add_argument("--solver-iterations", type=int, nargs=2, default=None, metavar=("POSITION", "VELOCITY"),
                        help="PhysX solver iterations per physics step (default: ManiSkill's 15 and 1)")
    parser.add_argument("--armature", type=float, nargs=2, default=None, metavar=("BASE", "FINGERS"),
                        help="joint armature of the floating base (kg, kg m^2) and of the hand's joints (kg m^2)")
    args = parser.parse_args(argv)

    sys.path.insert(0, str(REPO))
    from lego_min.sim.objects import ObjectSpec
    from lego_min.toys import load_toys

    trials = HandTrials(args.sim_freq, args.finger_force_limit, args.solver_iterations, args.armature)
    if args.toys is not None:
        toys = load_toys(args.toys)
        chosen = [toys[i] for i in np.linspace(0, len(toys) - 1, min(args.n_toys, len(toys))).round().astype(int)]
        objects = {toy.toy_id: (ObjectSpec.toy(toy), toy.n_primitives) for toy in chosen}  # spread over the file
    else:
        objects = {name: (spec, 1) for name, spec in primitive_specs().items()}
    if args.family == "side-cage":
        grid = [dict(zip(SIDE_CAGE_GRID, values)) for values in itertools.product(*SIDE_CAGE_GRID.values())]
        if args.toys is not None:
            grid = [SIDE_CAGE_TOY_SETTING]
        run_trial = side_cage_trial
    elif args.family == "side-cage-fit":
        grid = [SIDE_CAGE_TOY_SETTING]
        run_trial = side_cage_fit_trial
    elif args.family == "tilted-pinch":
        grid = [dict(zip(TILTED_PINCH_GRID, values)) for values in itertools.product(*TILTED_PINCH_GRID.values())]
        if args.toys is not None:
            from lego_min.sim.hand_demos import HandGraspConfig

            demo = HandGraspConfig()  # the collection's own setting: what the demos of a toy execute
            grid = [{"shift": demo.shift, "tilt": demo.tilt,
                     "squeeze": tuple(args.squeeze) if args.squeeze else (demo.closed[1], demo.closed[2]),
                     "target": args.target or "com"}]
        run_trial = tilted_pinch_trial
    elif args.family == "palm-wrap":
        grid = [dict(zip(PALM_WRAP_GRID, values)) for values in itertools.product(*PALM_WRAP_GRID.values())]
        run_trial = palm_wrap_trial
    else:
        rng = np.random.default_rng(7)
        grid = [random_setting(rng) for _ in range(args.settings)]
        run_trial = random_trial
    rows, t0 = [], time.perf_counter()
    for name, (spec, n_primitives) in objects.items():
        trials.load(spec)
        for index, setting in enumerate(grid):
            outcomes = []
            for placement in placements(args.placements):
                trials.env.reset(seed=0, options={"placement": placement})
                outcomes.append(run_trial(trials, setting))
                if "skipped" in outcomes[-1] and args.family == "random":
                    break  # a random setting that reaches into the table does so at every placement
            rows.append({"object": name, "n_primitives": n_primitives, "setting_index": index, "outcomes": outcomes})
            print(json.dumps(rows[-1]), flush=True)
    tried = [(row, o) for row in rows for o in row["outcomes"] if "skipped" not in o]
    by_object = {name: {"trials": sum(1 for r, o in tried if r["object"] == name),
                        "successes": sum(o["success"] for r, o in tried if r["object"] == name),
                        "held_when_closed": sum(o["held_when_closed"] for r, o in tried if r["object"] == name),
                        "flung": sum(o["flung"] for r, o in tried if r["object"] == name)} for name in objects}
    by_complexity = {n: {"trials": sum(1 for r, o in tried if r["n_primitives"] == n),
                         "successes": sum(o["success"] for r, o in tried if r["n_primitives"] == n)}
                     for n in sorted({n for _, n in objects.values()})}
    by_setting = [{"setting": setting, "successes": sum(o["success"] for r, o in tried if r["setting_index"] == i),
                   "trials": sum(1 for r, o in tried if r["setting_index"] == i)} for i, setting in enumerate(grid)]
    result = {"command": "python benchmarks/hand_grasp_families.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "family": args.family, "trials": len(tried), "successes": sum(o["success"] for _, o in tried),
              "skipped": sum(1 for row in rows for o in row["outcomes"] if "skipped" in o),
              "by_object": by_object, "by_n_primitives": by_complexity, "settings_that_lifted": [s for s in by_setting if s["successes"]],
              "rows": rows, "seconds": round(time.perf_counter() - t0, 1)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=1))


if __name__ == "__main__":
    main()
