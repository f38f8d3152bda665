"""PolicyRunner: run a trained policy step by step on raw observations, with no simulator in sight.

The runner owns the C-step history, so a real robot loop needs only cameras, masks and joint readings:

    runner = PolicyRunner("data/policy/checkpoints/last")
    runner.reset()                                   # at the start of every episode
    chunk = runner.act(rgb, mask, state)             # (K, 8) absolute joint targets + gripper

Until C observations have arrived, the history is padded by repeating the first one, exactly as the training
windows pad episode starts (lego_min.policy.data.window_indices).
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import torch

from lego_min.errors import MissingNameError, UserError
from lego_min.policy.actions import codec_from_checkpoint
from lego_min.policy.checkpoint import CheckpointMismatchError, load_policy, resolve_encoder_path

from lego_min.sim.cameras import POLICY_CAMERAS as DEFAULT_CAMERAS  # the one definition


def load_frozen_encoder(features_meta: dict):
    """The VisionEncoder named in a policy's config.json ("features": encoder_checkpoint, pooling, image_size)."""
    from lego_min.policy.oracle import OCTAVES, ORACLE_POOLING, OracleEncoder

    if features_meta.get("pooling") == ORACLE_POOLING:
        return OracleEncoder(int(features_meta.get("oracle_octaves", OCTAVES)))  # reads the simulator's object, not the images (chapter 5's oracle rung)
    path = features_meta.get("encoder_checkpoint")
    if not path:
        raise UserError(
            "the policy checkpoint records no encoder checkpoint (config.json features.encoder_checkpoint); "
            "pass the encoder it was trained with: PolicyRunner(checkpoint_dir, encoder=VisionEncoder(...))."
        )
    if not Path(path).exists():
        raise FileNotFoundError(f"encoder checkpoint {path} (recorded in the policy's config.json) does not exist.")
    from lego_min.vision import VisionEncoder
    from lego_min.vision.pretrained import load_encoder

    vit, _ = load_encoder(path, image_size=features_meta.get("image_size"))
    pooling = features_meta.get("pooling", "detpool")
    # attention pooling: the cache holds full-attention output tokens; the trained pool lives in the policy
    kwargs = {"patch_threshold": features_meta["patch_threshold"]} if "patch_threshold" in features_meta else {}
    return VisionEncoder(vit, pooling="mean" if pooling == "attn" else pooling, **kwargs).eval()


def check_encoder_digest(encoder, features_meta: dict) -> None:
    """Refuse an encoder whose weights differ from the ones the training features were computed with."""
    expected = features_meta.get("encoder_digest")
    vit = getattr(encoder, "vit", None)
    if expected is None or vit is None:
        return
    from lego_min.vision.pretrained import state_dict_digest

    if state_dict_digest(vit) != expected:
        raise CheckpointMismatchError(
            f"the encoder's weights differ from those the policy's features were computed with "
            f"(encoder_checkpoint in config.json: {features_meta.get('encoder_checkpoint')}); "
            "pass the encoder the policy was trained on."
        )


def check_encoder_pooling(encoder, features_meta: dict, input_kind: str) -> None:
    """A pooled-feature policy needs the encoder's pooling to be the one its features were made with."""
    given, trained = getattr(encoder, "pooling", None), features_meta.get("pooling")
    if given is None or trained is None:
        return
    if input_kind == "tokens":
        ok = given != "detpool"  # the attention pool reads full-attention output tokens
    else:
        ok = given == trained
    if not ok:
        raise CheckpointMismatchError(
            f"the encoder pools with {given!r} but the policy was trained on {trained!r} features; "
            f"pass VisionEncoder(vit, pooling={'mean' if trained == 'attn' else trained!r})."
        )


# what a feature cache's key depends on (lego_min.vision.features), but the encoder's weights, which
# check_encoder_digest compares themselves (a package re-saves them in float16): a policy is fed features made the same way
FEATURE_SPEC = ("pooling", "patch_threshold", "image_size", "cameras", "mask_source")


