"""The LegoPick-v1 scene: objects of every source build, render with a target mask, and rest stably."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lego_min.sim.env import GRID_OFFSETS, REST_QPOS, SUCCESS_HOLD_STEPS, Placement, evaluation_grid  # noqa: E402  (imports SAPIEN)
from lego_min.sim.objects import ObjectSpec, stable_poses, ycb16_ids
from lego_min.toys import PRIMITIVE_RANGES, Primitive, Toy, sample_toy

MID_SIZE = {kind: {k: (lo + hi) / 2 for k, (lo, hi) in fields.items()} for kind, fields in PRIMITIVE_RANGES.items()}
TILTED = (math.cos(0.3), math.sin(0.3), 0.0, 0.0)  # 0.6 rad about x: the object frame is not the table's
REST_ACTION = np.append(REST_QPOS[:7], 1.0).astype(np.float32)  # hold the arm at rest, gripper open


def pose_above(pose, height: float):
    import torch

    return pose.p + torch.tensor([0.0, 0.0, height])


def one_primitive_toy(kind: str) -> Toy:
    return Toy(toy_id=f"single_{kind}", seed=0, color="blue", primitives=[Primitive(kind, MID_SIZE[kind], quaternion=TILTED)])


def five_primitive_toy() -> Toy:
    return sample_toy(11, n_primitives=5, color="blue")


@pytest.fixture(scope="module")
def env():
    from lego_min.sim import SceneConfig, make_env

    env = make_env(ObjectSpec.toy(one_primitive_toy("cuboid")), SceneConfig(cameras=("left", "right")))
    yield env
    env.close()


def reset_observe(env, spec: ObjectSpec, seed: int = 0, placement=None):
    from lego_min.sim import observe

    options = {"object": spec}
    if placement is not None:
        options["placement"] = placement
    obs, _ = env.reset(seed=seed, options=options)
    return observe(env, obs)


def check_views(observation, name: str):
    for camera in ("left", "right"):
        rgb, mask = observation.rgb[camera], observation.mask[camera]
        assert rgb.shape == (128, 128, 3) and rgb.dtype == np.uint8, name
        assert mask.shape == (128, 128) and mask.dtype == bool, name
        assert mask.sum() >= 20, f"{name}: the target covers only {mask.sum()} pixels of the {camera} camera"
        assert mask.mean() < 0.5, f"{name}: the {camera} mask covers half the image: it is not the target alone"
        assert rgb.std() > 5, f"{name}: the {camera} image is flat"


def hold_still_and_measure(env, seconds: float = 1.0) -> float:
    """How far (m) the object's centre moves while the robot holds its start pose."""
    base = env.unwrapped
    start = base.obj.pose.p[0].clone()
    hold = base.agent.robot.get_qpos()[0, :8].clone()
    for _ in range(int(seconds * base.control_freq)):
        base._step_action(hold)  # env.step without rendering the cameras (the physics is the same)
    return float((base.obj.pose.p[0] - start).norm())


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["cuboid", "sphere", "cylinder", "ring", "five"])
def test_toys_render_with_mask_and_rest(env, kind):
    toy = five_primitive_toy() if kind == "five" else one_primitive_toy(kind)
    observation = reset_observe(env, ObjectSpec.toy(toy), seed=1)
    check_views(observation, toy.toy_id)
    for camera in ("left", "right"):  # the mask is where the blue toy is drawn (the table is brown)
        r, g, b = observation.rgb[camera][observation.mask[camera]].astype(float).mean(0)
        assert b > r + 20, f"{toy.toy_id}: masked pixels of {camera} are not the blue toy (mean rgb {r:.0f} {g:.0f} {b:.0f})"
    assert env.unwrapped.evaluate()["object_height"].item() < 0.15, "the toy should lie on the table after reset"
    moved = hold_still_and_measure(env)
    assert moved < 0.01, f"{toy.toy_id} moved {moved * 100:.1f} cm in 1 s after reset: not at rest"


