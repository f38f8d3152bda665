"""The toy demos as a LeRobot v3.0 dataset, so they can finetune the VLAs the paper compares against
(pi0-FAST through openpi or LeRobot, OpenVLA-OFT).

Layout (LeRobot's `codebase_version` "v3.0"; many episodes per file, located through the episodes table):

    meta/info.json                                   fps, features, path templates, totals
    meta/stats.json                                  min / max / mean / std / count per feature
    meta/tasks.parquet                               task string (index) -> task_index
    meta/episodes/chunk-000/file-000.parquet         per episode: length, its rows, its video segments
    data/chunk-000/file-000.parquet                  one row per frame: state, action, masks, indices
    videos/observation.images.<cam>/chunk-000/file-000.mp4   H.264, the episodes back to back

Frame t holds observation t (the images, the target masks, `observation.state`) and `action` t, the
command sent after it (the demo dataset's convention, docs/INTERFACES.md). `observation.state` is the 7 joint
positions (rad) and the gripper opening (m); `action` the 7 absolute joint targets and the gripper command
(+1 open, -1 closed). The target masks are exact (0/1 per pixel, `observation.mask.<cam>`), so they live in
the parquet rows, not in a lossy video.

The dataset is written into `<out>.partial` and renamed to `<out>` when complete: a killed export leaves no
half dataset that a loader would take for a whole one; rerunning starts it again.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego_min.errors import UserError
from lego_min.staging import publish, staged

CODEBASE_VERSION = "v3.0"
FPS = 20  # LegoPick's control rate
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
JOINT_NAMES = [f"panda_joint{i}" for i in range(1, 8)]
INSTALL_HINT = "pip install -e '.[lerobot]'"


@dataclass
class LeRobotExportConfig:
    """`lego-min export lerobot`: a demo dataset folder as a LeRobot v3.0 dataset."""

    demos: Path
    """demo dataset folder (`lego-min collect` + `lego-min render`)"""
    out: Path
    """the new dataset's folder (must not exist yet, unless --overwrite)"""
    image_size: int = 128
    """which rendering of the demos (observations_<size>.h5)"""
    task: str = "pick up the object"
    """the language instruction stored with every episode"""
    episodes_per_file: int = 500
    """episodes per parquet / mp4 file before a new file starts"""
    repo_id: str = "lego-min/toy-grasps"
    """the name recorded in info.json (a Hugging Face dataset id, if you push it)"""
    overwrite: bool = False


def export_lerobot(config: LeRobotExportConfig) -> Path:
    """Write the dataset; returns its folder."""
    pa, pq = _arrow()
    from lego_min.sim.dataset import DemoDataset

    out = Path(config.out).expanduser()
    if config.episodes_per_file < 1:
        raise UserError(f"--episodes-per-file must be >= 1, got {config.episodes_per_file}")
    _check_out(out, Path(config.demos).expanduser(), config.overwrite)
    demos = DemoDataset(config.demos, image_size=config.image_size)
    if not len(demos):
        raise UserError(f"{config.demos} holds no episodes: collect demos first (`lego-min collect`)")
    first = demos.load_episode(demos.episode_ids[0])
    cameras = sorted(first["rgb"])
    height, width = first["rgb"][cameras[0]].shape[1:3]
    with staged(out, "lego-min export lerobot") as partial:  # one export per --out; an error removes the staging
        _write_dataset(config, demos, first, cameras, height, width, partial, pa, pq)
        return publish(partial, out)  # _check_out made sure out is empty or an export of ours


