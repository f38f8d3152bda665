"""Training windows (history of C steps, chunk of K actions) from per-episode feature sequences.

A feature source is anything with `episode_ids` and `load_episode(id) -> dict(features=(T, n, D) or
tokens=(T, n, 1+N, D), state=(T, 8), action=(T, 8))` -- the contract of lego_min.vision.FeatureCache.
Observation t is what the policy saw before applying action t, so the sample at step t pairs the
observations t-C+1 .. t with the actions t .. t+K-1:
  - steps before the episode's start repeat the first frame (the robot stood still before it began);
  - chunk steps past the end repeat the final action and are masked out of the loss;
  - an episode may carry `labelled_from` (an int): its windows start there, so the steps before it serve only as
    history (a DAgger episode: the policy's own steps, then the expert's; lego_min.experiments.dagger).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from lego_min.errors import UserError
from lego_min.policy.actions import ActionCodec, make_codec
from lego_min.policy.normalize import Normalizer


class FeatureSource(Protocol):
    episode_ids: list

    def load_episode(self, episode_id) -> dict: ...


def window_indices(length: int, t: int, history: int, chunk: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame indices of the history (C,), action indices of the chunk (K,) and the chunk's valid mask (K,)."""
    if not 0 <= t < length:
        raise IndexError(f"step t={t} outside an episode of length {length}.")
    history_idx = np.clip(np.arange(t - history + 1, t + 1), 0, None)
    chunk_steps = np.arange(t, t + chunk)
    return history_idx, np.clip(chunk_steps, None, length - 1), chunk_steps < length


@dataclass
class InMemoryFeatures:
    """A feature source held in memory: {episode_id: dict(features|tokens, state, action)} plus metadata."""

    episodes: dict
    meta: dict = field(default_factory=dict)

    @property
    def episode_ids(self) -> list:
        return list(self.episodes)

    def load_episode(self, episode_id) -> dict:
        return self.episodes[episode_id]