@pytest.mark.sim
@pytest.mark.slow
def test_every_ycb16_object_renders_with_mask_and_rests(env):
    ids = ycb16_ids()
    assert len(ids) == 16
    for object_id in ids:
        observation = reset_observe(env, ObjectSpec.ycb(object_id), seed=2)
        check_views(observation, object_id)
        height = env.unwrapped.evaluate()["object_height"].item()
        assert 0.0 < height < 0.2, f"{object_id}: centre of mass {height:.3f} m above the table after reset"
        moved = hold_still_and_measure(env)
        assert moved < 0.01, f"{object_id} moved {moved * 100:.1f} cm in 1 s after reset: not at rest"


@pytest.mark.sim
@pytest.mark.slow
def test_placement_success_and_grasp_flags(env):
    import torch
    from mani_skill.utils.structs.pose import Pose

    base = env.unwrapped
    target = Placement(0.075, -0.025, 1.0)
    observation = reset_observe(env, ObjectSpec.ycb("061_foam_brick"), seed=4, placement=target)
    com = base._object_com()[0].cpu().numpy()
    np.testing.assert_allclose(com[:2], [target.x, target.y], atol=0.01)  # workspace centre is (0, 0)
    assert observation.state.shape == (8,) and observation.state.dtype == np.float32
    assert observation.state[7] == pytest.approx(0.08, abs=0.005)  # the gripper starts open: 2 x 0.04 m
    info = base.evaluate()
    assert not info["success"].item() and not info["grasped"].item()
    # lift the brick far above the threshold (teleport) and keep it there for 8 control steps: above the line
    # every step, but not held by the gripper, so never a success (the paper's rule is a held grasp)
    lifted = Pose.create_from_pq(p=pose_above(base.obj.pose, 0.4), q=base.obj.pose.q)
    for _ in range(8):
        base.obj.set_pose(lifted)
        base.obj.set_linear_velocity(torch.zeros(1, 3))
        _, _, _, _, info = env.step(REST_ACTION)
        assert info["above_line"].item() and not info["grasped"].item()
        assert not info["success"].item() and info["held_steps"].item() == 0
    base.obj.set_pose(lifted)
    assert base.evaluate()["lifted_height"].item() == pytest.approx(0.4, abs=0.01)
    params = observation.camera_params["left"]
    assert params["intrinsic_cv"].shape == (3, 3) and params["extrinsic_cv"].shape == (3, 4)


@pytest.mark.sim
@pytest.mark.slow
def test_success_counter_counts_each_step_once(env):
    """evaluate() called again within one control step does not advance the held-steps counter."""
    base = env.unwrapped
    reset_observe(env, ObjectSpec.ycb("061_foam_brick"), seed=4)
    for _ in range(3):
        env.step(REST_ACTION)
        for _ in range(3):
            info = base.evaluate()
        assert info["held_steps"].item() == 0 and base.hold_counter.step == int(base.elapsed_steps.item())


def test_hold_counter_needs_consecutive_steps():
    import torch

    from lego_min.sim.env import HoldCounter

    counter, yes, no = HoldCounter(), torch.tensor([True]), torch.tensor([False])
    flags = [no] + [yes] * (SUCCESS_HOLD_STEPS - 1) + [no] + [yes] * SUCCESS_HOLD_STEPS
    counts = []
    for step, flag in enumerate(flags):
        counter.update(step, flag)
        counts.append(counter.update(step, flag).item())  # a second update in the same step changes nothing
    assert counts == [0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 5]


