"""What the policy's action numbers mean: a codec between the robot's commands and the policy's targets.

Whatever the policy predicts, the robot receives a chunk of K absolute joint targets plus the gripper command
(8 numbers a step for the Panda; 12 for the Inspire hand, lego_min.sim.embodiment): what LegoPick-v1's
`pd_joint_pos` controller, the safety layer and the wire format receive never depends on the codec. A codec
knows its body (`codec.body`), which the training data names and the checkpoint records.
A codec says what the policy learns instead and how the runner turns it back:

    training   episode(...)  what one episode's states and actions become before its windows are cut
               targets(...)  a window's target chunk from the actions and the state at the window's step
    running    policy_state(...)  the state the model reads;  decode(...)  the chunk the robot receives

Two codecs are the course's: `absolute` (the paper's: the targets are the joint targets themselves) and
`delta` (the paper's ablation: joint targets minus the joint positions when the chunk starts). Experiments
register more with `register_codec` (lego_min.experiments: hand poses, object-anchored hand poses); a
checkpoint records its codec's name and module, so loading it imports the module that defines it.
"""

from __future__ import annotations

import importlib

import numpy as np

from lego_min.errors import UserError
from lego_min.policy.normalize import from_delta, to_delta
from lego_min.sim.embodiment import PANDA, Embodiment, embodiment

ROBOT_STATE_DIM = PANDA.state_dim  # what a Panda reports: 7 joint positions + the gripper opening


def checkpoint_embodiment(config: dict) -> Embodiment:
    """The body a checkpoint's config.json was trained on (checkpoints from before chapter 7b name none: the Panda)."""
    return embodiment(config.get("embodiment", PANDA.name))


class ActionCodec:
    """The paper's absolute joint targets: every method is the identity. Subclass it for another codec."""

    name = "absolute"
    window_dependent = False  # True when targets() depends on the window's own state (its statistics then too)
    body: Embodiment = PANDA  # whose actions these are; make_codec and codec_from_checkpoint set it
    # True when decoding needs the simulator's fixed camera placement (an anchor triangulated from the masks):
    # the policy server says so, and a real robot refuses such a policy until its own calibration is passed
    needs_simulator_cameras = False

    # ---- training --------------------------------------------------------------------------------------
    def fit(self, source, train_ids: list, held_out_source=None, held_out_ids: list = ()) -> None:
        """Learn what the codec needs from the training episodes before any window is cut (none here)."""

    def episode(self, source, episode_id, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T, 8) states and actions of one episode -> what its windows hold."""
        return state, action

    def targets(self, chunk: np.ndarray, current_state: np.ndarray) -> np.ndarray:
        """(B, K, A) actions of a window's chunk and (B, S) the state at its step -> the regression targets."""
        return chunk

    def to_dict(self) -> dict:
        """Stored in the checkpoint's config.json ("action_codec"); from_config() reads it back."""
        return {"name": self.name, "module": type(self).__module__}

    @classmethod
    def from_config(cls, config: dict) -> "ActionCodec":
        return cls()

    # ---- running ---------------------------------------------------------------------------------------
    def robot_state_dim(self, model_state_dim: int) -> int:
        """Numbers in the state a robot gives the runner (the model may read more, added by policy_state)."""
        return model_state_dim

    def start_episode(self) -> None:
        """Forget anything the codec learned about the previous episode."""

    def see_masks(self, mask: dict) -> None:
        """This step's target masks {camera: (H, W) bool}, before policy_state (a codec anchored on them reads them)."""

    def policy_state(self, state: np.ndarray, vision) -> np.ndarray:
        """The robot's (8,) state -> the state the model reads (vision: this step's encoded features)."""
        return state

    def decode(self, chunk: np.ndarray, state: np.ndarray) -> np.ndarray:
        """(K, A) denormalised predictions and the robot's (8,) state -> (K, 8) absolute joint targets + gripper."""
        return chunk


class DeltaCodec(ActionCodec):
    """The paper's ablation: joint targets relative to the joint positions when the chunk starts (gripper
    absolute). Every action of a chunk is relative to the chunk's first state, the only one a robot knows."""

    name = "delta"
    window_dependent = True

    def targets(self, chunk, current_state):
        return to_delta(chunk, current_state, self.body.arm_dims)

    def decode(self, chunk, state):
        return from_delta(chunk, state, self.body.arm_dims)


_CODECS: dict[str, type[ActionCodec]] = {"absolute": ActionCodec, "delta": DeltaCodec}
# the library's codecs that live beside what they need (they import this module, so they register on first use)
_LIBRARY_CODECS = {"tcp-anchored-mask": "lego_min.policy.anchored_actions"}


def _import_library_codec(name: str) -> None:
    if name not in _CODECS and name in _LIBRARY_CODECS:
        importlib.import_module(_LIBRARY_CODECS[name])


def register_codec(codec: type[ActionCodec]) -> type[ActionCodec]:
    """Make a codec class known by its name (usable as a decorator)."""
    _CODECS[codec.name] = codec
    return codec


def codec_names() -> tuple[str, ...]:
    return tuple(dict.fromkeys([*_CODECS, *_LIBRARY_CODECS]))


def make_codec(name: str, body: Embodiment = PANDA) -> ActionCodec:
    """A new codec by name, for training the actions of `body`."""
    _import_library_codec(name)
    if name not in _CODECS:
        raise UserError(f"action_mode={name!r}: choose one of {codec_names()} (experiments register more: "
                        "import lego_min.experiments first for its hand-pose modes)")
    if body is not PANDA and name not in ("absolute", "delta"):
        raise UserError(f"action_mode={name!r} is written for the Panda; {body.name} demos train with "
                        "--action-mode absolute or delta")
    codec = _CODECS[name]()
    codec.body = body
    return codec


def codec_from_checkpoint(config: dict, action_mode: str) -> ActionCodec:
    """The codec a checkpoint was trained with (config.json's "action_codec", or the normalizer's action_mode for
    checkpoints written before codecs were recorded), importing the module that defines it."""
    recorded = config.get("action_codec") or {"name": action_mode}
    name, module = recorded["name"], recorded.get("module")
    _import_library_codec(name)
    if name not in _CODECS and module:
        importlib.import_module(module)  # registers it
    if name not in _CODECS:
        raise UserError(f"the checkpoint's actions are {name!r}, a codec this code does not know; known: {codec_names()} "
                        "(the hand-pose modes live in lego_min.experiments)")
    codec = _CODECS[name].from_config(config)
    codec.body = checkpoint_embodiment(config)
    return codec