def _write_dataset(config: LeRobotExportConfig, demos, first: dict, cameras: list[str], height: int, width: int,
                   partial: Path, pa, pq) -> None:
    """Every episode's rows and videos, the episodes' table, the statistics and info.json, into `partial`."""
    features = _features(cameras, height, width)
    episodes, stats = [], _RunningStats()
    files = _Files(partial, cameras, pa, pq)
    index = 0
    for i, episode_id in enumerate(demos.episode_ids):
        file_index = i // config.episodes_per_file
        episode = first if i == 0 else demos.load_episode(episode_id)
        length = len(episode["action"])
        rows = {
            "observation.state": episode["state"].astype(np.float32),
            "action": episode["action"].astype(np.float32),
            **{f"observation.mask.{c}": episode["mask"][c].astype(np.uint8) for c in cameras},
            "timestamp": (np.arange(length) / FPS).astype(np.float32),
            "frame_index": np.arange(length, dtype=np.int64),
            "episode_index": np.full(length, i, dtype=np.int64),
            "index": np.arange(index, index + length, dtype=np.int64),
            "task_index": np.zeros(length, dtype=np.int64),
        }
        segments = files.add(file_index, rows, {c: episode["rgb"][c] for c in cameras})
        record = {
            "episode_index": i,
            "tasks": [config.task],
            "length": length,
            "data/chunk_index": file_index // CHUNKS_SIZE, "data/file_index": file_index % CHUNKS_SIZE,
            "dataset_from_index": index, "dataset_to_index": index + length,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
            "lego_min/episode_id": int(episode_id),
            "lego_min/toy_id": demos.records[i]["toy_id"],
        }
        for camera, (start_s, end_s) in segments.items():
            key = f"observation.images.{camera}"
            record |= {f"videos/{key}/chunk_index": file_index // CHUNKS_SIZE, f"videos/{key}/file_index": file_index % CHUNKS_SIZE,
                       f"videos/{key}/from_timestamp": start_s, f"videos/{key}/to_timestamp": end_s}
        episodes.append(record)
        stats.add(rows, {c: episode["rgb"][c] for c in cameras})
        index += length
    files.close()
    demos.close()

    meta = partial / "meta"
    pq.write_table(pa.Table.from_pylist(episodes), _make_parent(partial / EPISODES_PATH.format(chunk_index=0, file_index=0)))
    _write_tasks(meta / "tasks.parquet", [config.task])
    (meta / "stats.json").write_text(json.dumps(stats.result(cameras), indent=1))
    n_files = (len(episodes) - 1) // config.episodes_per_file + 1
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "panda",
        "total_episodes": len(episodes),
        "total_frames": index,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": FPS,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features,
        "lego_min": {"source": str(Path(config.demos).resolve()), "image_size": config.image_size,
                     "repo_id": config.repo_id, "data_files": n_files},
    }
    (meta / "info.json").write_text(json.dumps(info, indent=4))