@pytest.mark.sim
@pytest.mark.slow
def test_same_seed_same_episode(env):
    spec = ObjectSpec.toy(five_primitive_toy())
    reset_observe(env, spec, seed=5)
    first = env.unwrapped.obj.pose.raw_pose.clone()
    reset_observe(env, spec, seed=6)
    other = env.unwrapped.obj.pose.raw_pose.clone()
    reset_observe(env, spec, seed=5)
    again = env.unwrapped.obj.pose.raw_pose.clone()
    assert np.allclose(first.numpy(), again.numpy(), atol=1e-4)
    assert not np.allclose(first.numpy(), other.numpy(), atol=1e-3)
    # the placement the env reports (resting pose made explicit) rebuilds the episode under any seed
    resolved = env.unwrapped.placement
    assert resolved.pose_index is not None
    reset_observe(env, spec, seed=99, placement=resolved.to_dict())
    assert np.allclose(env.unwrapped.obj.pose.raw_pose.numpy(), again.numpy(), atol=2e-3)


def test_evaluation_grid_is_the_papers_4x4():
    grid = evaluation_grid(seed=0)
    assert len(grid) == 16
    assert sorted({p.x for p in grid}) == list(GRID_OFFSETS) == [-0.075, -0.025, 0.025, 0.075]
    assert sorted({(p.x, p.y) for p in grid}) == sorted((x, y) for x in GRID_OFFSETS for y in GRID_OFFSETS)
    assert [p.yaw for p in evaluation_grid(0)] == [p.yaw for p in grid]  # yaw from the seed
    assert [p.yaw for p in evaluation_grid(1)] != [p.yaw for p in grid]
    assert all(0 <= p.yaw < 2 * math.pi for p in grid)
    assert Placement.coerce(grid[3].to_dict()) == grid[3]  # survives a JSON round trip (demo reset_kwargs)


def test_missing_ycb_assets_say_where_they_looked(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="manifest.json") as error:
        ObjectSpec.ycb("001_chips_can", root=tmp_path)
    assert str(tmp_path) in str(error.value) and "LEGO_YCB" in str(error.value)
    with pytest.raises(KeyError, match="002_master_chef_can"):
        ObjectSpec.ycb("999_not_an_object")
    from lego_min.sim import objects

    monkeypatch.setattr(objects, "maniskill_ycb_dir", lambda: tmp_path / "mani_skill2_ycb")
    with pytest.raises(FileNotFoundError, match="download_asset ycb") as error:
        ObjectSpec.maniskill_ycb("011_banana")
    assert str(tmp_path / "mani_skill2_ycb" / "info_pick_v0.json") in str(error.value)


def test_a_truncated_collision_mesh_names_its_file(tmp_path):
    import shutil

    from lego_min.errors import DatasetError
    from lego_min.paths import ycb_dir
    from lego_min.sim.objects import collision_mesh

    shutil.copy(ycb_dir() / "manifest.json", tmp_path / "manifest.json")
    shutil.copytree(ycb_dir() / "061_foam_brick", tmp_path / "061_foam_brick")
    path = tmp_path / "061_foam_brick" / "collision.obj"
    path.write_bytes(path.read_bytes()[:89])  # cut inside a line: trimesh used to fail with a numpy broadcast error
    with pytest.raises(DatasetError, match="collision.obj cannot be read as a mesh") as error:
        collision_mesh(ObjectSpec.ycb("061_foam_brick", root=tmp_path))
    assert str(path) in str(error.value)


def test_stable_poses_rest_on_the_plane_with_mass_over_the_origin():
    from lego_min.sim.objects import collision_mesh, object_geometry

    for spec in (ObjectSpec.toy(one_primitive_toy("ring")), ObjectSpec.ycb("001_chips_can")):
        transforms, probs = stable_poses(spec)
        assert len(transforms) >= 1 and probs.sum() == pytest.approx(1.0)
        mesh, com = collision_mesh(spec), object_geometry(spec).center_mass
        for t in transforms:
            assert mesh.copy().apply_transform(t).bounds[0, 2] == pytest.approx(0.0, abs=1e-6)
            placed = t[:3, :3] @ com + t[:3, 3]
            assert np.allclose(placed[:2], 0.0, atol=1e-6)
    # a standing can, never one lying on its side (it would roll away)
    transforms, _ = stable_poses(ObjectSpec.ycb("001_chips_can"))
    assert all(abs(t[2, 2]) > 0.99 for t in transforms)


