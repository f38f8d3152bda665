"""The course's action frame (issue 39; beyond the paper): hand poses relative to where the cameras' masks put the
target.

The paper's policy predicts absolute joint targets. At course scale that policy kept under a third of its
demonstrator's lifts, and the checks of results/labels/README.md found the frame to be the lever: the oracle
predicting hand poses relative to the object's *true* position kept 45 of the demonstrator's 73 validation-toy
lifts where the joint-space oracle kept a third. A camera policy needs an anchor as good, and the masks give one:

  - the *anchor* is the triangulated centroid of the target's silhouettes in the two fixed tabletop cameras at the
    episode's first frame (lego_min.sim.stereo), the same function of the masks in training (the recorded ones)
    and in the closed loop (the live ones); no probe, no learning;
  - the policy's targets are hand poses (lego_min.policy.hand_poses) whose position is taken relative to the
    anchor, and its state gets the hand's position relative to it as three more numbers, so "go to the object"
    is the zero of the problem instead of a map to learn;
  - the runner adds the anchor back and solves the inverse kinematics: joint targets leave it, as always.

The anchor assumes the simulator's camera placement (lego_min.sim.cameras): a real robot's deploy path refuses
such a policy until its own cameras' calibration is passed (the codec says so: needs_simulator_cameras). The
ladder's other anchors (a ridge probe's estimate, the oracle's true position) subclass AnchorFrameCodec in
lego_min.experiments.anchor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lego_min.errors import UserError
from lego_min.policy.actions import ROBOT_STATE_DIM, ActionCodec, register_codec
from lego_min.policy.hand_poses import joints_to_tcp, tcp_to_joints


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


class AnchorFrameCodec(ActionCodec):
    """Hand poses relative to an anchor, the object's position as something saw it; the state gets the hand's
    position relative to it (11 numbers). Subclasses say where the anchor comes from: fit() sets every training
    (and held-out) episode's with set_anchors(); running, `anchor` is the episode's, found from what the runner
    shows the codec (see_masks, policy_state) and forgotten by start_episode()."""

    def __init__(self):
        self._anchors: dict = {}  # (id(source), episode_id) -> (3,) anchor, for training
        self.anchor = None  # the running episode's

    def set_anchors(self, source, anchors: dict) -> None:
        """{episode_id: (3,) anchor} for the episodes of `source` (what fit() sets; tests set their own)."""
        self._anchors.update({(id(source), e): np.asarray(a, np.float64) for e, a in anchors.items()})

    def episode(self, source, episode_id, state, action):
        key = (id(source), episode_id)
        if key not in self._anchors:
            raise UserError(f"the {self.name} action mode needs each episode's anchor: fit() the codec on the "
                            "training (and held-out) episodes first.")
        anchor = self._anchors[key]
        return anchored_states(state, anchor), shift_positions(joints_to_tcp(action), -anchor)

    def robot_state_dim(self, model_state_dim):
        return ROBOT_STATE_DIM

    def start_episode(self):
        self.anchor = None

    def _anchor_now(self) -> np.ndarray:
        """The running episode's anchor (subclasses may stand in for one not found yet)."""
        return self.anchor

    def policy_state(self, state, vision):
        return anchored_states(state, self._anchor_now())[0]

    def decode(self, chunk, state):
        return tcp_to_joints(shift_positions(chunk, self._anchor_now()), state[:7])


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
class MaskAnchoredCodec(AnchorFrameCodec):
    """Hand poses relative to where the cameras' masks put the target (issue 39 §4): the anchor is the triangulated
    centroid of its silhouettes in the two tabletop cameras at the episode's first frame (lego_min.sim.stereo), the
    same function of the masks in training (the recorded ones) and in the closed loop (the live ones). No probe:
    the camera policy gets an anchor as exact as the masks, which the oracle's true anchor showed to be the lever."""

    name = MASK_ANCHORED_MODE
    needs_simulator_cameras = True  # the triangulation assumes lego_min.sim.cameras' placement

    def __init__(self, image_size: int | None = None):
        super().__init__()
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
