"""Object-anchored hand-pose actions (beyond the paper): the hand's targets relative to where the object was seen.

Chapter 5's ladder found the course-scale policy losing its last centimetres *after* vision: the object's
true state fixes a demo's grasp to about 1.5 cm ("centre of mass plus the mean offset"), yet a network fed
that very state and asked for the grasp in absolute coordinates, joint angles or hand poses alike, misses it
by 3-4 cm on new toys. From 500 examples it learns where the training toys were, not that the hand goes to
the object. This action mode builds that in:

  - the *anchor* is the object's position in the robot's base frame, estimated once per episode from the
    first frame's pooled features by a linear (ridge) probe fitted on the training demos (chapter 5's probe,
    1.5 cm with DetPool); for the oracle the same probe reads the true state's encoding;
  - the policy's targets are hand poses (`tcp_actions`) whose position is taken relative to the anchor, and
    its state gets the hand's position relative to the anchor (forward kinematics of the joints) as three
    more numbers, so "go to the object" is the zero of the problem instead of a map to learn;
  - the runner adds the anchor back and solves the inverse kinematics: joint targets leave it, as always.

The training episodes' anchors are the probe's *cross-fitted* estimates (each fold predicted by a probe
that did not see it), so the policy learns to trust the anchor as much as it deserves on new objects.

Measured on chapter 5's ladder (validation toys): the oracle 31.2 % (joint angles: 22.9 %), DetPool 29.2 %
(33.3 %); no gain beyond the noise of 48 trials, so no profile uses it. The anchor that did pan out, the masks'
triangulated centroid, is the course's action frame: lego_min.policy.anchored_actions (issue 39); this module
keeps the probe's anchor and the oracle's true one (`tcp-anchored-true`, the decisive check of the frame).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego_min.errors import UserError
from lego_min.policy.actions import ActionCodec, register_codec
# the frame itself is the course's; importing it here also registers its codec for checkpoints that name this module
from lego_min.policy.anchored_actions import (  # noqa: F401
    MASK_ANCHORED_MODE,
    AnchorFrameCodec,
    MaskAnchoredCodec,
    anchored_states,
    dataset_of,
    first_frame_mask_anchors,
    shift_positions,
)

ANCHORED_MODE = "tcp-anchored"
PROBE_RIDGE = 1.0  # ridge penalty on standardised features (chapter 5's probe)
PROBE_FOLDS = 5


def probe_input(vision) -> np.ndarray:
    """One frame's vision input as a flat vector: pooled features (n_cams, D), or tokens (n_cams, L, D) averaged."""
    vision = np.asarray(vision, dtype=np.float64)
    if vision.ndim == 3:
        vision = vision.mean(axis=1)
    return vision.reshape(-1)