def test_object_spec_round_trip():
    spec = ObjectSpec.toy(five_primitive_toy())
    assert ObjectSpec.from_dict(spec.to_dict()) == spec
    assert ObjectSpec.from_dict(ObjectSpec.ycb("011_banana").to_dict()) == ObjectSpec.ycb("011_banana")
    with pytest.raises(ValueError, match="source"):
        ObjectSpec.from_dict({"object_id": "x"})


def test_object_specs_of_two_toys_with_one_id_differ():
    import dataclasses

    toy = five_primitive_toy()
    other = dataclasses.replace(toy, primitives=toy.primitives[:1])  # same toy_id, another shape
    a, b = ObjectSpec.toy(toy), ObjectSpec.toy(other)
    assert a != b
    assert a == ObjectSpec.toy(toy) and hash(a) == hash(ObjectSpec.toy(toy))


def test_lowpoly_decimation_keeps_the_shape():
    import trimesh

    from lego_min.sim.lowpoly import cluster_decimate

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)  # 20480 faces
    small = cluster_decimate(sphere, cell=0.01)
    assert len(small.faces) < len(sphere.faces) / 10
    assert np.allclose(small.bounds, sphere.bounds, atol=0.01)


@pytest.mark.sim
@pytest.mark.slow
def test_distractors_wrist_camera_and_image_size():
    from lego_min.sim import SceneConfig, make_env, observe

    config = SceneConfig(cameras=("left", "wrist"), distractors=2, image_size=96)
    env = make_env(ObjectSpec.toy(one_primitive_toy("cylinder")), config)
    try:
        obs, _ = env.reset(seed=0)
        base = env.unwrapped
        assert len(base.distractor_actors) == 2
        observation = observe(env, obs)
        assert observation.rgb["wrist"].shape == (96, 96, 3)
        assert observation.mask["wrist"].sum() > 20, "the wrist camera looks down at the workspace at the start"
        target_mask = observation.mask["left"]
        segmentation = obs["sensor_data"]["left"]["segmentation"][0, ..., 0].numpy()
        distractor_ids = {int(a._objs[0].per_scene_id) for a in base.distractor_actors}
        assert any((segmentation == i).any() for i in distractor_ids), "no distractor is in view"
        assert not np.isin(segmentation[target_mask], list(distractor_ids)).any()
        target_xy = base.obj.pose.p[0, :2]
        for actor in base.distractor_actors:
            assert float((actor.pose.p[0, :2] - target_xy).norm()) > 0.05
            assert 0.0 < actor.pose.p[0, 2].item() < 0.2  # on the table
        assert hold_still_and_measure(env) < 0.01
    finally:
        env.close()


@pytest.fixture
def maniskill_ycb_assets(tmp_path, monkeypatch):
    """A ManiSkill-format YCB folder (info_pick_v0.json, models/<id>/collision.ply + textured.obj) made from ycb16."""
    import json
    import shutil

    import trimesh
    from mani_skill.utils.building.actors import ycb as maniskill_ycb

    from lego_min.sim import objects

    model_id = "061_foam_brick"
    entry = objects.ycb16_entry(model_id)
    folder = tmp_path / "assets" / "mani_skill2_ycb"
    model_dir = folder / "models" / model_id
    model_dir.mkdir(parents=True)
    mesh = trimesh.load(entry["collision_path"], force="mesh")
    mesh.export(model_dir / "collision.ply")
    shutil.copy(entry["visual_path"], model_dir / "textured.obj")
    bbox = {"min": mesh.bounds[0].tolist(), "max": mesh.bounds[1].tolist()}
    (folder / "info_pick_v0.json").write_text(json.dumps({model_id: {"bbox": bbox, "scales": [1.0], "density": 300}}))
    monkeypatch.setattr(objects, "maniskill_ycb_dir", lambda: folder)
    monkeypatch.setattr(maniskill_ycb, "ASSET_DIR", tmp_path)  # ManiSkill's own builder reads this
    return model_id