def synthetic_features(
    n_episodes: int = 8,
    length: int = 40,
    n_cams: int = 2,
    feature_dim: int = 32,
    n_tokens: int | None = None,
    seed: int = 0,
) -> InMemoryFeatures:
    """Learnable stand-in for a feature cache: each episode drives the joints from home towards a goal that the
    vision features encode (a fixed random projection of the goal per camera, plus noise), then closes the
    gripper (command +1 open / -1 closed, as in LegoPick-v1). A policy can only predict the chunk by reading the goal from the features.
    With n_tokens, returns tokens (T, n, 1+n_tokens, D) whose mean over tokens carries the same signal.
    """
    from lego_min.sim.panda import panda_tcp_position

    rng = np.random.default_rng(seed)
    home = np.array([0.0, 0.2, 0.0, -2.0, 0.0, 2.2, 0.8], dtype=np.float32)
    projection = rng.normal(size=(n_cams, 8, feature_dim)).astype(np.float32)
    episodes = {}
    for e in range(n_episodes):
        goal = home + rng.uniform(-0.5, 0.5, size=7).astype(np.float32)
        T = int(length + rng.integers(-length // 4, length // 4 + 1))
        progress = np.clip(np.arange(T + 1) / (0.7 * T), 0, 1)[:, None]
        joints = home + (goal - home) * (3 * progress**2 - 2 * progress**3)  # smooth-step
        closing = np.arange(T + 1) >= 0.75 * T
        # as in LegoPick-v1: the gripper command is +1 open / -1 closed, the state the finger opening (m),
        # which closes onto the object (~0.03 m) a few steps after the command
        command = np.where(closing, -1.0, 1.0)[:, None]
        opening = (0.08 - 0.05 * np.clip(np.cumsum(closing) / 4, 0, 1))[:, None]
        trajectory = np.concatenate([joints, opening], axis=1).astype(np.float32)
        state = trajectory[:-1]
        action = np.concatenate([trajectory[1:, :7], command[1:]], axis=1).astype(np.float32)
        goal_code = np.concatenate([goal - home, [0.0]]).astype(np.float32)
        features = np.einsum("a,nad->nd", goal_code, projection)[None].repeat(T, axis=0)
        features += 0.05 * rng.normal(size=features.shape).astype(np.float32)
        # where the goal puts the hand: the tcp-anchored action mode's "object position" (lego_min.experiments.anchor)
        episode = {"state": state, "action": action, "object_position": panda_tcp_position(goal)}
        if n_tokens is None:
            episode["features"] = features.astype(np.float32)
        else:
            noise = rng.normal(size=(T, n_cams, 1 + n_tokens, feature_dim)).astype(np.float32)
            episode["tokens"] = features[:, :, None] + noise - noise.mean(axis=2, keepdims=True)
        episodes[f"synthetic_{e:03d}"] = episode
    meta = {"encoder": "synthetic", "pooling": "attn" if n_tokens else "synthetic", "cameras": ["left", "right"][:n_cams]}
    return InMemoryFeatures(episodes, meta)


def open_feature_cache(path: Path):
    """The lego_min.vision FeatureCache stored in folder `path`, with a clear error when it is not one."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(
            f"feature cache {path} does not exist; build one with `lego-min features --data DATASET_DIR --encoder CHECKPOINT` (chapter 3)."
        )
    from lego_min.vision import FeatureCache

    return FeatureCache(path)


def source_embodiment(source: FeatureSource):
    """The body whose states and actions a feature source holds: its metadata's "embodiment" (a feature cache
    copies it from the demos), the Panda when it names none."""
    from lego_min.sim.embodiment import PANDA, embodiment

    return embodiment((getattr(source, "meta", None) or {}).get("embodiment", PANDA.name))


class WindowDataset:
    """Every (history, chunk) window of every episode, gathered into batches with numpy indexing.

    All episodes are concatenated into flat arrays once; a window is then just rows of index arrays,
    which makes a batch a handful of fancy-indexing calls instead of thousands of small copies.
    """

    def __init__(self, source: FeatureSource, history: int, chunk: int, codec: ActionCodec | str = "absolute",
                 episode_ids=None):
        """codec: what the targets are (lego_min.policy.actions; a name or a fitted codec). The body whose
        states and actions these are is the source's (`source_embodiment`) when codec is a name, the codec's when
        it is a codec."""
        self.codec = make_codec(codec, source_embodiment(source)) if isinstance(codec, str) else codec
        body = self.codec.body
        self.history, self.chunk = history, chunk
        self.episode_ids = list(source.episode_ids if episode_ids is None else episode_ids)
        if not self.episode_ids:
            raise UserError("the feature source has no episodes to train on.")
        vision, states, actions, hist_rows, chunk_rows, valid, starts = [], [], [], [], [], [], []
        is_target = []  # per row: can this step's action be a training target (never before labelled_from)
        offset = 0
        for eid in self.episode_ids:
            ep = source.load_episode(eid)
            key = "tokens" if "tokens" in ep else "features"
            if key not in ep:
                raise UserError(f"episode {eid!r} of the feature source has neither 'features' nor 'tokens' (keys: "
                                f"{sorted(ep)}): build the cache again with `lego-min features`")
            T = len(ep["state"])
            if len(ep[key]) != T or len(ep["action"]) != T:
                raise UserError(f"episode {eid!r}: {key}, state and action lengths differ.")
            if np.shape(ep["state"])[1:] != (body.state_dim,) or np.shape(ep["action"])[1:] != (body.action_dim,):
                raise UserError(f"episode {eid!r} has {np.shape(ep['state'])[1:]} states and {np.shape(ep['action'])[1:]} "
                                f"actions, but a {body.name} has {body.state_dim} and {body.action_dim}: its features "
                                "must name the body they were collected with (meta.json 'embodiment', from the demos)")
            vision.append(np.asarray(ep[key]))  # tokens stay float16 in memory; batches are float32
            state, action = np.asarray(ep["state"], dtype=np.float32), np.asarray(ep["action"], dtype=np.float32)
            state, action = self.codec.episode(source, eid, state, action)
            states.append(state)
            actions.append(action)
            first = int(ep.get("labelled_from", 0))
            if not 0 <= first < T:
                raise UserError(f"episode {eid!r}: labelled_from={first} lies outside its {T} steps.")
            is_target.append(np.arange(T) >= first)
            for t in range(first, T):
                h, c, v = window_indices(T, t, history, chunk)
                hist_rows.append(h + offset)
                chunk_rows.append(c + offset)
                valid.append(v)
                starts.append(t + offset)
            offset += T
        self.input_kind = "tokens" if vision[0].ndim == 4 else "features"
        self.vision = np.concatenate(vision)
        self.states = np.concatenate(states)
        self.actions = np.concatenate(actions)
        self.target_rows = np.concatenate(is_target)  # (rows,) bool
        self.history_rows = np.stack(hist_rows)  # (N, C) rows into the flat arrays
        self.chunk_rows = np.stack(chunk_rows)  # (N, K)
        self.valid = np.stack(valid)  # (N, K) bool
        self.current_rows = np.asarray(starts)  # (N,) row of the current step t
        self.normalizer: Normalizer | None = None

    def __len__(self) -> int:
        return len(self.current_rows)

    @property
    def n_cams(self) -> int:
        return self.vision.shape[1]

    @property
    def feature_dim(self) -> int:
        return self.vision.shape[-1]

    @property
    def action_mode(self) -> str:
        return self.codec.name

    def targets(self, indices) -> np.ndarray:
        """Raw (unnormalised) target chunks (B, K, A) in this dataset's codec."""
        return self.codec.targets(self.actions[self.chunk_rows[indices]], self.states[self.current_rows[indices]])

    def fit_normalizer(self) -> Normalizer:
        """Statistics of all states (every one is an input) and of the actions that are targets; stored on the
        dataset and returned. A DAgger episode's steps before `labelled_from` are the policy's own: history, never
        targets, so they stay out of the action statistics."""
        if not self.codec.window_dependent:
            targets = self.actions[self.target_rows]  # every target action of the data, once
        else:  # the targets depend on the window (delta): gather them in slices to bound memory
            slices = np.array_split(np.arange(len(self)), max(1, len(self) // 4096))
            targets = np.concatenate([self.targets(i)[self.valid[i]] for i in slices])
        self.normalizer = Normalizer.fit(self.states, targets, self.action_mode, self.codec.body.closing_dims)
        return self.normalizer

    def batch(self, indices) -> dict[str, torch.Tensor]:
        """vision (B, C, n, D[, L]), state (B, C, 8), action (B, K, 8) normalised, mask (B, K)."""
        if self.normalizer is None:
            raise RuntimeError("call fit_normalizer() (or set .normalizer) before drawing batches.")
        indices = np.asarray(indices)
        norm = self.normalizer
        return {
            "vision": torch.from_numpy(self.vision[self.history_rows[indices]].astype(np.float32, copy=False)),
            "state": torch.from_numpy(norm.normalize_state(self.states[self.history_rows[indices]]).astype(np.float32)),
            "action": torch.from_numpy(norm.normalize_action(self.targets(indices)).astype(np.float32)),
            "mask": torch.from_numpy(self.valid[indices]),
        }

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.batch([index]).items()}
