"""The LEGO policy (chapter 4): a transformer over C steps of (vision features, proprioception) that predicts
the next K actions, its training from a feature cache, checkpoints, a simulator-independent runner, and its
closed-loop evaluation (chapter 5: `evaluate(EvalConfig(...))`)."""

from lego_min.policy.checkpoint import CheckpointMismatchError, load_policy, save_checkpoint
from lego_min.policy.data import InMemoryFeatures, WindowDataset, synthetic_features, window_indices
from lego_min.policy.evaluation import EvalConfig, evaluate
from lego_min.policy.model import (
    POLICY_PRESETS,
    LegoPolicy,
    PolicyConfig,
    chunked_l1_loss,
    policy_config_from_preset,
    with_preset,
)
from lego_min.policy.normalize import Normalizer, from_delta, to_delta
from lego_min.policy.runner import PolicyRunner, load_policy_runner
from lego_min.policy.train import TrainConfig, train, warmup_cosine

__all__ = [
    "CheckpointMismatchError",
    "EvalConfig",
    "InMemoryFeatures",
    "LegoPolicy",
    "Normalizer",
    "POLICY_PRESETS",
    "PolicyConfig",
    "PolicyRunner",
    "TrainConfig",
    "WindowDataset",
    "chunked_l1_loss",
    "evaluate",
    "from_delta",
    "load_policy",
    "policy_config_from_preset",
    "load_policy_runner",
    "save_checkpoint",
    "synthetic_features",
    "to_delta",
    "with_preset",
    "train",
    "warmup_cosine",
    "window_indices",
]
