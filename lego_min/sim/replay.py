"""Observations for recorded demos, rendered by replaying their env states.

Planning runs without cameras (fast); images are made afterwards by setting the simulator to each
recorded state and rendering. So a dataset can be re-rendered at another image size or lighting without
planning again. Output: `observations_<size>.h5` with, per episode, `traj_<id>/rgb/<camera>` (T,H,W,3)
uint8, `traj_<id>/mask/<camera>` (T,H,W) bool, `traj_<id>/state` (T,8) and `traj_<id>/action` (T,8)
float32. Observation t is the state before action t (env states 0 .. T-1).

Like collection, rendering writes one file per episode first (crash-safe, resumable), then merges.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from lego_min.sim import recording

from lego_min.sim.cameras import POLICY_CAMERAS as DEFAULT_CAMERAS


@dataclass
class RenderTiming:
    episodes: int = 0
    frames: int = 0
    seconds: float = 0.0  # wall time in render_episode (scene reset + frames), env creation excluded
    cpu_seconds: float = 0.0  # the same in CPU time: the cost without contention


def observations_path(dataset_dir: Path, image_size: int) -> Path:
    return Path(dataset_dir) / f"observations_{int(image_size)}.h5"


def make_render_env(record: dict, image_size: int, cameras, scene_overrides: dict | None = None):
    """An env with cameras that rebuilds the episode's scene from its recorded env kwargs."""
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec

    kwargs = record["env_kwargs"]
    scene = dict(kwargs["scene_config"])
    scene.update(image_size=int(image_size), cameras=tuple(cameras), **(scene_overrides or {}))
    return make_env(ObjectSpec.from_dict(kwargs["obj"]), SceneConfig(**scene), obs_mode="rgb+segmentation",
                    embodiment=kwargs.get("embodiment", "panda"))  # demos before chapter 7b name no body: the Panda


def render_episode(env, record: dict, data: dict) -> dict:
    """rgb/mask per camera, state and action of one episode, by replaying its env states in `env`."""
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.observation import observe

    base = env.unwrapped
    env.reset(seed=record["reset_kwargs"].get("seed"),
              options={"object": ObjectSpec.from_dict(record["env_kwargs"]["obj"]), **record["reset_kwargs"].get("options", {})})
    length = len(data["actions"])
    rgb: dict[str, list] = {}
    mask: dict[str, list] = {}
    states = []
    for t in range(length):
        base.set_state_dict(recording.state_at(data["env_states"], t))
        observation = observe(env, base.get_obs())
        for camera, image in observation.rgb.items():
            rgb.setdefault(camera, []).append(image)
            mask.setdefault(camera, []).append(observation.mask[camera])
        states.append(observation.state)
    return dict(
        rgb={c: np.stack(v) for c, v in rgb.items()},
        mask={c: np.stack(v) for c, v in mask.items()},
        state=np.stack(states).astype(np.float32),
        action=np.asarray(data["actions"], np.float32),
    )


def write_observation_file(path: Path, episode_id: int, obs: dict) -> None:
    """One episode's observations (rgb, mask per camera, state, action) as traj_<id> of a new h5 file, atomically."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with h5py.File(tmp, "w") as handle:
        _write_obs_group(handle.create_group(f"traj_{episode_id}"), obs)
    os.replace(tmp, path)


def _write_obs_group(group: h5py.Group, obs: dict) -> None:
    for camera, frames in obs["rgb"].items():
        # gzip on image sequences, like ManiSkill's RecordEpisode
        group.create_dataset(f"rgb/{camera}", data=frames, compression="gzip", compression_opts=4, chunks=(1, *frames.shape[1:]))
        group.create_dataset(f"mask/{camera}", data=obs["mask"][camera], compression="gzip", compression_opts=4)
    group.create_dataset("state", data=obs["state"])
    group.create_dataset("action", data=obs["action"])


def _render_worker(args) -> RenderTiming:
    dataset_dir, episode_ids, image_size, cameras, scene_overrides, queue = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    dataset_dir = Path(dataset_dir)
    _, records = recording.load_trajectories(dataset_dir)
    parts = dataset_dir / f"obs_parts_{image_size}"
    env = None
    timing = RenderTiming()
    for episode_id in episode_ids:
        record = records[episode_id]
        data = recording.read_trajectory(dataset_dir, episode_id)
        if env is None:
            env = make_render_env(record, image_size, cameras, scene_overrides)
        t0, c0 = time.perf_counter(), time.process_time()
        obs = render_episode(env, record, data)
        timing.seconds += time.perf_counter() - t0
        timing.cpu_seconds += time.process_time() - c0
        timing.frames += len(obs["action"]) * len(cameras)
        timing.episodes += 1
        write_observation_file(parts / f"ep_{episode_id:06d}.h5", episode_id, obs)
        if queue is not None:
            queue.put(1)
    if env is not None:
        env.close()
    return timing


def render_observations(dataset_dir, image_size: int = 128, cameras=DEFAULT_CAMERAS, workers: int = 1,
                        scene_overrides: dict | None = None, progress: bool = True, replace: bool = False) -> Path:
    """Render (or resume rendering) observations_<image_size>.h5 for every episode of a dataset. An existing file
    rendered without one of `cameras`, or any with `replace`, is rendered again from the start. One render per
    dataset and image size at a time: a second one would delete the first's unfinished parts."""
    from lego_min.locks import FolderLock

    dataset_dir = Path(dataset_dir)
    _, records = recording.load_trajectories(dataset_dir)
    with FolderLock(dataset_dir, f"lego-min render {image_size}px"):
        return _render_observations(dataset_dir, records, image_size, cameras, workers, scene_overrides, progress,
                                    replace)


