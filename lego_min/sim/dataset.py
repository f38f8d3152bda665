"""`DemoDataset`: the demo folder as the policy and the encoders read it (see docs/INTERFACES.md).

`index.json` holds one small record per episode, so subsets (by toys, demos per toy, total) are cheap
list filters; images are read from `observations_<size>.h5` only in `load_episode`.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from lego_min.errors import MissingNameError, UserError
from lego_min.sim.embodiment import embodiment as embodiment_named
from lego_min.sim.recording import DatasetError, open_h5, read_json

RECORD_KEYS = ("episode_id", "toy_id", "n_primitives", "demo_index", "length")


class DemoDataset:
    """Episodes of a demo dataset folder, rendered at `image_size`."""

    def __init__(self, dataset_dir, image_size: int = 128, records: list[dict] | None = None):
        self.dataset_dir = Path(dataset_dir).expanduser()
        self.image_size = int(image_size)
        if records is None:
            records = read_json(self.dataset_dir / "index.json")
            bad = [r for r in records if not all(k in r for k in RECORD_KEYS)]
            if bad:
                raise DatasetError(f"{self.dataset_dir / 'index.json'}: records lack keys {RECORD_KEYS}: {bad[:2]}")
        self.records = list(records)
        self._by_id = {int(r["episode_id"]): r for r in self.records}
        self._handle = None
        self._handle_pid = None

    def __len__(self) -> int:
        return len(self.records)

    def __repr__(self) -> str:
        toys = len({r["toy_id"] for r in self.records})
        return f"DemoDataset({str(self.dataset_dir)!r}, image_size={self.image_size}, episodes={len(self)}, toys={toys})"

    @property
    def episode_ids(self) -> list[int]:
        return [int(r["episode_id"]) for r in self.records]

    @property
    def toy_ids(self) -> list[str]:
        return sorted({r["toy_id"] for r in self.records})

    @property
    def embodiment(self) -> str:
        """The body the demos were collected with (trajectories.json's env kwargs; the Panda when they name none)."""
        trajectories = self.dataset_dir / "trajectories.json"
        if not trajectories.exists():
            return "panda"
        return read_json(trajectories).get("env_info", {}).get("env_kwargs", {}).get("embodiment", "panda")

    @functools.cached_property
    def _action_dim(self) -> int:
        return embodiment_named(self.embodiment).action_dim

    @property
    def observations_path(self) -> Path:
        return self.dataset_dir / f"observations_{self.image_size}.h5"

    def subset(self, toy_ids=None, demos_per_toy: int | None = None, total: int | None = None, seed: int = 0) -> "DemoDataset":
        """A cheaper dataset view (no I/O): only these toys, the first k demos of each, then `total` drawn at random."""
        records = self.records
        if toy_ids is not None:
            wanted = set(toy_ids)
            unknown = wanted - {r["toy_id"] for r in records}
            if unknown:
                raise UserError(f"subset(toy_ids=...): {sorted(unknown)[:5]} not in this dataset (it has {len(self.toy_ids)} toys)")
            records = [r for r in records if r["toy_id"] in wanted]
        if demos_per_toy is not None:
            if demos_per_toy < 1:
                raise UserError(f"demos_per_toy must be >= 1, got {demos_per_toy}")
            # the first k by demo_index: subsets for k=1,2,4 are nested, as a scaling study wants
            rank: dict[str, list[int]] = {}
            for r in records:
                rank.setdefault(r["toy_id"], []).append(r["demo_index"])
            cut = {toy: sorted(indices)[: demos_per_toy] for toy, indices in rank.items()}
            records = [r for r in records if r["demo_index"] in cut[r["toy_id"]]]
        if total is not None:
            if not 1 <= total <= len(records):
                raise UserError(f"subset(total={total}): only {len(records)} episodes are available after the other filters")
            rng = np.random.default_rng(seed)
            keep = np.sort(rng.choice(len(records), size=total, replace=False))
            records = [records[i] for i in keep]
        return DemoDataset(self.dataset_dir, self.image_size, records)

    def _file(self):
        # one handle per process: h5py handles must not cross a fork (DataLoader workers)
        if self._handle is None or self._handle_pid != os.getpid():
            self._handle = open_h5(self.observations_path)
            self._handle_pid = os.getpid()
        return self._handle

    def load_episode(self, episode_id: int) -> dict:
        """dict(rgb={cam: (T,H,W,3) uint8}, mask={cam: (T,H,W) bool}, state=(T,S), action=(T,A)): S = A = 8 for the
        Panda, 12 for the hand (`embodiment`)."""
        episode_id = int(episode_id)
        if episode_id not in self._by_id:
            raise MissingNameError(f"episode {episode_id} is not in this dataset view ({len(self)} episodes)")
        if not self.observations_path.is_file():
            raise DatasetError(
                f"missing {self.observations_path}: render it with `lego-min render --dataset {self.dataset_dir} --image-size {self.image_size}`"
            )
        handle = self._file()
        key = f"traj_{episode_id}"
        if key not in handle:
            raise DatasetError(f"{self.observations_path} has no {key}; re-run `lego-min render --dataset {self.dataset_dir} --image-size {self.image_size}`")
        try:
            group = handle[key]
            out = dict(
                rgb={c: group["rgb"][c][()] for c in group["rgb"]},
                mask={c: group["mask"][c][()].astype(bool) for c in group["mask"]},
                state=group["state"][()].astype(np.float32),
                action=group["action"][()].astype(np.float32),
            )
        except OSError as error:
            raise DatasetError(f"{self.observations_path}: {key} is truncated or corrupt ({error}); re-run `lego-min render`") from error
        length = self._by_id[episode_id]["length"]
        if out["action"].shape != (length, self._action_dim) or any(v.shape[0] != length for v in out["rgb"].values()):
            raise DatasetError(self._length_mismatch(key, episode_id, out["action"].shape[0], length))
        return out

    def _length_mismatch(self, key: str, episode_id: int, rendered: int, indexed: int) -> str:
        """Which file is wrong, judged by the recorded trajectories (the collection's own record), and its fix."""
        said = f"{self.observations_path}: {key} has {rendered} steps, {self.dataset_dir / 'index.json'} says {indexed}"
        recorded = None
        try:
            episodes = read_json(self.dataset_dir / "trajectories.json")["episodes"]
            recorded = next((int(e["length"]) for e in episodes if int(e["episode_id"]) == int(episode_id)), None)
        except (OSError, ValueError, KeyError):
            pass
        if recorded == rendered:  # the observations follow the recording: the index is what is wrong
            return (f"{said}, the recording {recorded}: `lego-min collect --out {self.dataset_dir}` with the "
                    "collection's options rewrites the index from the recording (and collects nothing it has)")
        return (f"{said}: the observations are older than the recording; render them again (`lego-min render "
                f"{self.dataset_dir} --image-size {self.image_size} --replace`)")

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_handle"] = None
        return state
