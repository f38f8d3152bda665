"""Reading frames from the demonstration dataset (`lego_min.sim.dataset.DemoDataset`, see docs/INTERFACES.md).

Vision needs only `ds.records` and `ds.load_episode(episode_id)`; anything with those two works, so a
subset (`ds.subset(...)`) or another dataset of the same layout can be passed directly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lego_min.errors import UserError


def open_dataset(dataset, image_size: int = 128):
    """A DemoDataset (returned as is) or its folder (opened with DemoDataset)."""
    if hasattr(dataset, "load_episode") and hasattr(dataset, "records"):
        return dataset
    path = Path(dataset)
    if not path.is_dir():
        raise FileNotFoundError(f"no dataset folder at {path}: run `lego-min collect` and `lego-min render` first.")
    try:
        from lego_min.sim.dataset import DemoDataset
    except ImportError as error:
        raise ImportError("lego_min.sim.dataset.DemoDataset is needed to read a demo folder.") from error
    return DemoDataset(path, image_size=image_size)


def dataset_root(ds) -> Path:
    """The folder a dataset object lives in (where its feature caches go)."""
    for name in ("dataset_dir", "root", "path", "directory"):
        value = getattr(ds, name, None)
        if value is not None:
            return Path(value)
    raise UserError(f"cannot tell where dataset {type(ds).__name__} lives: give it a `dataset_dir` attribute.")


def episode_ids(ds) -> list:
    return [record["episode_id"] for record in ds.records]


def sample_frames(ds, cameras=None, stride: int = 1, max_frames: int | None = None, seed: int = 0) -> np.ndarray:
    """uint8 (M, H, W, 3): every `stride`-th frame of the chosen cameras (all if None), episodes in random order,
    at most `max_frames` (so memory stays bounded on a laptop)."""
    ids = episode_ids(ds)
    if not ids:
        raise UserError("the dataset has no episodes.")
    order = np.random.default_rng(seed).permutation(len(ids))
    frames, total = [], 0
    wanted = tuple(cameras) if cameras else None
    for i in order:
        rgb = ds.load_episode(ids[i])["rgb"]
        if wanted is None:
            wanted = tuple(sorted(rgb))  # every camera of the first episode; each later one must have them all
        for camera in wanted:
            if camera not in rgb:
                what = "--cameras names" if cameras else "the dataset's first episode has"
                size = getattr(ds, "image_size", 128)
                raise UserError(f"episode {ids[i]} has no camera {camera!r} ({what} it; this one has {sorted(rgb)}): "
                                f"render the dataset again with it (`lego-min render {getattr(ds, 'dataset_dir', 'DATASET')} --image-size "
                                f"{size} --cameras {' '.join(dict.fromkeys([*sorted(rgb), camera]))}` renders a file "
                                "that lacks a camera anew) or pick the cameras with --cameras")
            chunk = np.asarray(rgb[camera][::stride])
            if max_frames is not None:
                chunk = chunk[: max_frames - total]
            frames.append(chunk)
            total += len(chunk)
            if max_frames is not None and total >= max_frames:
                return np.concatenate(frames)
    return np.concatenate(frames)
