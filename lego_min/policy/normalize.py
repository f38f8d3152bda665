"""Normalisation of states and actions with statistics of the training set (saved with every checkpoint).

Choice: the 7 arm joints use mean/std (they are unbounded-ish and roughly unimodal over a grasp);
the gripper (last dimension) uses min/max mapped to [-1, 1], because it is a bounded, nearly binary signal
(open / closed) whose std says little about its range. Every dimension becomes (x - offset) / scale,
and a scale floor keeps a dimension that never moves in the data (std = 0) from blowing up. Another body
(lego_min.sim.embodiment) names its own closing numbers: a dexterous hand's six drives get min/max, its base
joints mean/std.

In tcp mode the first seven action numbers are a hand pose (position, quaternion; lego_min.policy.hand_poses)
and get mean/std like the joints. In delta mode the action statistics are those of the delta targets (joint target minus current joint
position, gripper absolute), so they are fitted on what the policy actually predicts.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego_min.errors import UserError

GRIPPER_DIM = 7  # index of the gripper in the Panda's 8-D state and action (the default body's closing number)
PANDA_ARM_DIMS = tuple(range(GRIPPER_DIM))  # the Panda's joints, which a delta action is relative to
MIN_SCALE = 1e-3  # radians / metres: below this a dimension is treated as constant
STAT_NAMES = ("state_offset", "state_scale", "action_offset", "action_scale")


def fit_offset_scale(x: np.ndarray, minmax_dims: tuple[int, ...] = (GRIPPER_DIM,)) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension offset and scale of samples x (N, A): mean/std, except min/max -> [-1, 1] on minmax_dims."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise ValueError(f"need a non-empty (N, dims) array to fit statistics, got shape {x.shape}.")
    offset, scale = x.mean(axis=0), x.std(axis=0)
    for d in minmax_dims:
        lo, hi = x[:, d].min(), x[:, d].max()
        offset[d], scale[d] = (hi + lo) / 2, (hi - lo) / 2
    return offset.astype(np.float32), np.maximum(scale, MIN_SCALE).astype(np.float32)


@dataclass
class Normalizer:
    """(x - offset) / scale for states and actions; `action_mode` says what the action statistics describe."""

    state_offset: np.ndarray
    state_scale: np.ndarray
    action_offset: np.ndarray
    action_scale: np.ndarray
    action_mode: str = "absolute"  # or "delta" or "tcp"

    @classmethod
    def fit(cls, states: np.ndarray, actions: np.ndarray, action_mode: str = "absolute",
            minmax_dims: tuple[int, ...] = (GRIPPER_DIM,)) -> "Normalizer":
        """Fit on all training states (N, S) and the training targets (N, A) in the given action mode;
        `minmax_dims` are the body's closing numbers (the Panda's gripper by default)."""
        state_offset, state_scale = fit_offset_scale(states, minmax_dims)
        action_offset, action_scale = fit_offset_scale(actions, minmax_dims)
        return cls(state_offset, state_scale, action_offset, action_scale, action_mode)

    def normalize_state(self, state):
        return (state - self.state_offset) / self.state_scale

    def normalize_action(self, action):
        return (action - self.action_offset) / self.action_scale

    def denormalize_action(self, action):
        return action * self.action_scale + self.action_offset

    def as_torch(self):
        """The four statistics as float32 tensors (for normalising batches on the fly)."""
        import torch

        return {k: torch.as_tensor(getattr(self, k)) for k in STAT_NAMES}

    def to_dict(self) -> dict:
        d = {k: np.asarray(getattr(self, k)).tolist() for k in STAT_NAMES}
        return {
            "method": "mean/std on arm joints, min/max -> [-1, 1] on the gripper; x_norm = (x - offset) / scale",
            "action_mode": self.action_mode,
            **d,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Normalizer":
        missing = set(STAT_NAMES) - set(d)
        if missing:
            raise UserError(f"normalization statistics lack {sorted(missing)}.")
        arrays = {k: np.asarray(d[k], dtype=np.float32) for k in STAT_NAMES}
        return cls(**arrays, action_mode=d.get("action_mode", "absolute"))

    def save(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path: Path) -> "Normalizer":
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path} not found: a policy checkpoint needs its normalization.json.")
        return cls.from_dict(json.loads(path.read_text()))


def to_delta(actions: np.ndarray, current_state: np.ndarray, arm_dims: tuple[int, ...] = PANDA_ARM_DIMS) -> np.ndarray:
    """Delta targets (paper, App. delta vs absolute): joint target minus current joint position; gripper absolute.

    actions (..., K, A) and current_state (..., S): every action of a chunk is relative to the state at the
    chunk's first step, the only state a robot knows when it receives the chunk. `arm_dims` are the numbers
    made relative (the body's joints; the closing numbers stay absolute).
    """
    dims = list(arm_dims)
    delta = np.array(actions, dtype=np.float32, copy=True)
    delta[..., dims] -= np.asarray(current_state)[..., None, dims]
    return delta


def from_delta(delta: np.ndarray, current_state: np.ndarray, arm_dims: tuple[int, ...] = PANDA_ARM_DIMS) -> np.ndarray:
    """Inverse of to_delta: absolute joint targets from a delta chunk (..., K, A) and the state (..., S)."""
    dims = list(arm_dims)
    absolute = np.array(delta, dtype=np.float32, copy=True)
    absolute[..., dims] += np.asarray(current_state)[..., None, dims]
    return absolute
