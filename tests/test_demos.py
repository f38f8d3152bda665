"""Grasp demonstrations: grasp geometry, the dataset format, one real demo end to end, replay, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from lego_min.sim.grasps import (
    GraspConfig,
    canonical_order,
    first_hits,
    is_antipodal,
    lateral_tolerance,
    offset_pose,
    tolerant_order,
    outside_jaw,
    sample_grasps,
)
from lego_min.sim.recording import DatasetError, read_episode_file, read_json

REPO = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------------------------------ geometry


def test_antipodal_pair_inside_and_outside_friction_cone():
    p1, p2 = np.zeros(3), np.array([0.05, 0, 0])
    assert is_antipodal(p1, [-1, 0, 0], p2, [1, 0, 0], friction=0.5)
    tilted = np.array([-np.cos(0.6), np.sin(0.6), 0])  # 34 deg off the line, atan(0.5) = 26.6 deg
    assert not is_antipodal(p1, tilted, p2, [1, 0, 0], friction=0.5)
    assert is_antipodal(p1, tilted, p2, [1, 0, 0], friction=0.8)
    assert not is_antipodal(p1, [1, 0, 0], p2, [1, 0, 0], friction=0.5)  # same side: no squeeze


def test_ray_caster_finds_the_opposite_wall():
    box = trimesh.creation.box((0.04, 0.06, 0.02))
    dist, face = first_hits(np.array([[-0.1, 0, 0], [0, 0, 0.2]]), np.array([[1.0, 0, 0], [1.0, 0, 0]]), box)
    assert face[0] >= 0 and dist[0] == pytest.approx(0.08)
    assert face[1] == -1 and np.isinf(dist[1])


def test_short_rays_on_a_large_mesh_hit_what_every_pair_tested_would():
    """first_hits tests only the triangles a finite ray's box meets once rays x triangles is large: the same
    distances and faces (ties to the lowest index) as the test of every pair, axis-aligned rays included."""
    from lego_min.sim import grasps

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)  # 5120 triangles
    box = trimesh.creation.box((0.04, 0.06, 0.02))  # axis-aligned faces: rays in their planes
    rng = np.random.default_rng(0)
    origins = rng.uniform(-0.04, 0.04, (120, 3))
    directions = rng.normal(size=(120, 3))
    directions[:20] = [1.0, 0.0, 0.0]
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    for mesh in (sphere, trimesh.util.concatenate([box] * 200)):  # 2400 triangles, 200 coincident copies: ties
        assert len(origins) * len(mesh.triangles) >= grasps.DENSE_PAIRS  # the culled path
        dist, face = first_hits(origins, directions, mesh, 0.06)
        every = grasps.ray_mesh_hits(origins, directions, mesh.triangles, 0.06)
        expected_face = np.argmin(every, axis=1)
        expected = every[np.arange(len(every)), expected_face]
        assert 10 < (face >= 0).sum() < len(face)
        np.testing.assert_array_equal(dist, expected)
        np.testing.assert_array_equal(face, np.where(np.isfinite(expected), expected_face, -1))


def test_box_grasps_fit_the_gripper_and_come_from_above():
    box = trimesh.creation.box((0.05, 0.03, 0.08))
    box.apply_translation([0.0, 0.0, 0.04])  # standing on the table z=0
    config = GraspConfig(n_surface_samples=200)
    grasps = sample_grasps(box, [0, 0, 0.04], table_z=0.0, config=config, rng=np.random.default_rng(0))
    assert grasps, "a 5 x 3 x 8 cm box must have grasps"
    assert all(g.width <= config.max_width for g in grasps)
    down = np.array([0, 0, -1.0])
    assert all(np.degrees(np.arccos(g.approach @ down)) <= config.approach_cone_deg + 1e-6 for g in grasps)
    assert all(abs(g.approach @ g.closing) < 1e-6 for g in grasps)
    assert [g.score for g in grasps] == sorted((g.score for g in grasps), reverse=True)
    best = grasps[0]
    assert abs(best.closing[2]) < 0.2  # squeezes horizontally
    assert best.width == pytest.approx(0.03, abs=2e-3)  # across the thin side
    # fingertips (1 cm past the TCP) stay above the table
    assert all(g.center[2] - 0.010 * abs(g.approach[2]) >= config.table_clearance - 1e-6 for g in grasps)


def test_lateral_tolerance_is_the_jaws_slack_around_the_part():
    """A box closed across its width w: the hand may land (76 mm - w) / 2 beside it along the closing axis before a
    finger comes down on it; across the pads a long box forgives any shift tried."""
    def tolerance(width: float) -> float:
        box = trimesh.creation.box((0.10, width, 0.05))  # long along x: the pads may slide along it
        box.apply_translation([0.0, 0.0, 0.025])
        config = GraspConfig(n_surface_samples=300)
        grasps = sample_grasps(box, [0, 0, 0.025], table_z=0.0, config=config, rng=np.random.default_rng(0))
        # top-down, across the width, nearest the middle of the box's length
        across = sorted((g for g in grasps if abs(g.closing[1]) > 0.99 and g.approach[2] < -0.99), key=lambda g: abs(g.center[0]))
        assert across, width
        cloud = np.concatenate([trimesh.sample.sample_surface(box, 300, seed=0)[0], box.vertices])
        return lateral_tolerance(across[0], box, cloud, config)

    assert tolerance(0.02) == pytest.approx(0.025)  # 28 mm of slack: every step up to 25 mm
    assert tolerance(0.05) == pytest.approx(0.010)  # 13 mm of slack
    assert tolerance(0.068) == 0.0  # 4 mm of slack: even 5 mm puts a finger on the box


def test_tolerant_order_puts_the_most_forgiving_of_the_best_grasps_first():
    # a block near the jaw's limit (6.5 cm wide: 5 mm of slack) with a thin bar (1.5 cm) sticking out of it: the
    # block's grasps score best (nearest the centre of mass), the bar's forgive far more
    bar = trimesh.creation.box((0.10, 0.015, 0.04))
    bar.apply_translation([0.08, 0.0, 0.02])
    block = trimesh.creation.box((0.065, 0.065, 0.04))
    block.apply_translation([0.0, 0.0, 0.02])
    shape = trimesh.util.concatenate([bar, block])
    config = GraspConfig(n_surface_samples=150)
    grasps = sample_grasps(shape, block.center_mass, table_z=0.0, config=config, rng=np.random.default_rng(0))
    assert grasps[0].width > 0.06  # by score: the block
    ordered = tolerant_order(grasps, shape, config, top_k=len(grasps))
    assert sorted(map(id, ordered)) == sorted(map(id, grasps))  # a reordering, nothing lost
    tolerances = [g.terms["tolerance"] for g in ordered]
    assert tolerances == sorted(tolerances, reverse=True) and tolerances[0] >= 0.02 > tolerances[-1]
    assert ordered[0].width < 0.02  # the bar, across its thin side
    head = tolerant_order(grasps, shape, config, top_k=3)
    assert head[3:] == grasps[3:]  # only the top_k by score are re-ranked


def _horizontal_yaw_deg(vector) -> float:
    return float(np.degrees(np.arctan2(vector[1], vector[0])) % 180)


def test_canonical_order_closes_round_objects_without_turning_the_wrist_and_long_ones_across():
    # a sphere can be closed along any horizontal axis: the canonical choice is the rest pose's (world y)
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.025)
    ball.apply_translation([0.0, 0.0, 0.025])
    config = GraspConfig(n_surface_samples=200)
    yaws = []
    for seed in range(3):  # the sampler's own best pick depends on the seed; the canonical one does not
        grasps = sample_grasps(ball, [0, 0, 0.025], config=config, rng=np.random.default_rng(seed))
        yaws.append(_horizontal_yaw_deg(canonical_order(grasps, ball.vertices, config)[0].closing))
    assert all(abs(y - 90) < 15 for y in yaws), yaws
    # a bar turned 30 degrees in the table plane: closed across its short axis whatever the rest pose says
    bar = trimesh.creation.box((0.12, 0.03, 0.03))
    bar.apply_transform(trimesh.transformations.rotation_matrix(np.radians(30), [0, 0, 1]))
    bar.apply_translation([0.0, 0.0, 0.015])
    grasps = sample_grasps(bar, [0, 0, 0.015], config=config, rng=np.random.default_rng(0))
    ordered = canonical_order(grasps, bar.vertices, config)
    assert abs(_horizontal_yaw_deg(ordered[0].closing) - 120) < 10
    assert sorted(id(g) for g in ordered) == sorted(id(g) for g in grasps)  # a new order, the same candidates


def test_too_wide_object_has_no_grasp():
    slab = trimesh.creation.box((0.12, 0.12, 0.12))
    slab.apply_translation([0, 0, 0.06])
    assert sample_grasps(slab, [0, 0, 0.06], rng=np.random.default_rng(0)) == []


def test_pregrasp_backs_off_along_approach_and_jaw_filter():
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # approach (z axis) points down
    pose[:3, 3] = [0.1, 0.0, 0.05]
    pre = offset_pose(pose, 0.08)
    assert np.allclose(pre[:3, 3], [0.1, 0.0, 0.13]) and np.allclose(pre[:3, :3], pose[:3, :3])
    points = np.array([[0.1, 0.0, 0.05], [0.1, 0.0, 0.2]])  # between the pads / far above the palm
    assert np.allclose(outside_jaw(points, pose), points[1:])


# ------------------------------------------------------------------------------------------ files


def _fake_dataset(folder: Path, toys=("a", "b", "c"), demos=3, length=5, size=16) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    index = []
    with h5py.File(folder / f"observations_{size}.h5", "w") as handle:
        for t, toy in enumerate(toys):
            for d in range(demos):
                eid = t * demos + d
                index.append(dict(episode_id=eid, toy_id=toy, n_primitives=1 + t, demo_index=d, length=length))
                g = handle.create_group(f"traj_{eid}")
                for cam in ("left", "right"):
                    g.create_dataset(f"rgb/{cam}", data=np.full((length, size, size, 3), eid, np.uint8))
                    g.create_dataset(f"mask/{cam}", data=np.zeros((length, size, size), bool))
                g.create_dataset("state", data=np.zeros((length, 8), np.float32))
                g.create_dataset("action", data=np.full((length, 8), eid, np.float32))
    (folder / "index.json").write_text(json.dumps(index))


def test_dataset_subsets_are_cheap_and_nested(tmp_path):
    from lego_min.sim.dataset import DemoDataset

    _fake_dataset(tmp_path)
    ds = DemoDataset(tmp_path, image_size=16)
    assert len(ds) == 9 and ds.toy_ids == ["a", "b", "c"]
    two = ds.subset(demos_per_toy=2)
    one = ds.subset(demos_per_toy=1)
    assert len(two) == 6 and set(one.episode_ids) < set(two.episode_ids)
    assert ds.subset(toy_ids=["b"]).episode_ids == [3, 4, 5]
    some = ds.subset(total=4, seed=1)
    assert len(some) == 4 and some.episode_ids == ds.subset(total=4, seed=1).episode_ids
    episode = ds.load_episode(4)
    assert episode["rgb"]["left"].shape == (5, 16, 16, 3) and episode["mask"]["right"].dtype == bool
    assert episode["action"][0, 0] == 4 and episode["state"].shape == (5, 8)
    with pytest.raises(ValueError, match="total"):
        ds.subset(toy_ids=["a"], total=10)
    with pytest.raises(ValueError, match="not in this dataset"):
        ds.subset(toy_ids=["zzz"])
    with pytest.raises(KeyError):
        one.load_episode(2)


def test_truncated_files_give_a_clear_error(tmp_path):
    from lego_min.sim.dataset import DemoDataset

    _fake_dataset(tmp_path)
    path = tmp_path / "observations_16.h5"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(DatasetError, match="observations_16.h5.*truncated or corrupt"):
        DemoDataset(tmp_path, image_size=16).load_episode(0)
    index = tmp_path / "index.json"
    index.write_text(index.read_text()[:40])
    with pytest.raises(DatasetError, match="index.json.*truncated or corrupt"):
        DemoDataset(tmp_path, image_size=16)
    with pytest.raises(DatasetError, match="missing"):
        DemoDataset(tmp_path / "nowhere")


# ------------------------------------------------------------------------------------------ simulator


def _cuboid_toys(path: Path, n: int) -> Path:
    from lego_min.toys import Primitive, Toy, save_toys

    sizes = [(0.05, 0.04, 0.05), (0.06, 0.03, 0.045), (0.045, 0.05, 0.06), (0.07, 0.035, 0.04)]
    toys = [
        Toy(toy_id=f"cube_{i}", seed=i, color="red",
            primitives=[Primitive("cuboid", {"length": l, "width": w, "height": h})])
        for i, (l, w, h) in enumerate(sizes[:n])
    ]
    save_toys(toys, path)
    return path


@pytest.fixture(scope="module")
def cuboid_dataset(tmp_path_factory):
    from lego_min.sim.collect import CollectConfig, collect_demos

    root = tmp_path_factory.mktemp("demos")
    toys = _cuboid_toys(root / "toys.json", 1)
    out = collect_demos(CollectConfig(out=root / "ds", toys=str(toys), demos_per_toy=2, workers=1, progress=False))
    return out


@pytest.mark.sim
@pytest.mark.slow
def test_cuboid_demo_succeeds_and_is_recorded(cuboid_dataset):
    meta = read_json(cuboid_dataset / "trajectories.json")
    assert meta["source_type"] == "motionplanning" and meta["env_info"]["env_id"] == "LegoPick-v1"
    assert len(meta["episodes"]) == 2, read_json(cuboid_dataset / "stats.json")["totals"]
    episode = meta["episodes"][0]
    assert episode["success"] and episode["toy_id"] == "cube_0" and episode["env_kwargs"]["obj"]["source"] == "toy"
    with h5py.File(cuboid_dataset / "trajectories.h5") as handle:
        group = handle[f"traj_{episode['episode_id']}"]
        assert group["actions"].shape == (episode["length"], 8)
        assert group["success"][-1] and group["env_states/actors/target"].shape[0] == episode["length"] + 1
    grasps = [np.array(e["info"]["grasp"]["center_object"]) for e in meta["episodes"]]
    assert np.linalg.norm(grasps[0] - grasps[1]) > 1e-3, "two demos of one toy should use different grasps"
    stats = read_json(cuboid_dataset / "stats.json")
    assert stats["by_n_primitives"]["1"]["successes"] == 2


@pytest.mark.sim
@pytest.mark.slow
def test_a_deleted_corrupt_episode_is_collected_again(cuboid_dataset, tmp_path):
    """Issue 10: following the advice "delete it and re-run" used to shrink the dataset for good."""
    import shutil

    from lego_min.sim.collect import CollectConfig, collect_demos

    copy = tmp_path / "ds"
    shutil.copytree(cuboid_dataset, copy)
    before = {e["episode_id"]: e for e in read_json(copy / "trajectories.json")["episodes"]}
    (copy / "episodes" / "ep_000001.h5").unlink()  # as a user deletes a corrupt episode file
    collect_demos(CollectConfig(out=copy, toys=str(cuboid_dataset.parent / "toys.json"), demos_per_toy=2, workers=1,
                                progress=False))
    after = {e["episode_id"]: e for e in read_json(copy / "trajectories.json")["episodes"]}
    assert sorted(after) == sorted(before) == [0, 1]
    assert after[1]["reset_kwargs"] == before[1]["reset_kwargs"]  # the same seeds give the same demo back


@pytest.mark.sim
@pytest.mark.slow
def test_replaying_actions_from_the_recorded_reset_reproduces_the_object_trajectory(cuboid_dataset):
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.recording import load_trajectories, read_trajectory, state_at

    _, records = load_trajectories(cuboid_dataset)
    episode_id, record = next(iter(records.items()))
    data = read_trajectory(cuboid_dataset, episode_id)
    env = make_env(ObjectSpec.from_dict(record["env_kwargs"]["obj"]), SceneConfig(cameras=()), obs_mode="none")
    env.reset(**{**record["reset_kwargs"], "options": {**record["reset_kwargs"]["options"]}})
    recorded = data["env_states"]["actors"]["target"]
    start = env.unwrapped.obj.pose.raw_pose[0].numpy()
    assert np.allclose(start, recorded[0][:7], atol=1e-4), "the recorded reset kwargs must rebuild the initial scene"
    env.unwrapped.set_state_dict(state_at(data["env_states"], 0))
    for action in data["actions"]:
        env.step(action)
    final = env.unwrapped.obj.pose.raw_pose[0].numpy()
    assert final[2] > 0.3 and np.allclose(final[:3], recorded[-1][:3], atol=5e-3)
    env.close()


@pytest.mark.sim
@pytest.mark.slow
def test_rendered_observations_match_the_recorded_states(cuboid_dataset):
    from lego_min.sim.dataset import DemoDataset
    from lego_min.sim.recording import read_trajectory
    from lego_min.sim.replay import render_observations

    render_observations(cuboid_dataset, image_size=32, progress=False)
    ds = DemoDataset(cuboid_dataset, image_size=32)
    record = ds.records[0]
    episode = ds.load_episode(record["episode_id"])
    T = record["length"]
    assert episode["rgb"]["left"].shape == (T, 32, 32, 3) and episode["mask"]["right"].shape == (T, 32, 32)
    assert episode["mask"]["left"][0].any(), "the toy is visible in the left camera at the start"
    (robot,) = read_trajectory(cuboid_dataset, record["episode_id"])["env_states"]["articulations"].values()
    qpos = robot[:T, 13:22]  # root pose (7) + root velocity (6), then the 9 joint positions
    assert np.allclose(episode["state"][:, :7], qpos[:, :7], atol=1e-5)
    assert np.allclose(episode["state"][:, 7], qpos[:, 7] + qpos[:, 8], atol=1e-5)
    assert np.array_equal(episode["action"], read_trajectory(cuboid_dataset, record["episode_id"])["actions"])


@pytest.mark.sim
@pytest.mark.slow
def test_killed_collection_resumes_without_duplicates_or_loss(tmp_path):
    toys = _cuboid_toys(tmp_path / "toys.json", 2)
    out = tmp_path / "ds"
    command = [sys.executable, "-m", "lego_min.cli", "collect", "--toys", str(toys), "--demos-per-toy", "2",
               "--out", str(out), "--no-progress", "--workers", "2"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    # its own process group, so the kill takes the spawned workers down too (like a cancelled batch job)
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(list((out / "episodes").glob("ep_*.h5"))) < 1:
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    time.sleep(0.5)
    before = {p.name: p.stat().st_mtime_ns for p in (out / "episodes").glob("ep_*.h5")}
    assert 1 <= len(before) < 4, "the run should have been killed part-way"
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-2000:]
    index = read_json(out / "index.json")
    ids = [r["episode_id"] for r in index]
    assert sorted(ids) == [0, 1, 2, 3] and len(set(ids)) == 4
    for name, mtime in before.items():  # episodes finished before the kill were kept, not re-recorded
        assert (out / "episodes" / name).stat().st_mtime_ns == mtime
        record, _ = read_episode_file(out / "episodes" / name)
        assert record["episode_id"] in ids
    # a corrupt per-episode file is named, never half-read
    broken = out / "episodes" / "ep_000000.h5"
    broken.write_bytes(broken.read_bytes()[:200])
    from lego_min.sim.recording import finalize

    with pytest.raises(DatasetError, match="ep_000000.h5"):
        finalize(out, env_info={})


def _children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is `pid`, from /proc."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_collection_leaves_no_process_behind(tmp_path):
    """Killing only the collecting process (SIGKILL, no process group) takes its workers and helpers with it."""
    toys = _cuboid_toys(tmp_path / "toys.json", 2)
    command = [sys.executable, "-m", "lego_min.cli", "collect", "--toys", str(toys), "--demos-per-toy", "2",
               "--out", str(tmp_path / "ds"), "--no-progress", "--workers", "2", "--no-render"]
    process = subprocess.Popen(command, env=dict(os.environ, OMP_NUM_THREADS="1"), stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    deadline = time.time() + 180
    # killed once its workers are collecting (a worker still starting up exits by itself when it finds its parent gone)
    while time.time() < deadline and not list((tmp_path / "ds" / "episodes").glob("ep_*.h5")):
        time.sleep(0.2)
    children = _children(process.pid)
    assert len(children) >= 2, "the collection should have started its workers"
    process.kill()
    process.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(_alive(pid) for pid in children):
        time.sleep(0.2)
    assert not [pid for pid in children if _alive(pid)], "processes of the killed collection are still running"


def test_shards_and_resume_settings_are_checked(tmp_path):
    from lego_min.sim.collect import CollectConfig, _check_run_matches, parse_shard, resolve_toys

    assert parse_shard("2/4") == (2, 4)
    for bad in ("4/4", "1", "a/b", "0/0"):
        with pytest.raises(ValueError, match="shard"):
            parse_shard(bad)
    toys = resolve_toys("3")
    assert [t.toy_id for t in toys] == ["toy_000", "toy_001", "toy_002"]
    with pytest.raises(FileNotFoundError, match="toys"):
        resolve_toys(str(tmp_path / "missing.json"))
    _check_run_matches(tmp_path, CollectConfig(out=tmp_path, demos_per_toy=2), toys)
    _check_run_matches(tmp_path, CollectConfig(out=tmp_path, demos_per_toy=2), toys)  # same settings: resume
    with pytest.raises(ValueError, match="other settings"):
        _check_run_matches(tmp_path, CollectConfig(out=tmp_path, demos_per_toy=3), toys)
    with pytest.raises(ValueError, match="other settings"):  # top-down grasps make other demos
        _check_run_matches(tmp_path, CollectConfig(out=tmp_path, demos_per_toy=2, approach_cone_deg=5.0), toys)


def test_a_bad_approach_cone_is_refused_before_anything_is_written(tmp_path):
    from lego_min.sim.collect import CollectConfig, collect_demos

    with pytest.raises(ValueError, match="approach-cone-deg"):
        collect_demos(CollectConfig(out=tmp_path / "demos", toys="1", approach_cone_deg=0.0))
    assert not (tmp_path / "demos").exists() or not any((tmp_path / "demos" / "stats").iterdir())


def test_a_slowed_descent_keeps_the_path_and_only_adds_steps():
    from lego_min.sim.demos import slowed

    path = np.stack([np.linspace(0.0, 1.0, 9), np.linspace(2.0, 1.0, 9)], axis=1)
    slow = slowed(path, 20)
    assert slow.shape == (20, 2)
    np.testing.assert_allclose(slow[[0, -1]], path[[0, -1]])  # same start and end
    np.testing.assert_allclose(slow[:, 0] + slow[:, 1], 2.0)  # on the same (straight) path
    assert np.abs(np.diff(slow, axis=0)).max() < np.abs(np.diff(path, axis=0)).max() / 2  # less than half the speed
    assert slowed(path, 5) is path or np.array_equal(slowed(path, 5), path)  # never faster than the plan


def test_slow_descent_settings_are_recorded_and_bad_ones_refused(tmp_path):
    from lego_min.sim.collect import CollectConfig, _check_run_matches, collect_demos
    from lego_min.toys import paper_toy_set

    with pytest.raises(ValueError, match="descent-steps"):
        collect_demos(CollectConfig(out=tmp_path / "demos", toys="1", descent_steps=-1))
    toys = paper_toy_set()[:1]
    _check_run_matches(tmp_path, CollectConfig(out=tmp_path, demos_per_toy=2, descent_steps=20, grasp_settle_steps=8), toys)
    assert json.loads((tmp_path / "run.json").read_text())["descent_steps"] == 20
    with pytest.raises(ValueError, match="other settings"):  # the planner's timing makes other demos
        _check_run_matches(tmp_path, CollectConfig(out=tmp_path, demos_per_toy=2), toys)


def test_extra_demo_jobs_skip_ungraspable_toys_and_have_fixed_ids():
    from lego_min.sim.collect import extra_demo_jobs
    from lego_min.toys import paper_toy_set

    toys = paper_toy_set()[:3]
    done = {0, 1, 4, 5}  # toy 1 (episodes 2, 3) gave nothing: it gets no extra demo
    jobs = extra_demo_jobs(toys, demos_per_toy=2, done=done)
    assert [(j.toy_index, j.first_episode_id, j.first_demo_index, j.n_demos) for j in jobs] == [(0, 6, 2, 1), (2, 7, 2, 1), (0, 8, 3, 1), (2, 9, 3, 1)]
    assert jobs[0].stats_name == "extra/ep_000006"
    assert extra_demo_jobs(toys, 2, done=set()) == []


@pytest.mark.sim
@pytest.mark.slow
def test_min_demos_tops_up_with_extra_demos_of_graspable_toys(tmp_path):
    from lego_min.sim.collect import CollectConfig, collect_demos

    toys = _cuboid_toys(tmp_path / "toys.json", 1)
    with pytest.raises(ValueError, match="single shard"):
        collect_demos(CollectConfig(out=tmp_path / "x", toys=str(toys), demos_per_toy=1, min_demos=2, shard="0/2"))
    out = collect_demos(CollectConfig(out=tmp_path / "ds", toys=str(toys), demos_per_toy=1, min_demos=2,
                                      workers=1, progress=False))
    index = read_json(out / "index.json")
    assert sorted((r["episode_id"], r["demo_index"]) for r in index) == [(0, 0), (1, 1)]
    assert (out / "stats" / "extra" / "ep_000001.json").exists()
    assert read_json(out / "stats.json")["extra_episodes"] == 1


def test_a_second_collection_into_one_folder_is_refused_naming_the_first(tmp_path):
    """Issue 10: two collections into one folder raced each other; now the second one names the first."""
    import subprocess
    import sys

    from lego_min.cli import main
    from lego_min.locks import FolderBusyError
    from lego_min.sim.collect import CollectConfig, collect_demos

    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from lego_min.locks import FolderLock\n"
                               "with FolderLock(sys.argv[1], 'lego-min collect'):\n print('held', flush=True); time.sleep(30)",
                               str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderBusyError, match=f"pid {holder.pid}"):
            collect_demos(CollectConfig(out=tmp_path, toys="2", demos_per_toy=1, progress=False))
        assert main(["collect", "--out", str(tmp_path), "--toys", "2", "--demos-per-toy", "1"]) == 2  # a message, no traceback
        assert not (tmp_path / "run.json").exists()  # refused before writing anything
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.sim
@pytest.mark.slow
def test_closing_here_lifts_at_the_demos_grasp_and_misses_from_its_pregrasp(cuboid_dataset):
    """The DAgger label "close here" (sim.demos.close_here): it lifts where the hand is at a grasp, not elsewhere."""
    from lego_min.sim.demos import DemoConfig, close_here, make_planning_env
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.planner import ArmPlanner
    from lego_min.sim.recording import load_trajectories, read_trajectory, state_at

    _, records = load_trajectories(cuboid_dataset)
    episode_id, record = next(iter(records.items()))
    data = read_trajectory(cuboid_dataset, episode_id)
    first_close = int(np.argmax(data["actions"][:, 7] < 0))  # the demo's first closed-gripper command
    config = DemoConfig()
    env = make_planning_env()
    env.reset(seed=0)
    planner = ArmPlanner(env, config.planner)

    def close_from(step: int):
        env.reset(seed=record["reset_kwargs"]["seed"], options={"object": ObjectSpec.from_dict(record["env_kwargs"]["obj"]),
                                                                "placement": record["reset_kwargs"]["options"]["placement"]})
        env.unwrapped.set_state_dict(state_at(data["env_states"], step))
        return close_here(env, planner, config)

    at_grasp = close_from(first_close)
    assert at_grasp.success and at_grasp.grasp is None, at_grasp.reason
    assert (at_grasp.actions[: config.close_steps, 7] < 0).all()  # closes first, the arm held where it is
    assert np.abs(at_grasp.actions[: config.close_steps, :7] - at_grasp.actions[0, :7]).max() == 0
    above = close_from(max(0, first_close - 12))  # the hand still on its way down, a few centimetres above
    assert not above.success and above.reason in ("missed", "slipped")
    env.close()


@pytest.mark.sim
@pytest.mark.slow
def test_the_render_and_collect_hints_fix_what_they_name(cuboid_dataset):
    """Issue 40 §3: a hint is a promise. Each error below names a command; running it makes the error go away."""
    import json

    import h5py

    from lego_min.errors import UserError
    from lego_min.sim.collect import CollectConfig, collect_demos
    from lego_min.sim.dataset import DemoDataset
    from lego_min.sim.replay import render_observations
    from lego_min.vision.data import sample_frames

    # (at a size of its own: the other tests of this dataset render 32 px with both cameras)
    # rendered without a camera: the hint names render with it, and render renders such a file anew
    render_observations(cuboid_dataset, image_size=24, cameras=("left",), progress=False)
    with pytest.raises(UserError, match=r"lego-min render .* --image-size 24 --cameras left right"):
        sample_frames(DemoDataset(cuboid_dataset, image_size=24), cameras=("left", "right"))
    render_observations(cuboid_dataset, image_size=24, cameras=("left", "right"), progress=False)
    assert sample_frames(DemoDataset(cuboid_dataset, image_size=24), cameras=("left", "right")).shape[1:] == (24, 24, 3)

    # a mask lost from the observations: the hint (features) names render --replace, which renders every episode again
    path = cuboid_dataset / "observations_24.h5"
    with h5py.File(path, "a") as handle:
        del handle["traj_0/mask/left"]
    render_observations(cuboid_dataset, image_size=24, cameras=("left", "right"), progress=False, replace=True)
    assert DemoDataset(cuboid_dataset, image_size=24).load_episode(0)["mask"]["left"].shape[1:] == (24, 24)

    # an index that disagrees with the recording: the hint names collect, which rewrites the index
    index = json.loads((cuboid_dataset / "index.json").read_text())
    broken = [dict(r, length=r["length"] + 27) if r["episode_id"] == index[0]["episode_id"] else r for r in index]
    (cuboid_dataset / "index.json").write_text(json.dumps(broken))
    with pytest.raises(UserError, match=rf"lego-min collect --out {cuboid_dataset}"):
        DemoDataset(cuboid_dataset, image_size=24).load_episode(index[0]["episode_id"])
    collect_demos(CollectConfig(out=cuboid_dataset, toys=str(cuboid_dataset.parent / "toys.json"), demos_per_toy=2,
                                workers=1, progress=False))
    DemoDataset(cuboid_dataset, image_size=24).load_episode(index[0]["episode_id"])
