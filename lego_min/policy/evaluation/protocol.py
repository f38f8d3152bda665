"""The evaluation protocol's settings and small pieces (chapter 5 re-derives them as exercises).

The paper does not say how much of each chunk is executed; we default to 8 of K=16 (replan at half the
chunk), a common choice for action-chunking policies that keeps some reactivity.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from lego_min.errors import UserError

GRID_SIZE = 16  # the paper's 4x4 grid
VALIDATION_OBJECTS = "val-toys"  # lego_min.toys.validation_toy_set(), one staggered grid placement per toy
# everyday objects that are neither toys nor ycb16 (scripts/prepare_val_objects.py, lego_min.paths.val_objects_dir):
# the second validation set, so that a choice is tuned on more than toys; their ids read "val:<id>"
VALIDATION_EVERYDAY = "val-objects"
EVERYDAY_PREFIX = "val:"


@dataclass
class EvalConfig:
    """Closed-loop evaluation of one policy checkpoint."""

    checkpoint: Path | None = None
    """policy checkpoint folder written by `lego-min train` (config.json, model.safetensors, normalization.json);
    required unless --policy depth-grasp"""
    policy: Literal["checkpoint", "depth-grasp"] = "checkpoint"
    """'checkpoint': the trained policy at --checkpoint. 'depth-grasp': no learning, the classical baseline (grasp
    planning on the cameras' depth of the target, executed once by the demos' planner:
    lego_min.policy.evaluation.depth_grasp); it needs --out and records no videos"""
    depth_grasp_choice: str = "rule"
    """the demos' grasp choice the depth-grasp baseline ranks its grasps with (lego_min.sim.demos.GRASP_CHOICES)"""
    objects: tuple[str, ...] = ("ycb16",)
    """'ycb16' (the 16 YCB objects: the test set), 'val-toys' (48 toys never trained on: tune on these),
    'val-objects' (everyday objects, neither toys nor ycb16: tune on these too; scripts/prepare_val_objects.py),
    'toys' (the training toys, an in-distribution check) or object ids"""
    episodes_per_object: int = 16
    """trials per object: the first n grid placements; more than 16 repeats the grid with new yaws"""
    execute_steps: int = 8
    """actions of each predicted K-step chunk run open loop before the policy's next chunk is used"""
    binarize_gripper: bool = True
    """send the gripper command as +1 (open) or -1 (closed), its sign: the demos only ever command these two,
    and a robot client does the same (chapter 7's safety layer). --no-binarize-gripper sends the regressed
    value as it is: a value between the two is a partly closed jaw, narrower while it descends. A body whose
    closing numbers are joint targets (a dexterous hand's drives) is never binarised"""
    max_steps: int = 200
    """time limit in control steps"""
    workers: int = 1
    """parallel worker processes (spawn); 1 runs in this process"""
    out: Path | None = None
    """output folder; default: <checkpoint>/eval_<objects>"""
    seed: int = 0
    """base seed: grid yaws and episode seeds derive from it and the object id"""
    encoder_checkpoint: Path | None = None
    """override the encoder checkpoint recorded in the policy checkpoint"""
    toys_path: Path | None = None
    """toys JSON for 'toys' / toy ids; default: the toys of the policy's training demos"""
    record_per_object: int = 1
    """episodes per object saved as a video (the first placements); 0 disables videos"""
    video_stride: int = 2
    """keep every n-th frame in the videos"""
    threads_per_worker: int = 1
    """torch threads in each worker"""
    image_size: int | None = None
    """camera resolution; default: the one the encoder was trained at"""
    # the robustness studies (the paper's lighting, clutter and mask-noise tests): evaluation only, no retraining
    mask_source: str = "gt"
    """the target's mask the policy is given: 'gt' (the simulator's), 'noisy-box:IOU' (the ground-truth box perturbed
    to that IoU, the mask derived from it: the paper's mask-noise test), 'box', 'grabcut' or 'color:<toy colour>'"""
    lighting: float = 1.0
    """scale of the scene's ambient and directional light (the paper's lighting test: 1.0, 0.7, 0.4)"""
    distractors: int = 0
    """extra toys on the table, never the target (the paper's clutter test: 1 and 3)"""


def stable_seed(*parts) -> int:
    """A 31-bit seed from strings/ints, stable across processes and Python runs (unlike hash())."""
    return zlib.crc32(":".join(str(p) for p in parts).encode()) & 0x7FFFFFFF


def chunk_schedule(t: int, execute_steps: int) -> tuple[int, int]:
    """At control step t: (index of the chunk in use, index of the action inside it).

    A new chunk is taken at t = 0, execute_steps, 2 * execute_steps, ... and run open loop in between.
    """
    if execute_steps < 1:
        raise UserError(f"execute_steps must be >= 1, got {execute_steps}")
    return t // execute_steps, t % execute_steps


# The order in which an object visits the 4x4 grid (cells numbered row by row): every block of four is a
# transversal (each row and each column once), so fewer than 16 episodes per object still spread over the
# workspace. All 16 episodes give the paper's protocol, every cell once.
GRID_ORDER = (0, 5, 10, 15, 2, 7, 8, 13, 1, 6, 11, 12, 3, 4, 9, 14)


def episode_plan(object_ids: list[str], episodes_per_object: int, seed: int, stagger: bool = False) -> list[dict]:
    """Every trial to run: episode_ix, object_id, placement (grid index), grid_round, grid_seed, seed.

    Each object walks the grid in GRID_ORDER from its first cell. With `stagger`, object i starts where
    object i-1 stopped, so many objects with a trial or two each still cover the grid evenly (the
    validation toys' protocol: toy k, trial 0 sits at cell GRID_ORDER[k % 16]).
    """
    if episodes_per_object < 1:
        raise UserError(f"episodes_per_object must be >= 1, got {episodes_per_object}")
    plan = []
    for i, object_id in enumerate(object_ids):
        start = i * episodes_per_object if stagger else 0
        for j in range(episodes_per_object):
            grid_round = j // GRID_SIZE
            plan.append(
                {
                    "episode_ix": i * episodes_per_object + j,
                    "object_id": object_id,
                    "trial": j,
                    "placement": GRID_ORDER[(start + j) % GRID_SIZE],
                    "grid_round": grid_round,
                    "grid_seed": stable_seed(seed, object_id, "grid", grid_round),
                    "seed": stable_seed(seed, object_id, "episode", j),
                }
            )
    return plan


def executed_action(action: np.ndarray, binarize_gripper: bool) -> np.ndarray:
    """The action sent to the env: the policy's, with the gripper command snapped to its sign if asked."""
    if not binarize_gripper:
        return action
    action = np.array(action, dtype=np.float32)
    action[-1] = 1.0 if action[-1] > 0 else -1.0
    return action