def _render_observations(dataset_dir: Path, records: dict, image_size: int, cameras, workers: int,
                         scene_overrides: dict | None, progress: bool, replace: bool) -> Path:
    from tqdm.auto import tqdm

    parts = dataset_dir / f"obs_parts_{image_size}"
    out = observations_path(dataset_dir, image_size)
    merged_before: set[int] = set()
    stale = replace
    if out.exists():  # episodes rendered by an earlier run are reused (a dataset that grew renders only the new ones)
        with recording.open_h5(out) as old:
            merged_before = {int(k.split("_")[1]) for k in old.keys()} & set(records)
            rendered_with = [str(c) for c in old.attrs.get("cameras", [])]
        stale = stale or not set(cameras) <= set(rendered_with)
    if stale:  # every episode again; the parts of an earlier run may lack the cameras too
        merged_before = set()
        shutil.rmtree(parts, ignore_errors=True)
    parts.mkdir(exist_ok=True)
    for tmp in parts.glob("*.tmp*"):
        tmp.unlink()
    done = {int(p.stem.split("_")[1]) for p in parts.glob("ep_*.h5")} | merged_before
    todo = sorted(set(records) - done)
    if not todo and merged_before == set(records):
        shutil.rmtree(parts, ignore_errors=True)
        return out
    bar = tqdm(total=len(records), initial=len(records) - len(todo), desc=f"render {image_size}px", unit="demo", disable=not progress)
    timing = RenderTiming()
    if todo and workers <= 1:
        class _Bar:
            def put(self, n):
                bar.update(n)
        timing = _render_worker((str(dataset_dir), todo, image_size, tuple(cameras), scene_overrides, _Bar()))
    elif todo:
        # episodes of one toy go to the same worker, so each worker rebuilds the scene as rarely as possible
        by_toy: dict[str, list[int]] = {}
        for i in todo:
            by_toy.setdefault(records[i]["toy_id"], []).append(i)
        chunks = [[] for _ in range(workers)]
        for k, ids in enumerate(by_toy.values()):
            chunks[k % workers].extend(ids)
        chunks = [c for c in chunks if c]
        from lego_min.locks import die_with_parent

        context = mp.get_context("spawn")
        with context.Manager() as manager:
            queue = manager.Queue()
            with context.Pool(len(chunks), initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
                pending = pool.map_async(_render_worker, [(str(dataset_dir), c, image_size, tuple(cameras), scene_overrides, queue) for c in chunks])
                while not pending.ready() or not queue.empty():
                    try:
                        bar.update(queue.get(timeout=0.5))
                    except Exception:
                        continue
                for t in pending.get():
                    timing.episodes += t.episodes
                    timing.frames += t.frames
                    timing.seconds += t.seconds
                    timing.cpu_seconds += t.cpu_seconds
    bar.close()
    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    with h5py.File(tmp, "w") as merged:
        for episode_id in sorted(records):
            part_file = parts / f"ep_{episode_id:06d}.h5"
            source = part_file if part_file.exists() else out
            with recording.open_h5(source) as part:
                part.copy(part[f"traj_{episode_id}"], merged, name=f"traj_{episode_id}")
        merged.attrs["image_size"] = int(image_size)
        merged.attrs["cameras"] = list(cameras)
    os.replace(tmp, out)
    shutil.rmtree(parts, ignore_errors=True)  # merged: the per-episode files are no longer needed
    recording.atomic_write_text(dataset_dir / f"render_{image_size}.json", __import__("json").dumps(
        dict(episodes=timing.episodes, frames=timing.frames, seconds=timing.seconds, cpu_seconds=timing.cpu_seconds,
             ms_per_frame=1000 * timing.seconds / max(timing.frames, 1),
             cpu_ms_per_frame=1000 * timing.cpu_seconds / max(timing.frames, 1), cameras=list(cameras))))
    return out


def write_demo_video(dataset_dir, path, episode_ids=None, image_size: int = 128, fps: int = 20, max_episodes: int = 4) -> Path:
    """An mp4 (imageio-ffmpeg) or, without ffmpeg, a GIF of a few rendered demos: cameras side by side."""
    import imageio.v2 as imageio

    from lego_min.sim.dataset import DemoDataset

    dataset = DemoDataset(dataset_dir, image_size=image_size)
    ids = list(episode_ids) if episode_ids is not None else dataset.episode_ids[:max_episodes]
    frames = []
    for episode_id in ids:
        episode = dataset.load_episode(episode_id)
        cameras = sorted(episode["rgb"])
        for t in range(len(episode["action"])):
            frames.append(np.concatenate([episode["rgb"][c][t] for c in cameras], axis=1))
        frames.extend([frames[-1]] * (fps // 2))  # a short pause between demos
    dataset.close()
    path = Path(path)
    try:
        import imageio_ffmpeg  # noqa: F401

        path = path.with_suffix(".mp4")
        # macro_block_size=1: frame sizes like 256x128 are fine without rescaling
        imageio.mimwrite(path, frames, fps=fps, macro_block_size=1)
    except ImportError:
        path = path.with_suffix(".gif")
        imageio.mimwrite(path, frames[::2], duration=2 / fps)
    return path