def _is_our_export(folder: Path) -> bool:
    """The folder holds a dataset this exporter wrote (its info.json carries the lego_min block)."""
    try:
        info = json.loads((folder / "meta" / "info.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and "lego_min" in info


def _check_out(out: Path, demos: Path, overwrite: bool) -> None:
    """Refuse an --out that would remove the demos being read or a folder this command did not write."""
    out_resolved, demos_resolved = out.resolve(), demos.resolve()
    if out_resolved == demos_resolved or out_resolved in demos_resolved.parents:
        raise UserError(f"--out {out} is (or contains) the demo dataset --demos {demos} that the export reads: "
                        "pass an --out outside it")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file, not a folder: pass another --out")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise UserError(f"{out} already exists and is not empty: pass another --out, or --overwrite to replace it")
        if not _is_our_export(out):
            raise UserError(f"{out} is not a LeRobot dataset written by `lego-min export lerobot` (no meta/info.json "
                            "of ours), so --overwrite will not remove it: pass another --out")


def _arrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise UserError(f"the LeRobot export writes parquet files with pyarrow, which is not installed: {INSTALL_HINT}") from None
    return pa, pq


def _make_parent(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _features(cameras: list[str], height: int, width: int) -> dict:
    """info.json's features: LeRobot's names, dtypes and shapes."""
    video_info = {"video.height": height, "video.width": width, "video.codec": "h264", "video.pix_fmt": "yuv420p",
                  "video.is_depth_map": False, "video.fps": FPS, "video.channels": 3, "has_audio": False}
    features = {
        f"observation.images.{c}": {"dtype": "video", "shape": [height, width, 3],
                                    "names": ["height", "width", "channels"], "info": video_info}
        for c in cameras
    }
    features |= {f"observation.mask.{c}": {"dtype": "uint8", "shape": [height, width], "names": ["height", "width"]}
                 for c in cameras}
    features["observation.state"] = {"dtype": "float32", "shape": [8], "names": JOINT_NAMES + ["gripper_opening_m"]}
    features["action"] = {"dtype": "float32", "shape": [8], "names": JOINT_NAMES + ["gripper_command"]}
    for name, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                        ("index", "int64"), ("task_index", "int64")):
        features[name] = {"dtype": dtype, "shape": [1], "names": None}
    return features


def _write_tasks(path: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet: LeRobot reads it with pandas, the task string as the index."""
    try:
        import pandas as pd
    except ImportError:
        raise UserError(f"the LeRobot export writes meta/tasks.parquet with pandas, which is not installed: {INSTALL_HINT}") from None
    pd.DataFrame({"task_index": range(len(tasks))}, index=pd.Index(tasks, name="task")).to_parquet(path)


class _Files:
    """The open data parquet file and one mp4 per camera for the current file index."""

    def __init__(self, root: Path, cameras: list[str], pa, pq):
        self.root, self.cameras, self.pa, self.pq = root, cameras, pa, pq
        self.file_index, self.writer, self.videos, self.frames_in_file = None, None, {}, 0

    def add(self, file_index: int, rows: dict, rgb: dict) -> dict[str, tuple[float, float]]:
        """Append one episode; returns each camera's (from_timestamp, to_timestamp) in its video file."""
        if file_index != self.file_index:
            self.close()
            self._open(file_index)
        table = self._table(rows)
        if self.writer is None:
            path = _make_parent(self.root / DATA_PATH.format(chunk_index=file_index // CHUNKS_SIZE, file_index=file_index % CHUNKS_SIZE))
            self.writer = self.pq.ParquetWriter(path, table.schema)
        self.writer.write_table(table)
        start = self.frames_in_file
        for camera in self.cameras:
            for frame in rgb[camera]:
                self.videos[camera].append_data(np.ascontiguousarray(frame))
        self.frames_in_file += len(rows["action"])
        return {c: (start / FPS, self.frames_in_file / FPS) for c in self.cameras}

    def _table(self, rows: dict):
        pa = self.pa
        columns = {}
        for name, values in rows.items():
            if values.ndim == 1:
                columns[name] = pa.array(values)
            elif values.ndim == 2:  # (T, D) -> list<D>
                columns[name] = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
            else:  # (T, H, W) -> list<list<W>> of H rows, what datasets.Array2D reads
                inner = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[2])
                columns[name] = pa.FixedSizeListArray.from_arrays(inner, values.shape[1])
        return pa.table(columns)

    def _open(self, file_index: int) -> None:
        import imageio.v2 as imageio

        self.file_index, self.frames_in_file = file_index, 0
        for camera in self.cameras:
            path = _make_parent(self.root / VIDEO_PATH.format(video_key=f"observation.images.{camera}",
                                                               chunk_index=file_index // CHUNKS_SIZE, file_index=file_index % CHUNKS_SIZE))
            # every other frame a key frame (LeRobot's g=2): a loader seeks to any timestamp cheaply
            self.videos[camera] = imageio.get_writer(path, fps=FPS, codec="libx264", pixelformat="yuv420p", macro_block_size=1,
                                                     quality=None, ffmpeg_params=["-crf", "18", "-g", "2"])

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        for video in self.videos.values():
            video.close()
        self.videos = {}


class _RunningStats:
    """meta/stats.json: per feature min, max, mean, std and count; images per channel in [0, 1], shape (3, 1, 1)."""

    def __init__(self):
        self.sums: dict[str, dict] = {}

    def _add(self, name: str, values: np.ndarray, axes: tuple[int, ...]) -> None:
        values = values.astype(np.float64)
        s = self.sums.setdefault(name, {"n": 0, "sum": 0.0, "sq": 0.0, "min": None, "max": None})
        s["n"] += int(np.prod([values.shape[a] for a in axes]))
        s["sum"] = s["sum"] + values.sum(axis=axes)
        s["sq"] = s["sq"] + (values**2).sum(axis=axes)
        low, high = values.min(axis=axes), values.max(axis=axes)
        s["min"] = low if s["min"] is None else np.minimum(s["min"], low)
        s["max"] = high if s["max"] is None else np.maximum(s["max"], high)

    def add(self, rows: dict, rgb: dict) -> None:
        for name in ("observation.state", "action"):
            self._add(name, rows[name], (0,))
        for name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            self._add(name, rows[name][:, None], (0,))
        for camera, frames in rgb.items():
            self._add(f"observation.images.{camera}", frames[::4] / 255.0, (0, 1, 2))  # every 4th frame is plenty
            self._add(f"observation.mask.{camera}", rows[f"observation.mask.{camera}"][:, None], (0, 2, 3))

    def result(self, cameras: list[str]) -> dict:
        out = {}
        for name, s in self.sums.items():
            mean = s["sum"] / s["n"]
            std = np.sqrt(np.maximum(s["sq"] / s["n"] - mean**2, 0.0))
            entry = {"min": s["min"], "max": s["max"], "mean": mean, "std": std}
            if name.startswith("observation.images."):
                entry = {k: np.asarray(v).reshape(3, 1, 1) for k, v in entry.items()}
            out[name] = {k: np.asarray(v).tolist() for k, v in entry.items()} | {"count": [s["n"]]}
        return out
