"""Writing demonstrations in ManiSkill's trajectory format, one crash-safe file per episode.

A collection run writes each successful episode to `<out>/episodes/ep_<id>.h5` (written to a temporary
name, flushed, then renamed, so a file with the final name is always complete). A killed run therefore
loses at most the episode in flight, and a restart skips every episode whose file exists. `finalize`
merges the per-episode files into ManiSkill's `trajectories.h5` + `trajectories.json` and writes
`index.json`. Every reader goes through `open_h5`, which names a truncated or corrupt file and says how
to fix it instead of half-reading it.

Per-episode layout (identical to ManiSkill's RecordEpisode): `traj_<id>/actions` (T, 8) float32,
`terminated`/`truncated`/`success` (T,) bool, `env_states/actors/<name>` (T+1, 13) and
`env_states/articulations/<name>` (T+1, 13 + 2 dof) float32. Episode metadata lives in the json.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from lego_min.errors import DatasetError
from lego_min.sim.embodiment import embodiment

ENV_ID = "LegoPick-v1"
SOURCE_TYPE = "motionplanning"
SOURCE_DESC = "lego_min antipodal grasp sampling + mplib 0.1.1 screw/RRTConnect planning, pd_joint_pos"




@dataclass
class Episode:
    """One successful demonstration, ready to be written."""

    episode_id: int
    toy_id: str
    n_primitives: int
    demo_index: int
    reset_kwargs: dict  # {"seed": int, "options": {"placement": {...}}}: reproduces the initial scene
    env_kwargs: dict  # what make_env needs to rebuild this scene (object spec + scene config)
    actions: np.ndarray  # (T, action_dim) float32: 8 for the Panda, 12 for the hand (env_kwargs["embodiment"])
    env_states: dict  # nested dict of (T+1, ...) arrays, as env.get_state_dict() stacked over time
    success: np.ndarray  # (T,) bool
    info: dict = field(default_factory=dict)  # grasp used, attempts, planning time ...

    @property
    def length(self) -> int:
        return int(len(self.actions))

    def record(self) -> dict:
        """The episode's entry in trajectories.json (ManiSkill's keys plus ours)."""
        return dict(
            episode_id=self.episode_id,
            episode_seed=self.reset_kwargs.get("seed"),
            control_mode="pd_joint_pos",
            elapsed_steps=self.length,
            reset_kwargs=self.reset_kwargs,
            success=bool(self.success[-1]) if len(self.success) else False,
            toy_id=self.toy_id,
            n_primitives=self.n_primitives,
            demo_index=self.demo_index,
            length=self.length,
            env_kwargs=self.env_kwargs,
            info=self.info,
        )


def stack_states(states: list[dict]) -> dict:
    """[state_dict_t] (each leaf (1, D) tensor or array) -> nested dict of (T, D) float32 arrays."""
    first = states[0]
    if isinstance(first, dict):
        return {key: stack_states([s[key] for s in states]) for key in first}
    return np.stack([np.asarray(s, dtype=np.float32).reshape(-1) for s in states]).astype(np.float32)


def state_at(env_states: dict, t: int) -> dict:
    """The state dict of time step t (leaves (1, D), what env.set_state_dict expects)."""
    import torch

    return {k: state_at(v, t) if isinstance(v, dict) else torch.from_numpy(np.asarray(v[t])[None]) for k, v in env_states.items()}


def _write_tree(group: h5py.Group, tree: dict) -> None:
    for key, value in tree.items():
        if isinstance(value, dict):
            _write_tree(group.create_group(key, track_order=True), value)
        else:
            group.create_dataset(key, data=value)


def _read_tree(group: h5py.Group) -> dict:
    return {k: _read_tree(v) if isinstance(v, h5py.Group) else v[()] for k, v in group.items()}


def open_h5(path: Path, mode: str = "r") -> h5py.File:
    """h5py.File with a clear error for a missing, truncated or corrupt file."""
    path = Path(path)
    if mode == "r" and not path.is_file():
        raise DatasetError(f"missing dataset file {path}. Run `lego-min collect` (or `lego-min render`) to create it.")
    try:
        return h5py.File(path, mode)
    except OSError as error:
        raise DatasetError(
            f"{path} is truncated or corrupt and cannot be read ({error}). Delete it and re-run the command that "
            "wrote it (`lego-min collect` resumes and re-records only the missing episodes)."
        ) from error


def read_json(path: Path) -> dict | list:
    """json.load with a clear error for a missing or truncated file."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"missing dataset file {path}. Run `lego-min collect` to create it.")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(
            f"{path} is truncated or corrupt (invalid JSON: {error}). Delete it and re-run `lego-min collect`."
        ) from error