@dataclass
class AnchorProbe:
    """Ridge regression from a frame's flat features to the object's position (m, robot base frame)."""

    mean: np.ndarray  # (F,) feature standardisation
    scale: np.ndarray  # (F,)
    weights: np.ndarray  # (F, 3)
    bias: np.ndarray  # (3,)

    @classmethod
    def fit(cls, features: np.ndarray, positions: np.ndarray, ridge: float = PROBE_RIDGE) -> "AnchorProbe":
        features, positions = np.asarray(features, np.float64), np.asarray(positions, np.float64)
        if len(features) != len(positions) or len(features) < 2:
            raise UserError(f"the anchor probe needs matching features and positions for 2+ episodes, got "
                            f"{len(features)} and {len(positions)}.")
        mean, scale = features.mean(axis=0), np.maximum(features.std(axis=0), 1e-6)
        x = (features - mean) / scale
        bias = positions.mean(axis=0)
        weights = np.linalg.solve(x.T @ x + ridge * np.eye(x.shape[1]), x.T @ (positions - bias))
        return cls(mean, scale, weights, bias)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(F,) -> (3,) or (N, F) -> (N, 3)."""
        return ((np.asarray(features, np.float64) - self.mean) / self.scale) @ self.weights + self.bias

    def to_dict(self) -> dict:
        return {k: np.asarray(getattr(self, k)).tolist() for k in ("mean", "scale", "weights", "bias")}

    @classmethod
    def from_dict(cls, d: dict) -> "AnchorProbe":
        return cls(*(np.asarray(d[k], np.float64) for k in ("mean", "scale", "weights", "bias")))


def cross_fitted(features: np.ndarray, positions: np.ndarray, folds: int = PROBE_FOLDS) -> np.ndarray:
    """Each episode's probe estimate from a probe fitted on the other folds (contiguous blocks: a toy's demos,
    collected one after the other, stay in one fold)."""
    features, positions = np.asarray(features), np.asarray(positions)
    if len(features) < 3:
        raise UserError(f"tcp-anchored actions need at least 3 training demos to cross-fit the anchor probe, got {len(features)}.")
    estimates = np.zeros_like(positions, dtype=np.float64)
    blocks = np.array_split(np.arange(len(features)), min(folds, len(features)))
    for held in blocks:
        rest = np.setdiff1d(np.arange(len(features)), held)
        estimates[held] = AnchorProbe.fit(features[rest], positions[rest]).predict(features[held])
    return estimates


def object_positions(source, episode_ids) -> dict:
    """{episode_id: the target object's centre of mass at the first frame, robot base frame (3,)}.

    Read from an episode's own "object_position" when the source gives one (in-memory data), else from the
    demo dataset's recorded env states (the dataset a feature cache was built from, as the oracle reads it).
    """
    episode_ids = list(episode_ids)
    first = source.load_episode(episode_ids[0])
    if "object_position" in first:
        return {e: np.asarray(source.load_episode(e)["object_position"], np.float64) for e in episode_ids}
    from lego_min.policy.oracle import object_vertices_and_com, raw_pose_matrix
    from lego_min.sim.env import ROBOT_BASE_XYZ
    from lego_min.sim.recording import read_json, read_trajectory

    dataset = dataset_of(source)
    if dataset is None or not (Path(dataset) / "trajectories.json").exists():
        raise UserError("tcp-anchored actions need the objects' positions: train from a feature cache built from a "
                        "demo dataset (its trajectories.json), or give each episode an 'object_position'.")
    objects = {str(r["episode_id"]): r["env_kwargs"]["obj"] for r in read_json(Path(dataset) / "trajectories.json")["episodes"]}
    positions = {}
    for e in episode_ids:
        pose = raw_pose_matrix(np.asarray(read_trajectory(Path(dataset), int(str(e)))["env_states"]["actors"]["target"])[0, :7])
        _, com_local = object_vertices_and_com(json.dumps(objects[str(e)], sort_keys=True))
        positions[e] = pose[:3, :3] @ com_local + pose[:3, 3] - np.asarray(ROBOT_BASE_XYZ)
    return positions


def first_frame_features(source, episode_ids) -> np.ndarray:
    """(N, F) the probe's input at each episode's first frame."""
    rows = []
    for e in episode_ids:
        episode = source.load_episode(e)
        rows.append(probe_input(episode["tokens" if "tokens" in episode else "features"][0]))
    return np.stack(rows)


@register_codec
class AnchoredCodec(AnchorFrameCodec):
    """Hand poses relative to the probe's anchor (lego_min.policy.anchored_actions.AnchorFrameCodec).

    Training: fit() learns the probe on the training episodes' first frames and keeps every episode's anchor
    (cross-fitted for the training episodes, the probe's estimate for the held-out ones). Running: the first
    observed frame of an episode gives its anchor."""

    name = ANCHORED_MODE

    def __init__(self, probe: AnchorProbe | None = None):
        super().__init__()
        self.probe = probe

    def fit(self, source, train_ids, held_out_source=None, held_out_ids=()):
        features = first_frame_features(source, train_ids)
        positions = object_positions(source, train_ids)
        targets = np.stack([positions[e] for e in train_ids])
        self.probe = AnchorProbe.fit(features, targets)
        estimates = cross_fitted(features, targets)
        self.set_anchors(source, dict(zip(train_ids, estimates)))
        error = np.linalg.norm((estimates - targets)[:, :2], axis=1)
        print(f"anchor probe: the object's x, y within {100 * np.median(error):.2f} cm (median, cross-fitted over the training demos)")
        if held_out_ids:
            held_out_ids = list(held_out_ids)
            predicted = self.probe.predict(first_frame_features(held_out_source, held_out_ids))
            self.set_anchors(held_out_source, dict(zip(held_out_ids, predicted)))
            truth = object_positions(held_out_source, held_out_ids)
            error = np.linalg.norm(np.stack([a - truth[e] for e, a in zip(held_out_ids, predicted)])[:, :2], axis=1)
            print(f"anchor probe: {100 * np.median(error):.2f} cm on the validation demos")

    def to_dict(self):
        return {**super().to_dict(), "probe": self.probe.to_dict()}

    @classmethod
    def from_config(cls, config):
        recorded = (config.get("action_codec") or {}).get("probe") or config.get("anchor_probe")  # older checkpoints
        if recorded is None:
            raise UserError("the checkpoint predicts tcp-anchored actions but its config.json has no anchor probe.")
        return cls(AnchorProbe.from_dict(recorded))

    def policy_state(self, state, vision):
        if self.anchor is None:
            import torch

            self.anchor = self.probe.predict(probe_input(torch.as_tensor(vision).cpu().numpy()))
        return anchored_states(state, self.anchor)[0]


TRUE_ANCHORED_MODE = "tcp-anchored-true"


def oracle_com(vision, octaves: int) -> np.ndarray:
    """The centre of mass (world, m) the oracle's encoding holds: its first octave's (sin, cos) of pi * v / SCALE_M."""
    from lego_min.policy.oracle import SCALE_M

    code = np.asarray(vision, np.float64).reshape(-1)[: 3 * 2 * octaves].reshape(3, 2 * octaves)
    return np.arctan2(code[:, 0], code[:, octaves]) / np.pi * SCALE_M


@register_codec
class TrueAnchoredCodec(AnchoredCodec):
    """The oracle's anchored hand poses with the object's *true* position as the anchor (issue 39 §4), for training
    and running alike: no probe between the state and the frame. The decisive check of the action frame: if the
    oracle keeps its demonstrator's lifts in this frame where it does not in joint space, the frame is the lever
    and a camera policy needs an anchor as good. Oracle features only (it decodes the anchor from them)."""

    name = TRUE_ANCHORED_MODE

    def __init__(self, octaves: int | None = None):
        super().__init__(None)
        self.octaves = octaves

    def fit(self, source, train_ids, held_out_source=None, held_out_ids=()):
        self.octaves = int(getattr(source, "octaves", None) or source.meta.get("oracle_octaves"))
        self.set_anchors(source, object_positions(source, train_ids))
        if held_out_ids:
            self.set_anchors(held_out_source, object_positions(held_out_source, list(held_out_ids)))

    def to_dict(self):
        return {**ActionCodec.to_dict(self), "octaves": self.octaves}

    @classmethod
    def from_config(cls, config):
        return cls(int((config.get("action_codec") or {}).get("octaves") or 6))

    def policy_state(self, state, vision):
        if self.anchor is None:
            import torch

            from lego_min.sim.env import ROBOT_BASE_XYZ

            self.anchor = oracle_com(torch.as_tensor(vision).cpu().numpy(), self.octaves) - np.asarray(ROBOT_BASE_XYZ)
        return anchored_states(state, self.anchor)[0]
