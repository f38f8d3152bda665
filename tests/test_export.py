"""`lego-min export lerobot` (issue 10): the demos as a LeRobot v3.0 dataset, read back frame for frame.

`lerobot` itself does not install beside this stack (0.4.x pins torch < 2.8, >= 0.5 needs Python 3.12, and the
standalone `lerobot-dataset` 0.4.4 pins huggingface-hub < 0.36 and imports torchvision), so the reader below does
what `LeRobotDataset.__getitem__` does, with the libraries it uses: `datasets.load_dataset("parquet", ...)` with
the hf features built from info.json, the episodes table for the video segment, PyAV to decode the frame at
`from_timestamp + timestamp`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lego_min.cli import main



def write_moving_square_demos(root: Path, lengths=(7, 5, 6), size=64) -> Path:
    """A demo folder in the documented layout whose frames all differ: a square walks across a gradient."""
    import h5py

    root.mkdir(parents=True)
    records = []
    yy, xx = np.mgrid[:size, :size]
    with h5py.File(root / f"observations_{size}.h5", "w") as f:
        for i, n in enumerate(lengths):
            group = f.create_group(f"traj_{10 + i}")  # episode ids need not start at 0
            for c, camera in enumerate(("left", "right", "wrist")):
                rgb = np.zeros((n, size, size, 3), np.uint8)
                mask = np.zeros((n, size, size), bool)
                for t in range(n):
                    x0 = 4 + 6 * t + 3 * c
                    mask[t, 20 + 2 * i: 36 + 2 * i, x0: x0 + 14] = True
                    rgb[t, ..., 0] = (xx * 3 + 40 * c) % 256
                    rgb[t, ..., 1] = (yy * 3 + 30 * i) % 256
                    rgb[t, ..., 2] = 60
                    rgb[t][mask[t]] = (250, 250, 20)
                group.create_dataset(f"rgb/{camera}", data=rgb)
                group.create_dataset(f"mask/{camera}", data=mask)
            state = np.arange(n * 8, dtype=np.float32).reshape(n, 8) / 100 + i
            group.create_dataset("state", data=state)
            group.create_dataset("action", data=state + 0.5)
            records.append({"episode_id": 10 + i, "toy_id": f"toy_{i:03d}", "n_primitives": 1, "demo_index": 0, "length": n})
    (root / "index.json").write_text(json.dumps(records))
    return root


class LeRobotV3Reader:
    """LeRobotDataset's read path for a local v3.0 dataset (no hub, no torch)."""

    def __init__(self, root: Path):
        import datasets

        self.root = Path(root)
        self.info = json.loads((self.root / "meta" / "info.json").read_text())
        assert self.info["codebase_version"] == "v3.0"
        episode_files = sorted(str(p) for p in (self.root / "meta" / "episodes").glob("*/*.parquet"))
        self.episodes = datasets.load_dataset("parquet", data_files=episode_files, split="train")
        features = {}
        for name, spec in self.info["features"].items():  # lerobot.datasets.utils.get_hf_features_from_features
            shape = tuple(spec["shape"])
            if spec["dtype"] == "video":
                continue
            if shape == (1,):
                features[name] = datasets.Value(spec["dtype"])
            elif len(shape) == 1:
                features[name] = datasets.Sequence(datasets.Value(spec["dtype"]), length=shape[0])
            else:
                features[name] = datasets.Array2D(shape, spec["dtype"])
        data_files = sorted(str(p) for p in (self.root / "data").glob("*/*.parquet"))
        self.hf = datasets.load_dataset("parquet", data_files=data_files, features=datasets.Features(features), split="train")
        self.video_keys = [k for k, v in self.info["features"].items() if v["dtype"] == "video"]
        self._decoded: dict[str, list] = {}

    def __len__(self) -> int:
        return len(self.hf)

    def _frames(self, path: Path) -> list[tuple[float, np.ndarray]]:
        import av

        if str(path) not in self._decoded:
            with av.open(str(path)) as container:
                self._decoded[str(path)] = [(float(f.pts * f.time_base), f.to_ndarray(format="rgb24"))
                                            for f in container.decode(video=0)]
        return self._decoded[str(path)]

    def __getitem__(self, index: int) -> dict:
        item = self.hf[index]
        episode = self.episodes[item["episode_index"]]
        for key in self.video_keys:
            path = self.root / self.info["video_path"].format(
                video_key=key, chunk_index=episode[f"videos/{key}/chunk_index"], file_index=episode[f"videos/{key}/file_index"])
            when = episode[f"videos/{key}/from_timestamp"] + item["timestamp"]
            frames = self._frames(path)
            gap, frame = min(((abs(t - when), f) for t, f in frames), key=lambda x: x[0])
            assert gap < 1e-4 + 0.5 / self.info["fps"], f"no frame at {when} s in {path}"  # LeRobot's tolerance_s
            item[key] = frame
        return item