@pytest.mark.sim
@pytest.mark.slow
def test_maniskill_ycb_objects_build_with_maniskills_builder(env, maniskill_ycb_assets):
    spec = ObjectSpec.maniskill_ycb(maniskill_ycb_assets)
    observation = reset_observe(env, spec, seed=7)
    check_views(observation, spec.name)
    assert env.unwrapped.obj_spec == spec
    assert hold_still_and_measure(env) < 0.01


@pytest.mark.sim
@pytest.mark.slow
def test_toy_weighs_as_printed(env):
    from lego_min.toys import toy_mass_properties

    toy = five_primitive_toy()
    reset_observe(env, ObjectSpec.toy(toy), seed=8)
    simulated = float(env.unwrapped.obj.mass[0])
    properties = toy_mass_properties(toy)
    assert simulated == pytest.approx(properties.printed_mass, rel=0.02)
    assert properties.printed_mass < 0.5 * properties.mass  # a 10%-infill print is much lighter than solid PLA


def test_package_observe_is_the_function_even_after_importing_its_module():
    import importlib
    import sys

    importlib.import_module("lego_min.sim.observation")
    import lego_min.sim as sim

    assert callable(sim.observe) and sim.observe is sys.modules["lego_min.sim.observation"].observe


@pytest.mark.sim
@pytest.mark.slow
def test_reset_after_a_low_final_action_leaves_the_new_object_alone(env):
    """The arm's drives still aim at the last action during the settle steps of the next reset."""
    spec = ObjectSpec.ycb("003_cracker_box")
    placement = Placement(0.0, 0.0, 0.0)
    reset_observe(env, spec, seed=9, placement=placement)
    base = env.unwrapped
    resting = base.obj.pose.p[0].clone()
    low = base.agent.robot.get_qpos()[0, :8].clone()
    low[1] += 0.9  # shoulder forward: the hand sweeps down through the workspace
    low[3] += 0.6
    for _ in range(30):
        base._step_action(low)  # the hand comes down onto the box (TCP ~7 cm above the table)
    settle_steps = base.scene_config.settle_steps
    base.scene_config.settle_steps = 60  # long enough for a stray arm to get there
    try:
        reset_observe(env, spec, seed=9, placement=placement)
    finally:
        base.scene_config.settle_steps = settle_steps
    assert float((base.obj.pose.p[0] - resting).norm()) < 0.005