def check_features_block(features_meta: dict, checkpoint_dir: Path) -> None:
    """config.json's "features" block is the one the weights were trained on: the cache it names is called after
    its pooling (`<pooling>-<key>`), and where that cache is on this machine its own record agrees field by field.
    An edited block (a DetPool policy told it reads CLS features) would otherwise run on inputs it never saw."""
    cache = features_meta.get("cache")
    if not cache or features_meta.get("pooling") in (None, "oracle"):
        return
    trained_on = Path(cache).name.split("-")[0]
    fix = (f"restore the \"features\" block of {checkpoint_dir / 'config.json'} as training wrote it, or retrain on "
           "the features you want")
    if trained_on != features_meta["pooling"]:
        raise CheckpointMismatchError(f"{checkpoint_dir / 'config.json'} says pooling {features_meta['pooling']!r}, but "
                                      f"the policy was trained on the {trained_on!r} features of {cache}: {fix}")
    meta_path = Path(cache) / "meta.json"
    if not meta_path.is_file():
        return  # a package moved to another machine: its cache stayed behind
    import json

    spec = json.loads(meta_path.read_text()).get("spec", {})
    changed = [k for k in FEATURE_SPEC if k in spec and k in features_meta and spec[k] != features_meta[k]]
    if changed:
        was = ", ".join(f"{k} {features_meta[k]!r} (trained on {spec[k]!r})" for k in changed)
        raise CheckpointMismatchError(f"{checkpoint_dir / 'config.json'} differs from the features the policy was trained "
                                      f"on ({meta_path}): {was}: {fix}")