def test_export_reads_back_frame_for_frame(tmp_path, capsys):
    from lego_min.sim.dataset import DemoDataset

    demos = write_moving_square_demos(tmp_path / "demos")
    out = tmp_path / "lerobot"
    assert main([str(a) for a in ["export", "lerobot", "--demos", demos, "--out", out, "--image-size", "64", "--episodes-per-file", "2"]]) == 0
    assert "3 episodes, 18 frames" in capsys.readouterr().out
    reader = LeRobotV3Reader(out)
    source = DemoDataset(demos, image_size=64)
    assert len(reader) == 18 and reader.info["total_episodes"] == 3
    assert sorted(p.name for p in (out / "data").glob("*/*.parquet")) == ["file-000.parquet", "file-001.parquet"]
    index = 0
    for e, episode_id in enumerate(source.episode_ids):
        episode = source.load_episode(episode_id)
        for t in range(len(episode["action"])):
            item = reader[index]
            assert (item["episode_index"], item["frame_index"], item["index"]) == (e, t, index)
            np.testing.assert_array_equal(np.asarray(item["observation.state"], np.float32), episode["state"][t])
            np.testing.assert_array_equal(np.asarray(item["action"], np.float32), episode["action"][t])
            for camera in ("left", "right", "wrist"):
                np.testing.assert_array_equal(np.asarray(item[f"observation.mask.{camera}"], bool), episode["mask"][camera][t])
                frame = item[f"observation.images.{camera}"].astype(int)
                errors = [np.abs(frame - episode["rgb"][camera][s].astype(int)).mean() for s in range(len(episode["action"]))]
                assert errors[t] < 4.0, (camera, e, t, errors[t])  # H.264 at crf 18: close to the source...
                assert int(np.argmin(errors)) == t  # ...and the frame of this step, not a neighbour
            index += 1
    tasks = __import__("pandas").read_parquet(out / "meta" / "tasks.parquet")
    assert list(tasks.index) == ["pick up the object"] and list(tasks["task_index"]) == [0]
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert np.asarray(stats["observation.images.left"]["mean"]).shape == (3, 1, 1)
    np.testing.assert_allclose(stats["action"]["min"], np.min([source.load_episode(i)["action"].min(0) for i in source.episode_ids], 0))
    assert reader.episodes[1]["lego_min/episode_id"] == 11 and reader.episodes[1]["lego_min/toy_id"] == "toy_001"


def test_export_refuses_to_replace_a_dataset_and_leaves_no_partial(tmp_path, capsys):
    demos = write_moving_square_demos(tmp_path / "demos", lengths=(3,))
    out = tmp_path / "lerobot"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["export", "lerobot", "--demos", str(demos), "--out", str(out), "--image-size", "64"]) == 2
    assert "already exists and is not empty" in capsys.readouterr().err
    # --overwrite replaces only an export of ours: a folder of someone else's stays as it was
    assert main(["export", "lerobot", "--demos", str(demos), "--out", str(out), "--image-size", "64", "--overwrite"]) == 2
    assert "not a LeRobot dataset written by `lego-min export lerobot`" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "mine"
    ours = tmp_path / "ours"
    assert main(["export", "lerobot", "--demos", str(demos), "--out", str(ours), "--image-size", "64"]) == 0
    (ours / "stale.txt").write_text("from an earlier export")
    assert main(["export", "lerobot", "--demos", str(demos), "--out", str(ours), "--image-size", "64", "--overwrite"]) == 0
    assert not (ours / "stale.txt").exists() and not ours.with_name("ours.partial").exists()
    assert (ours / "meta" / "info.json").exists()


def test_export_never_removes_its_input_or_a_folder_it_did_not_write(tmp_path, capsys):
    demos = write_moving_square_demos(tmp_path / "project" / "demos", lengths=(3,))
    (tmp_path / "project" / "notes.txt").write_text("mine")
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    for out in (demos, demos.parent):  # the demos themselves, and the folder holding them
        assert main(["export", "lerobot", "--demos", str(demos), "--out", str(out), "--image-size", "64",
                     "--overwrite"]) == 2
        assert "the demo dataset --demos" in capsys.readouterr().err
    stranger = tmp_path / "other.partial"  # a folder named like the export's staging folder, not written by it
    stranger.mkdir()
    (stranger / "keep.txt").write_text("mine")
    assert main(["export", "lerobot", "--demos", str(demos), "--out", str(tmp_path / "other"), "--image-size", "64"]) == 2
    assert "was not written by `lego-min export lerobot`" in capsys.readouterr().err
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert after == sorted(before + [Path("other.partial"), Path("other.partial/keep.txt")])


    assert main(["export", "parquet"]) == 2
    assert "unknown export format 'parquet'" in capsys.readouterr().err