@pytest.mark.sim
@pytest.mark.slow
def test_the_inspire_hand_embodiment_resets_renders_and_closes():
    """Issue 23 §1: LegoPick with the H1-2's left Inspire hand: 12 state numbers, 12 actions (6 base + 6 drives,
    the wrist held), the same cameras and object, a held grasp only with thumb and finger on the object."""
    from lego_min.sim.embodiment import INSPIRE_LEFT
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.observation import observe

    env = make_env(None, SceneConfig(image_size=64, cameras=("left", "right", "wrist")), embodiment="inspire_left")
    try:
        obs, _ = env.reset(seed=0, options={"placement": evaluation_grid(0)[0]})
        base = env.unwrapped
        first = observe(env, obs)
        assert first.state.shape == (INSPIRE_LEFT.state_dim,) == (12,) and np.allclose(first.state, 0, atol=1e-3)
        assert set(first.rgb) == {"left", "right", "wrist"} and first.mask["left"].any()
        assert base._controller_joints()[6:8] == list(INSPIRE_LEFT.held_joints)  # the wrist sits between base and drives
        palm = base.hand_pose.p[0].numpy().copy()
        action = np.zeros(12, np.float32)
        action[:3] = 0.04  # 4 cm along each of the base frame's axes (turned palm-down: not the world's)
        action[6:] = [-1.0, -0.4, -1.2, -1.2, -1.2, -1.2]  # the closing synergy
        for _ in range(15):
            obs, _, _, _, info = env.step(action)
        state = observe(env, obs).state
        assert np.all(np.isfinite(state)) and np.allclose(state[6:], action[6:], atol=0.05)  # the drives got there
        assert np.linalg.norm(base.hand_pose.p[0].numpy() - palm) == pytest.approx(0.04 * 3**0.5, abs=0.01)  # the base moved
        assert not bool(info["grasped"][0]) and not bool(info["success"][0])  # closed on air: nothing held
        # the drives push gently (Embodiment.drive_force_limit), also after a new object has rebuilt the hand
        cube = ObjectSpec.toy(Toy(toy_id="cube", seed=0, color="red",
                                  primitives=[Primitive("cuboid", {"length": 0.04, "width": 0.04, "height": 0.04})]))
        env.reset(seed=0, options={"object": cube})
        limits = {j.name: float(j.force_limit[0]) for j in base.agent.robot.active_joints}
        assert [limits[j] for j in INSPIRE_LEFT.action_joints[6:]] == pytest.approx([INSPIRE_LEFT.drive_force_limit] * 6)
        assert limits["root_x_axis_joint"] > 1  # the base is the agent's own
    finally:
        env.close()


def test_tendons_built_as_sets_the_tendons_inside_and_restores_the_builder():
    import sapien

    from lego_min.sim.tendons import tendons_built_as

    original = sapien.physx.PhysxArticulation.create_fixed_tendon
    with tendons_built_as(1000.0, 100.0):
        assert sapien.physx.PhysxArticulation.create_fixed_tendon is not original
    assert sapien.physx.PhysxArticulation.create_fixed_tendon is original
    with pytest.raises(ValueError, match="stiffness and damping"):
        with tendons_built_as(-1.0, 0.0):
            pass
    assert sapien.physx.PhysxArticulation.create_fixed_tendon is original


@pytest.mark.sim
def test_a_finger_pressed_into_the_object_turns_the_hand_nan_only_with_sapiens_tendons():
    """The course evaluation's NaN trials, reproduced: the scripted pinch on a validation toy with its grasp 4 cm
    too low (where a cloned policy can land) breaks the simulation with SAPIEN's undamped 1e5 tendons within the
    closing, and stays finite with the body's (benchmarks/hand_divergence.py measures it on 48 toys)."""
    import dataclasses

    import torch

    from lego_min.sim.demos import object_world_mesh
    from lego_min.sim.embodiment import INSPIRE_LEFT
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.hand_demos import HandGraspConfig, grasp_pose, scripted_hand_actions
    from lego_min.toys import validation_toy_set

    toy = next(t for t in validation_toy_set() if t.toy_id == "val_010")
    finite = {}
    for name, body in (("sapien", dataclasses.replace(INSPIRE_LEFT, coupling_tendon=None)), ("body", INSPIRE_LEFT)):
        env = make_env(ObjectSpec.toy(toy), SceneConfig(cameras=()), embodiment=body, obs_mode="none")
        try:
            env.reset(seed=0, options={"placement": Placement(0.0474, -0.0404, 2.7819)})
            mesh, com = object_world_mesh(env)
            pose = grasp_pose(mesh.vertices, com, HandGraspConfig())
            pose[2, 3] -= 0.04
            finite[name] = True
            for action in scripted_hand_actions(env, pose, HandGraspConfig()):
                env.step(action)
                qpos = env.unwrapped.agent.robot.get_qpos()
                if not bool(torch.isfinite(qpos).all()):
                    finite[name] = False
                    break
        finally:
            env.close()
    assert finite == {"sapien": False, "body": True}
