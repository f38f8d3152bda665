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
(33.3 %); no gain beyond the noise of 48 trials, so no profile uses it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego_min.errors import UserError
from lego_min.experiments.tcp_actions import joints_to_tcp, tcp_to_joints
from lego_min.policy.actions import ROBOT_STATE_DIM, ActionCodec, register_codec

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


def anchored_states(states, anchor) -> np.ndarray:
    """(T, 8) robot states -> (T, 11): the states plus the hand's position (FK of the joints) minus the anchor."""
    from lego_min.sim.panda import panda_tcp_poses

    states = np.asarray(states, np.float32).reshape(-1, ROBOT_STATE_DIM)
    hand = panda_tcp_poses(states[:, :7])[:, :3, 3] - np.asarray(anchor, np.float64)
    return np.concatenate([states, hand], axis=1).astype(np.float32)


def shift_positions(tcp_actions, offset) -> np.ndarray:
    """TCP actions (..., 8) with `offset` (3,) added to their positions (subtract the anchor: pass -anchor)."""
    shifted = np.array(tcp_actions, dtype=np.float32, copy=True)
    shifted[..., :3] += np.asarray(offset, np.float32)
    return shifted


def dataset_of(source) -> Path | None:
    """The demo dataset a feature source was built from: its own `dataset_dir`, or two folders above a cache."""
    if getattr(source, "dataset_dir", None):
        return Path(source.dataset_dir)
    return Path(source.path).parent.parent if getattr(source, "path", None) else None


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
class AnchoredCodec(ActionCodec):
    """Hand poses relative to the anchor; the state gets the hand's position relative to it (11 numbers).

    Training: fit() learns the probe on the training episodes' first frames and keeps every episode's anchor
    (cross-fitted for the training episodes, the probe's estimate for the held-out ones). Running: the first
    observed frame of an episode gives its anchor."""

    name = ANCHORED_MODE

    def __init__(self, probe: AnchorProbe | None = None):
        self.probe = probe
        self._anchors: dict = {}  # (id(source), episode_id) -> (3,) anchor, for training
        self.anchor = None  # the running episode's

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

    def set_anchors(self, source, anchors: dict) -> None:
        """{episode_id: (3,) anchor} for the episodes of `source` (what fit() sets; tests set their own)."""
        self._anchors.update({(id(source), e): np.asarray(a, np.float64) for e, a in anchors.items()})

    def episode(self, source, episode_id, state, action):
        key = (id(source), episode_id)
        if key not in self._anchors:
            raise UserError("the tcp-anchored action mode needs each episode's anchor: fit() the codec on the "
                            "training (and held-out) episodes first.")
        anchor = self._anchors[key]
        return anchored_states(state, anchor), shift_positions(joints_to_tcp(action), -anchor)

    def to_dict(self):
        return {**super().to_dict(), "probe": self.probe.to_dict()}

    @classmethod
    def from_config(cls, config):
        recorded = (config.get("action_codec") or {}).get("probe") or config.get("anchor_probe")  # older checkpoints
        if recorded is None:
            raise UserError("the checkpoint predicts tcp-anchored actions but its config.json has no anchor probe.")
        return cls(AnchorProbe.from_dict(recorded))

    def robot_state_dim(self, model_state_dim):
        return ROBOT_STATE_DIM

    def start_episode(self):
        self.anchor = None

    def policy_state(self, state, vision):
        if self.anchor is None:
            import torch

            self.anchor = self.probe.predict(probe_input(torch.as_tensor(vision).cpu().numpy()))
        return anchored_states(state, self.anchor)[0]

    def decode(self, chunk, state):
        return tcp_to_joints(shift_positions(chunk, self.anchor), state[:7])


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


MASK_ANCHORED_MODE = "tcp-anchored-mask"


def first_frame_mask_anchors(source, episode_ids, image_size: int) -> dict:
    """{episode_id: the target's triangulated silhouette centroid at its first frame, robot base frame (3,)}, read
    from the masks the demo dataset recorded (observations_<size>.h5 beside the feature cache's dataset)."""
    import h5py

    from lego_min.sim.env import ROBOT_BASE_XYZ
    from lego_min.sim.stereo import mask_anchor

    path = Path(dataset_of(source) or ".") / f"observations_{image_size}.h5"
    if not path.exists():
        raise UserError(f"tcp-anchored-mask actions read the demos' first-frame masks from {path}, which does not "
                        f"exist: train from a feature cache of a rendered demo dataset (`lego-min render`)")
    anchors = {}
    with h5py.File(path, "r") as handle:
        for e in episode_ids:
            masks = handle[f"traj_{int(str(e))}"]["mask"]
            for t in range(len(masks["left"])):  # the first frame in which both cameras see the target
                anchor = mask_anchor({c: masks[c][t] for c in masks}, image_size)
                if anchor is not None:
                    break
            if anchor is None:
                raise UserError(f"episode {e} of {path}: no frame where both cameras see the target")
            anchors[e] = anchor - np.asarray(ROBOT_BASE_XYZ)
    return anchors


@register_codec
class MaskAnchoredCodec(AnchoredCodec):
    """Hand poses relative to where the cameras' masks put the target (issue 39 §4): the anchor is the triangulated
    centroid of its silhouettes in the two tabletop cameras at the episode's first frame (lego_min.sim.stereo), the
    same function of the masks in training (the recorded ones) and in the closed loop (the live ones). No probe:
    the camera policy gets an anchor as exact as the masks, which the oracle's true anchor showed to be the lever."""

    name = MASK_ANCHORED_MODE
    needs_simulator_cameras = True  # the triangulation assumes lego_min.sim.cameras' placement

    def __init__(self, image_size: int | None = None):
        super().__init__(None)
        self.image_size = image_size

    def fit(self, source, train_ids, held_out_source=None, held_out_ids=()):
        meta = getattr(source, "meta", None) or {}
        self.image_size = int((meta.get("spec") or meta).get("image_size") or 128)
        self.set_anchors(source, first_frame_mask_anchors(source, train_ids, self.image_size))
        if held_out_ids:
            self.set_anchors(held_out_source, first_frame_mask_anchors(held_out_source, list(held_out_ids), self.image_size))

    def to_dict(self):
        return {**ActionCodec.to_dict(self), "image_size": self.image_size}

    @classmethod
    def from_config(cls, config):
        return cls(int((config.get("action_codec") or {}).get("image_size") or 128))

    def see_masks(self, mask: dict) -> None:
        if self.anchor is None:
            from lego_min.sim.env import ROBOT_BASE_XYZ
            from lego_min.sim.stereo import mask_anchor

            anchor = mask_anchor(mask, self.image_size)
            if anchor is not None:  # not yet seen by both cameras: the next step tries again
                self.anchor = anchor - np.asarray(ROBOT_BASE_XYZ)

    def _anchor_now(self) -> np.ndarray:
        """The episode's anchor; until both cameras have seen the target, the point they aim at."""
        if self.anchor is not None:
            return self.anchor
        from lego_min.sim.env import ROBOT_BASE_XYZ
        from lego_min.sim.stereo import CAMERA_TARGET_HEIGHT

        return np.array([0.0, 0.0, CAMERA_TARGET_HEIGHT]) - np.asarray(ROBOT_BASE_XYZ)

    def policy_state(self, state, vision):
        return anchored_states(state, self._anchor_now())[0]

    def decode(self, chunk, state):
        return tcp_to_joints(shift_positions(chunk, self._anchor_now()), state[:7])