class PolicyRunner:
    """Frozen encoder + trained policy + the observation history; `act` returns absolute actions (K, A)."""

    def __init__(self, checkpoint_dir: str | Path, encoder=None, device: str = "cpu"):
        self.model, self.config, self.normalizer = load_policy(checkpoint_dir)
        self.device = torch.device(device)
        self.model.to(self.device)
        self.policy_config = self.model.config
        features_meta = resolve_encoder_path(self.config.get("features", {}), Path(checkpoint_dir))
        check_features_block(features_meta, Path(checkpoint_dir))
        self.cameras = tuple(features_meta.get("cameras") or DEFAULT_CAMERAS)
        if len(self.cameras) != self.policy_config.n_cams:
            raise CheckpointMismatchError(
                f"config.json names cameras {self.cameras} but the policy reads {self.policy_config.n_cams}."
            )
        self.encoder = encoder if encoder is not None else load_frozen_encoder(features_meta)
        dim = getattr(self.encoder, "dim", None)
        if dim is not None and dim != self.policy_config.feature_dim:
            raise CheckpointMismatchError(
                f"the encoder gives {dim}-D features but the policy in {checkpoint_dir} was trained on "
                f"{self.policy_config.feature_dim}-D ones (encoder: {features_meta.get('encoder_checkpoint')})."
            )
        check_encoder_digest(self.encoder, features_meta)
        check_encoder_pooling(self.encoder, features_meta, self.policy_config.input_kind)
        self.codec = codec_from_checkpoint(self.config, self.normalizer.action_mode)  # what the predictions are
        self.embodiment = self.codec.body  # whose state the runner takes and whose actions it gives
        if self.policy_config.action_dim != self.embodiment.action_dim:
            raise CheckpointMismatchError(
                f"{checkpoint_dir} predicts {self.policy_config.action_dim} numbers a step, but its body "
                f"{self.embodiment.name} takes {self.embodiment.action_dim}: config.json's 'embodiment' is wrong."
            )
        if hasattr(self.encoder, "to"):
            self.encoder.to(self.device).eval()
        self.reset()

    @property
    def history(self) -> int:
        return self.policy_config.history

    @property
    def state_dim(self) -> int:
        """Numbers in the robot state `act` takes (a codec may give the model more, lego_min.policy.actions)."""
        return self.codec.robot_state_dim(self.policy_config.state_dim)

    def reset(self) -> None:
        """Forget the history: call at the start of every episode."""
        self._vision: deque[torch.Tensor] = deque(maxlen=self.history)
        self._states: deque[torch.Tensor] = deque(maxlen=self.history)
        self.codec.start_episode()

    @torch.no_grad()
    def encode(self, rgb: dict, mask: dict) -> torch.Tensor:
        """Both policy cameras in one encoder call: (n_cams, D) features or (n_cams, 1+N, D) tokens."""
        missing = [c for c in self.cameras if c not in rgb or c not in mask]
        if missing:
            raise MissingNameError(f"observation lacks camera(s) {missing}; the policy needs rgb and mask for {self.cameras}.")
        images = np.stack([np.asarray(rgb[c]) for c in self.cameras])
        masks = torch.from_numpy(np.stack([np.asarray(mask[c], dtype=bool) for c in self.cameras]))
        self.codec.see_masks(mask)
        if self.policy_config.input_kind == "tokens":
            return self.encoder.tokens(images, masks)
        return self.encoder(images, masks)

    @torch.no_grad()
    def act(self, rgb: dict, mask: dict, state) -> np.ndarray:
        """rgb {cam: (H,W,3) uint8}, mask {cam: (H,W) bool}, state (S,) -> (K, A) absolute actions (the body's
        layout, `self.embodiment`: 8 and 8 for the Panda)."""
        return self.act_features(self.encode(rgb, mask), state)

    @torch.no_grad()
    def observe(self, rgb: dict, mask: dict, state) -> None:
        """Add a step to the history without predicting (between replans, while a chunk is executed)."""
        self.observe_features(self.encode(rgb, mask), state)

    @torch.no_grad()
    def observe_features(self, vision, state) -> None:
        """observe() from already encoded features (n_cams, D) (or tokens) of the current step."""
        state = self.codec.policy_state(self._check_state(state), vision)
        self._vision.append(torch.as_tensor(vision, dtype=torch.float32, device=self.device))
        self._states.append(torch.from_numpy(self.normalizer.normalize_state(state).astype(np.float32)))

    @torch.no_grad()
    def act_features(self, vision, state) -> np.ndarray:
        """act() from already encoded features (n_cams, D) (or tokens) of the current step."""
        state = self._check_state(state)
        self.observe_features(vision, state)
        pad = self.history - len(self._vision)  # before C steps have passed, repeat the first observation
        vision_history = torch.stack([self._vision[0]] * pad + list(self._vision))[None]
        state_history = torch.stack([self._states[0]] * pad + list(self._states))[None].to(self.device)
        normalized = self.model(vision_history, state_history)[0].cpu().numpy()
        return self.codec.decode(self.normalizer.denormalize_action(normalized), state).astype(np.float32)

    def _check_state(self, state) -> np.ndarray:
        state = np.asarray(state, dtype=np.float32)
        if state.shape != (self.state_dim,):
            raise UserError(f"state must be ({self.state_dim},): {self.embodiment.state_units or self.embodiment.name}; "
                            f"got {state.shape}.")
        return state


def runner_embodiment(runner):
    """The body a runner drives (lego_min.sim.embodiment); a runner that names none, such as an ensemble of Panda
    policies, drives a Panda."""
    from lego_min.sim.embodiment import PANDA

    return getattr(runner, "embodiment", PANDA)


def load_policy_runner(checkpoint_dir: str | Path, encoder_checkpoint: str | Path | None = None, device: str = "cpu"):
    """The runner of a checkpoint folder, with the encoder recorded in it (or the one at `encoder_checkpoint`).

    A PolicyRunner, unless the folder's config.json names another runner class ("runner": "module:Class", as a
    folder combining several policies does: lego_min.experiments.ensemble)."""
    import importlib

    from lego_min.policy.checkpoint import read_config

    config = read_config(checkpoint_dir)
    encoder = None
    if encoder_checkpoint is not None:
        encoder = load_frozen_encoder({**config.get("features", {}), "encoder_checkpoint": str(encoder_checkpoint)})
    runner_class = PolicyRunner
    if "runner" in config:
        module, _, name = config["runner"].partition(":")
        runner_class = getattr(importlib.import_module(module), name)
    return runner_class(checkpoint_dir, encoder=encoder, device=device)
