"""Issue 40 §1: every command that writes an output folder holds it for its whole run. A second writer is refused
in one line naming the first (pid, since when), before it reads, removes or writes anything there; a finished or
refused run leaves no lock file behind. (train and eval: tests/test_policy.py, tests/test_evaluate.py; deploy:
tests/test_deploy.py.)"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from contextlib import contextmanager
from pathlib import Path

import h5py
import pytest

from lego_min.errors import FolderBusyError
from lego_min.locks import FolderLock

FORK = mp.get_context("fork")


@contextmanager
def held_elsewhere(folder: Path, what: str, file_name: str | None = None):
    """Another process in the middle of its run, holding `folder`'s lock."""
    started, release = FORK.Event(), FORK.Event()

    def hold() -> None:
        with FolderLock(folder, what, file_name=file_name):
            started.set()
            release.wait(60)

    holder = FORK.Process(target=hold)
    holder.start()
    try:
        assert started.wait(30)
        yield holder.pid
    finally:
        release.set()
        holder.join(30)


def test_the_lock_names_its_holder_and_leaves_no_file_behind(tmp_path):
    with held_elsewhere(tmp_path, "lego-min render 32px") as pid:
        with pytest.raises(FolderBusyError, match=rf"being written by pid {pid} .*since \d\d:\d\d:\d\d"):
            with FolderLock(tmp_path, "lego-min render 32px"):
                pass
        with FolderLock(tmp_path, "lego-min train"):  # another command's lock on the same folder is another lock
            pass
    with FolderLock(tmp_path, "lego-min render 32px"):  # free again once its holder has finished
        assert len(list(tmp_path.glob(".*.lock"))) == 1
    assert list(tmp_path.iterdir()) == []


def test_a_second_pretraining_into_one_folder_is_refused_even_with_overwrite(tmp_path):
    from lego_min.vision.cli import run_pretrain

    out = tmp_path / "encoder"
    args = ["--data", "synthetic", "--out", str(out), "--steps", "2", "--batch-size", "4", "--synthetic-frames", "8",
            "--warmup-steps", "1", "--no-progress"]
    with held_elsewhere(out, "lego-min pretrain"):
        for extra in ([], ["--overwrite"]):
            with pytest.raises(FolderBusyError, match="is being written by"):
                run_pretrain([*args, *extra], prog="lego-min pretrain")
        assert [p.name for p in out.iterdir()] == [".lego-min-pretrain.lock"]  # the holder's: nothing of ours
    run_pretrain(args, prog="lego-min pretrain")
    assert (out / "model.safetensors").exists() and not list(out.glob(".*.lock"))


def _tiny_dataset(root: Path) -> Path:
    root.mkdir()
    (root / "trajectories.json").write_text(json.dumps({"episodes": [{"episode_id": 0, "toy_id": "t"}]}))
    with h5py.File(root / "trajectories.h5", "w") as handle:
        handle.create_group("traj_0")
    return root


def test_a_second_render_of_one_dataset_is_refused_before_it_removes_the_first_ones_parts(tmp_path):
    from lego_min.sim.replay import render_observations

    dataset = _tiny_dataset(tmp_path / "ds")
    parts = dataset / "obs_parts_32"
    parts.mkdir()
    (parts / "ep_000000.h5.tmp123").write_bytes(b"the first render's episode in progress")
    with held_elsewhere(dataset, "lego-min render 32px"):
        with pytest.raises(FolderBusyError, match="is being written by"):
            render_observations(dataset, image_size=32, progress=False)
    assert (parts / "ep_000000.h5.tmp123").exists()


def test_a_second_package_or_export_into_one_folder_is_refused_and_the_first_ones_staging_survives(tmp_path):
    from lego_min.staging import MARKER, staged

    out = tmp_path / "package"
    staging = tmp_path / "package.partial"
    staging.mkdir()
    (staging / MARKER).touch()
    (staging / "model.safetensors").write_bytes(b"the first run's weights, being written")
    with held_elsewhere(tmp_path, "lego-min package", file_name=".package.lock"):
        with pytest.raises(FolderBusyError, match="is being written by"):
            with staged(out, "lego-min package"):
                pass
    assert (staging / "model.safetensors").exists()
    with pytest.raises(RuntimeError, match="broken"):  # once free: a killed run's staging is replaced; an error
        with staged(out, "lego-min package") as fresh:  # inside removes the new one and touches no output
            assert not (fresh / "model.safetensors").exists()
            raise RuntimeError("broken")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_second_pipeline_on_one_run_folder_is_refused_before_it_writes(tmp_path):
    from lego_min import pipeline

    root = tmp_path / "run"
    with held_elsewhere(root, "lego-min pipeline"):
        with pytest.raises(FolderBusyError, match="is being written by"):
            pipeline.run_profile(pipeline.PROFILES["smoke"], pipeline.PipelineConfig(profile="smoke", root=root))
    assert not (root / "profile.json").exists() and not (root / "steps").exists()
    assert os.listdir(root) == []