def atomic_write_text(path: Path, text: str) -> None:
    """Write to a temporary name, flush to disk, then rename: readers never see half a file."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "w") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------------------
# Per-episode files (written by the collection workers)
# --------------------------------------------------------------------------------------------------


def episode_path(out_dir: Path, episode_id: int) -> Path:
    return Path(out_dir) / "episodes" / f"ep_{episode_id:06d}.h5"


def write_episode(out_dir: Path, episode: Episode) -> Path:
    """Write one episode crash-safely (temp file + fsync + rename)."""
    path = episode_path(out_dir, episode.episode_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with h5py.File(tmp, "w") as handle:
        group = handle.create_group(f"traj_{episode.episode_id}", track_order=True)
        group.create_dataset("actions", data=np.asarray(episode.actions, np.float32))
        group.create_dataset("terminated", data=np.asarray(episode.success, bool))
        group.create_dataset("truncated", data=np.zeros(episode.length, bool))
        group.create_dataset("success", data=np.asarray(episode.success, bool))
        _write_tree(group.create_group("env_states", track_order=True), episode.env_states)
        handle.attrs["record"] = json.dumps(episode.record())
        handle.flush()
    with open(tmp, "rb+") as raw:
        os.fsync(raw.fileno())
    os.replace(tmp, path)
    return path


def completed_episode_ids(out_dir: Path) -> set[int]:
    """Episodes already on disk (a complete file exists). Leftover temp files of a killed run are removed."""
    folder = Path(out_dir) / "episodes"
    if not folder.is_dir():
        return set()
    for tmp in folder.glob("*.tmp*"):
        tmp.unlink(missing_ok=True)
    return {int(p.stem.split("_")[1]) for p in folder.glob("ep_*.h5")}


def read_episode_file(path: Path) -> tuple[dict, dict]:
    """(json record, arrays dict) of one per-episode file, checked for completeness."""
    with open_h5(path) as handle:
        try:
            record = json.loads(handle.attrs["record"])
            group = handle[f"traj_{record['episode_id']}"]
            data = _read_tree(group)
        except (KeyError, OSError, json.JSONDecodeError) as error:
            raise DatasetError(f"{path} is incomplete or corrupt ({error}); delete it and re-run `lego-min collect`.") from error
    length = record["length"]
    width = embodiment(record.get("env_kwargs", {}).get("embodiment", "panda")).action_dim  # the body it was recorded with
    if data["actions"].shape != (length, width) or _leading_lengths(data["env_states"]) != {length + 1}:
        raise DatasetError(f"{path} has inconsistent lengths (actions {data['actions'].shape}, T={length}); delete it and re-run `lego-min collect`.")
    return record, data


def _leading_lengths(tree: dict) -> set[int]:
    out: set[int] = set()
    for value in tree.values():
        out |= _leading_lengths(value) if isinstance(value, dict) else {len(value)}
    return out


# --------------------------------------------------------------------------------------------------
# Merging into the ManiSkill files + index
# --------------------------------------------------------------------------------------------------


def finalize(out_dir: Path, env_info: dict, extra: dict | None = None) -> list[dict]:
    """Merge episodes/*.h5 into trajectories.h5/.json and index.json (atomic renames). Returns the index."""
    out_dir = Path(out_dir)
    paths = sorted((out_dir / "episodes").glob("ep_*.h5"), key=lambda p: int(p.stem.split("_")[1]))
    records = []
    tmp_h5 = out_dir / f"trajectories.h5.tmp{os.getpid()}"
    with h5py.File(tmp_h5, "w") as merged:
        for path in paths:
            record, data = read_episode_file(path)
            group = merged.create_group(f"traj_{record['episode_id']}", track_order=True)
            _write_tree(group, data)
            records.append(record)
    os.replace(tmp_h5, out_dir / "trajectories.h5")
    trajectories = dict(env_info=env_info, source_type=SOURCE_TYPE, source_desc=SOURCE_DESC, episodes=records, **(extra or {}))
    atomic_write_text(out_dir / "trajectories.json", json.dumps(trajectories, indent=1))
    index = [{k: r[k] for k in ("episode_id", "toy_id", "n_primitives", "demo_index", "length")} for r in records]
    atomic_write_text(out_dir / "index.json", json.dumps(index, indent=1))
    return index


def load_trajectories(dataset_dir: Path) -> tuple[dict, dict[int, dict]]:
    """(trajectories.json content, {episode_id: json record}); checks the h5 lists the same episodes."""
    dataset_dir = Path(dataset_dir)
    meta = read_json(dataset_dir / "trajectories.json")
    records = {int(r["episode_id"]): r for r in meta["episodes"]}
    with open_h5(dataset_dir / "trajectories.h5") as handle:
        missing = [i for i in records if f"traj_{i}" not in handle]
    if missing:
        raise DatasetError(
            f"{dataset_dir / 'trajectories.h5'} lacks episodes {missing[:5]} listed in trajectories.json; "
            "re-run `lego-min collect` on this folder to rebuild both files."
        )
    return meta, records


def read_trajectory(dataset_dir: Path, episode_id: int) -> dict:
    """Arrays of one episode from trajectories.h5: actions, success, env_states."""
    path = Path(dataset_dir) / "trajectories.h5"
    with open_h5(path) as handle:
        key = f"traj_{episode_id}"
        if key not in handle:
            raise DatasetError(f"{path} has no episode {episode_id}.")
        try:
            return _read_tree(handle[key])
        except OSError as error:
            raise DatasetError(f"{path}: episode {episode_id} is corrupt ({error}); re-run `lego-min collect`.") from error
