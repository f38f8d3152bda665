"""Train the LEGO policy from a feature cache: AdamW, linear warm-up then cosine decay, chunked L1 loss.

Paper (App. training details): lr 5e-4, weight decay 0.01, 900 epochs with 30 warm-up epochs, batch 512 on
eight GPUs. Here the run is a fixed number of optimiser steps sized for a laptop CPU; the warm-up keeps the
paper's proportion by default (1/30 of the run). The vision encoder is frozen, so training reads pre-computed
features (lego-min features) and never touches an image.

Several GPUs (the paper trains on eight): launch the same command with torchrun, e.g.
    torchrun --nproc_per_node 8 -m lego_min.cli train --features CACHE --device cuda ...
Every process draws the same global batch of `batch_size` windows and trains on its share of it
(rank r takes windows r, r + world, ...); DistributedDataParallel averages the gradients, so the run follows
the single-process one. Only rank 0 writes checkpoints and logs.

Output folder:
    <out>/checkpoints/<step>/   config.json, model.safetensors, normalization.json, training_state.pt
    <out>/checkpoints/last      symlink to the newest checkpoint
    <out>/log.csv, <out>/loss.png
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm.auto import tqdm

from lego_min.errors import UserError
from lego_min.interrupts import Interrupted, StopAtStepEnd
from lego_min.policy.checkpoint import (
    TRAINING_STATE_FILE,
    CheckpointMismatchError,
    config_differences,
    load_state_dict_strict,
    policy_config_from_dict,
    read_config,
    save_checkpoint,
)
from lego_min.policy.actions import make_codec
from lego_min.policy.data import FeatureSource, WindowDataset, open_feature_cache, source_embodiment
from lego_min.policy.model import LegoPolicy, PolicyConfig, chunked_l1_loss, with_preset
from lego_min.policy.normalize import Normalizer

LOG_COLUMNS = ("step", "epoch", "loss", "val_loss", "lr", "grad_norm", "elapsed_s")


@dataclass
class TrainConfig:
    """Options of `lego-min train`. Sizes default to a run of a few minutes on a laptop CPU."""

    features: Path | None = None  # feature cache folder written by `lego-min features`
    out: Path | None = None  # output folder; default <data_dir>/policy
    preset: str | None = None  # transformer size by name: tiny, mini, small, vit-s, vit-b (paper); overrides policy.width/depth/heads
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    # what the policy predicts (lego_min.policy.actions): "absolute" joint targets (the paper's) or "delta" joint
    # targets (the paper's ablation); lego_min.experiments registers the rejected hand-pose modes
    action_mode: str = "absolute"
    steps: int = 2000  # optimiser steps (the paper trains 900 epochs)
    batch_size: int = 64  # windows per step (paper: 512 over 8 GPUs)
    lr: float = 5e-4  # AdamW peak learning rate (paper)
    weight_decay: float = 0.01  # on weight matrices (paper: 0.01)
    warmup_steps: int | None = None  # default: steps // 30, the paper's 30 of 900 epochs
    min_lr: float = 0.0  # learning rate at the end of the cosine
    grad_clip: float = 1.0  # max gradient norm
    seed: int = 0  # model initialisation and batch order: same seed, same run
    num_threads: int = 0  # torch threads; 0 = all cores up to 8
    device: str = "cpu"  # "cuda" for paper-size runs; the checkpoint is the same either way
    val_episodes: int = 0  # hold out the last N episodes of the cache; their loss is logged as val_loss
    val_features: Path | None = None  # or: a feature cache of other demos (the validation toys'), logged as val_loss
    eval_every: int = 100  # steps between validation losses (and at the end)
    save_every: int = 0  # also checkpoint every N steps (0: only at the end)
    resume: bool = False  # continue from <out>/checkpoints/last
    resume_from: Path | None = None  # or from this checkpoint folder (writes into out)
    overwrite: bool = False  # allow writing into an out folder that already has checkpoints
    progress: bool = True  # tqdm progress bar
    oracle: bool = False  # replace the camera features by the true object state (chapter 5's oracle rung; not deployable)
    oracle_octaves: int = 6  # octaves of the oracle's Fourier encoding (lego_min.policy.oracle)
    # Gaussian noise (std, in normalised units) added to the past C-1 states of every training window, never to
    # the current one: the policy cannot then extrapolate the demo's own joint path and must read the scene
    # (the copycat problem of behaviour cloning with state history). 0 = the paper's plain training.
    history_noise: float = 0.0
    # Gaussian noise (std in radians) on the joint angles of every state the policy reads, the current one
    # included, converted into each joint's normalised units: the state augmentation of the authors' earlier
    # codebase (arm4r, 0.005 rad), one of the paper's cheap settings measured in issue 39. 0 = off.
    state_noise: float = 0.0
    # Train on every n-th episode of the cache (by episode id): 2 keeps one demo per toy of a collection with two
    # per toy (toy i's demos are episodes 2i and 2i + 1), for a data-scaling study. 1 = every episode.
    episodes_every: int = 1
    # Train only on these episodes: a JSON file holding a list of the cache's episode ids (a study cell's subset of
    # one collection, lego_min.studies.training). None = every episode (after --episodes-every).
    episodes: Path | None = None
    # Build every training window once and keep the lot on the device. A GPU then never waits for numpy to gather a
    # batch (the course cache: 1.7 GB as float32); the batches and their order are the same as without it.
    windows_on_device: bool = False
    # Stop at the first step that ends this many seconds after train() was called, and save a checkpoint there, so
    # that a run ends before its session or its lease does; --resume continues it. None: run all the steps.
    stop_after_s: float | None = None

    def resolved_out(self) -> Path:
        if self.out is not None:
            return Path(self.out)
        from lego_min.paths import data_dir

        return data_dir() / "policy"

    def resolved_warmup(self) -> int:
        return self.steps // 30 if self.warmup_steps is None else self.warmup_steps


def warmup_cosine(step: int, total_steps: int, warmup_steps: int, min_ratio: float = 0.0) -> float:
    """Learning-rate multiplier: linear ramp over warmup_steps, then cosine from 1 down to min_ratio at the end."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def build_optimizer(model: torch.nn.Module, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW with weight decay on matrices only: decaying LayerNorm gains and biases only hurts (as in nanoGPT)."""
    decay = [p for p in model.parameters() if p.dim() >= 2]
    no_decay = [p for p in model.parameters() if p.dim() < 2]
    groups = [{"params": decay, "weight_decay": config.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=config.lr)


def batch_indices(step: int, n_samples: int, batch_size: int, seed: int) -> np.ndarray:
    """Window indices of a step: epoch e is a permutation seeded by (seed, e), so any step can be re-drawn.

    That makes a resumed run draw exactly the batches the uninterrupted run would have drawn.
    """
    per_epoch = max(1, n_samples // batch_size)
    epoch, position = divmod(step, per_epoch)
    permutation = np.random.default_rng([seed, epoch]).permutation(n_samples)
    return permutation[position * batch_size : (position + 1) * batch_size]


@torch.no_grad()
def validation_loss(model: LegoPolicy, dataset: WindowDataset, device, batch_size: int = 256) -> float:
    """Chunked L1 over every window of `dataset` (a mean over all valid entries, as in training)."""
    model.eval()
    total, count = 0.0, 0.0
    for start in range(0, len(dataset), batch_size):
        batch = {k: v.to(device) for k, v in dataset.batch(np.arange(start, min(start + batch_size, len(dataset)))).items()}
        weights = batch["mask"].sum().item() * batch["action"].shape[-1]
        total += chunked_l1_loss(model(batch["vision"], batch["state"]), batch["action"], batch["mask"]).item() * weights
        count += weights
    model.train()
    return total / max(count, 1.0)


def windows_tensors(dataset: WindowDataset, device, chunk: int = 4096) -> dict[str, torch.Tensor]:
    """Every window of `dataset`, in index order, as the tensors `dataset.batch` gives, on `device`."""
    parts = [dataset.batch(np.arange(start, min(start + chunk, len(dataset)))) for start in range(0, len(dataset), chunk)]
    return {key: torch.cat([part[key] for part in parts]).to(device) for key in parts[0]}


def noisy_history(state: torch.Tensor, std: float) -> torch.Tensor:
    """state (B, C, A) with N(0, std) added to steps 0 .. C-2; the current step C-1 stays exact."""
    noise = torch.randn_like(state) * std
    noise[:, -1] = 0.0
    return state + noise


def noisy_joints(state: torch.Tensor, std_normalised: torch.Tensor) -> torch.Tensor:
    """state (B, C, S) with N(0, std_normalised[d]) added to every step of dimension d (0 where none is wanted)."""
    return state + torch.randn_like(state) * std_normalised


def joint_noise_std(normalizer: Normalizer, body, std_rad: float) -> torch.Tensor:
    """Per state dimension, `std_rad` joint units (radians; metres on the H1-2 root's prismatic joints) in normalised
    units on the body's state joints: none on the closing numbers (a gripper opening, finger drive targets) nor on
    any dimension a codec appends (e.g. an anchor)."""
    scale = torch.as_tensor(normalizer.state_scale, dtype=torch.float32)
    std = torch.zeros_like(scale)
    for d in range(len(body.state_joints)):
        if d not in body.closing_dims:
            std[d] = std_rad / scale[d]
    return std


def split_episodes(episode_ids: list, val_episodes: int) -> tuple[list, list]:
    """(training ids, held-out ids): the last `val_episodes` episodes are held out."""
    if val_episodes < 0 or val_episodes >= len(episode_ids):
        raise UserError(
            f"val_episodes={val_episodes} must be >= 0 and leave episodes to train on (the cache has {len(episode_ids)})."
        )
    cut = len(episode_ids) - val_episodes
    return list(episode_ids[:cut]), list(episode_ids[cut:])


def _policy_config(config: TrainConfig, dataset: WindowDataset) -> PolicyConfig:
    policy = config.policy
    if config.preset is not None:
        policy = with_preset(policy, config.preset)
    # What the model reads and predicts is decided by the data (its body's layout), not by flags.
    return dataclasses.replace(
        policy, feature_dim=dataset.feature_dim, n_cams=dataset.n_cams, input_kind=dataset.input_kind,
        state_dim=dataset.states.shape[1], action_dim=dataset.actions.shape[1],
    )


def _features_meta(config: TrainConfig, source) -> dict:
    """What the features came from, flat, for config.json (the runner rebuilds the encoder from it)."""
    meta = dict(getattr(source, "meta", None) or {})
    spec = meta.pop("spec", {})  # a lego_min.vision FeatureCache: spec = everything its key depends on
    flat = {**spec, **{k: v for k, v in meta.items() if k != "encoder_load"}}
    path = getattr(source, "path", config.features)
    flat["cache"] = None if path is None else str(Path(path).resolve())
    encoder = flat.get("encoder_checkpoint")
    if encoder and Path(encoder).exists():  # absolute, so the runner finds it from any working directory
        flat["encoder_checkpoint"] = str(Path(encoder).resolve())
    return flat


def _finished_checkpoints(out: Path) -> list[Path]:
    """The step folders of <out>/checkpoints that hold a complete checkpoint, oldest first."""
    folder = out / "checkpoints"
    steps = sorted(p for p in folder.glob("[0-9]*") if p.is_dir()) if folder.is_dir() else []
    return [p for p in steps if all((p / name).exists() for name in ("config.json", "model.safetensors", TRAINING_STATE_FILE))]


def _resume_checkpoint(config: TrainConfig, out: Path) -> Path | None:
    if config.resume_from is not None:
        return Path(config.resume_from)
    if config.resume:
        last = out / "checkpoints" / "last"
        if last.exists():
            return last.resolve()
        finished = _finished_checkpoints(out)
        if finished:  # `last` lost (e.g. a kill between writing a step and relinking): the newest step is as good
            return finished[-1].resolve()
        if (out / "checkpoints").exists():
            raise FileNotFoundError(f"--resume: {out / 'checkpoints'} holds no finished checkpoint (the earlier run stopped "
                                    "before its first save), so there is nothing to resume: start again with --overwrite.")
        raise FileNotFoundError(f"--resume: {out} holds no checkpoints yet; train once without --resume first.")
    return None


@dataclass(frozen=True)
class Distributed:
    """Where this process sits in a torchrun launch; world_size 1 when there is none."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> "Distributed":
        """torchrun sets RANK, LOCAL_RANK and WORLD_SIZE for every process it starts."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world == 1:
            return cls()
        return cls(int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0")), world)


def _start_distributed(dist_info: Distributed, device: str) -> torch.device:
    """Join the process group (NCCL on GPUs, Gloo on CPUs) and return this process's device."""
    if device.startswith("cuda"):
        torch.cuda.set_device(dist_info.local_rank)
        dist.init_process_group("nccl")
        return torch.device("cuda", dist_info.local_rank)
    dist.init_process_group("gloo")
    return torch.device(device)


def _barrier(dist_info: Distributed) -> None:
    if dist_info.world_size > 1:
        dist.barrier()


def _on_any_rank(flag: bool, dist_info: Distributed, device: torch.device) -> bool:
    """True on every rank when it is true on one: the ranks must stop at the same step (their clocks differ)."""
    if dist_info.world_size == 1:
        return flag
    value = torch.tensor([float(flag)], device=device)
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item())


def _mean_over_ranks(value: torch.Tensor, dist_info: Distributed) -> float:
    """The loss of the whole global batch (each rank saw a share of it) -- what a single process would log."""
    if dist_info.world_size > 1:
        value = value.clone()
        dist.all_reduce(value)
        value /= dist_info.world_size
    return value.item()


def write_log(rows: list[dict], out: Path) -> None:
    with open(out / "log.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=LOG_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def plot_loss(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, [r["loss"] for r in rows], lw=1, label="train")
    val = [(r["step"], r["val_loss"]) for r in rows if r.get("val_loss") not in ("", None)]
    if val:
        ax.plot(*zip(*val), "o-", ms=3, lw=1, color="tab:green", label="held-out episodes")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("chunked L1 loss")
    lr_ax = ax.twinx()
    lr_ax.plot(steps, [r["lr"] for r in rows], color="tab:orange", lw=1, alpha=0.6)
    lr_ax.set_ylabel("learning rate", color="tab:orange")
    ax.set_title("LEGO policy training")
    # fixed margins: tight_layout measured every log-scale tick label at each checkpoint (about 1 s a plot)
    fig.subplots_adjust(left=0.12, right=0.8, bottom=0.14, top=0.9)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def train(config: TrainConfig, source: FeatureSource | None = None) -> Path:
    """Train a policy; returns the final checkpoint folder. `source` replaces config.features (e.g. in memory)."""
    called = time.perf_counter()  # the clock of --stop-after-s: loading the data counts too
    make_codec(config.action_mode)  # an unknown mode fails here, before anything is read
    if config.steps < 1 or config.batch_size < 1:
        raise UserError("steps and batch_size must be at least 1.")
    _check_numbers(config)
    if source is None:
        if config.features is None:
            raise UserError("no training data: pass --features DIR (a feature cache from `lego-min features`).")
        source = _open_source(config.features, config)
    out = config.resolved_out()
    dist_info = Distributed.from_env()
    if config.batch_size % dist_info.world_size:
        raise UserError(
            f"--batch-size {config.batch_size} is the global batch and must split evenly over the "
            f"{dist_info.world_size} torchrun processes."
        )
    # one writer per --out for the whole run, taken before anything there is read or removed: a second `train`
    # into the same folder (or one with --overwrite) is refused instead of mixing or deleting the first's checkpoints
    with contextlib.ExitStack() as held:
        if dist_info.main:
            from lego_min.locks import FolderLock

            held.enter_context(FolderLock(out, "lego-min train"))
        return _train_locked(config, source, out, dist_info, called)


def _train_locked(config: TrainConfig, source: FeatureSource, out: Path, dist_info: Distributed, called: float) -> Path:
    resume_from = _resume_checkpoint(config, out)
    if resume_from is None and (out / "checkpoints").exists() and not config.overwrite:
        if not _finished_checkpoints(out):
            raise FileExistsError(f"{out / 'checkpoints'} holds no finished checkpoint (an earlier run stopped before its "
                                  "first save): pass --overwrite to start again there, or another --out.")
        raise FileExistsError(f"{out} already holds checkpoints; pass --resume to continue, --overwrite, or another --out.")
    # stale checkpoints of an older run would mix with this one's; they are deleted only once everything
    # else has been checked and loaded (a bad option must not cost the old run)
    stale = out / "checkpoints" if resume_from is None and config.overwrite and (out / "checkpoints").exists() else None

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.num_threads or max(1, min(os.cpu_count() or 1, 8) // dist_info.world_size))
    try:
        return _train(config, source, out, resume_from, dist_info, stale, called)
    finally:
        torch.set_num_threads(previous_threads)
        if dist_info.world_size > 1 and dist.is_initialized():
            dist.destroy_process_group()


def every_nth_episode(ids: list, n: int) -> list:
    """The episodes whose numeric id is a multiple of n (a demo collection's ids), else every n-th in order."""
    try:
        return [e for e in ids if int(str(e)) % n == 0]
    except ValueError:
        return list(ids)[::n]


def listed_episodes(ids: list, path: Path) -> list:
    """The episodes of `ids` that the JSON list in `path` names, in the cache's order; a clear error for a bad list."""
    try:
        wanted = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UserError(f"--episodes {path}: no such file (it should hold a JSON list of episode ids)") from None
    except ValueError as error:
        raise UserError(f"--episodes {path}: not JSON ({error}); it should hold a list of episode ids like [0, 1, 5]") from None
    if not isinstance(wanted, list) or not wanted:
        raise UserError(f"--episodes {path}: expected a non-empty JSON list of episode ids, got {str(wanted)[:60]}")
    names = {str(e) for e in ids}
    unknown = [w for w in wanted if str(w) not in names]
    if unknown:
        raise UserError(f"--episodes {path}: {len(unknown)} id(s) are not training episodes of the cache (e.g. {unknown[:3]}; "
                        f"it has {len(ids)}, e.g. {list(ids)[:3]})")
    keep = {str(w) for w in wanted}
    return [e for e in ids if str(e) in keep]


def _check_numbers(config: TrainConfig) -> None:
    """Every numeric option in range, before anything is read or written."""
    checks = [
        (config.lr > 0, f"--lr must be positive, got {config.lr}"),
        (config.weight_decay >= 0, f"--weight-decay must be 0 or more, got {config.weight_decay}"),
        (config.grad_clip > 0, f"--grad-clip must be positive, got {config.grad_clip}"),
        (0 <= config.min_lr <= config.lr, f"--min-lr must lie in [0, --lr = {config.lr}], got {config.min_lr}"),
        (config.warmup_steps is None or 0 <= config.warmup_steps <= config.steps,
         f"--warmup-steps must lie in [0, --steps = {config.steps}], got {config.warmup_steps}"),
        (config.history_noise >= 0, f"--history-noise must be 0 or more, got {config.history_noise}"),
        (config.state_noise >= 0, f"--state-noise must be 0 or more (radians), got {config.state_noise}"),
        (config.eval_every >= 1, f"--eval-every must be at least 1, got {config.eval_every}"),
        (config.save_every >= 0, f"--save-every must be 0 (only at the end) or more, got {config.save_every}"),
        (config.val_episodes >= 0, f"--val-episodes must be 0 or more, got {config.val_episodes}"),
        (config.oracle_octaves >= 1, f"--oracle-octaves must be at least 1, got {config.oracle_octaves}"),
        (config.num_threads >= 0, f"--num-threads must be 0 (all cores) or more, got {config.num_threads}"),
        (config.episodes_every >= 1, f"--episodes-every must be at least 1, got {config.episodes_every}"),
        (config.stop_after_s is None or config.stop_after_s > 0,
         f"--stop-after-s must be positive, got {config.stop_after_s}"),
    ]
    for ok, message in checks:
        if not ok:
            raise UserError(message)


def _open_source(path: Path, config: TrainConfig) -> FeatureSource:
    """A feature cache, or for the oracle the same episodes with the object's true state as their input."""
    source = open_feature_cache(path)
    missing = source.missing_episodes()
    if missing:
        raise UserError(f"the feature cache {path} holds {len(source)} of its dataset's {len(source) + len(missing)} episodes "
                        f"(missing e.g. {missing[:3]}): a `lego-min features` run was cut short. Run it again (it adds the "
                        "missing episodes), then train")
    if config.oracle:
        from lego_min.policy.oracle import OracleFeatures

        source = OracleFeatures(source, octaves=config.oracle_octaves)
    return source


def _episodes(config: TrainConfig, source: FeatureSource) -> tuple[list, FeatureSource | None, list]:
    """(training episode ids, the held-out source, its episode ids): held out of the cache or another cache."""
    train_ids, val_ids = split_episodes(list(source.episode_ids), config.val_episodes)
    if config.episodes_every > 1:
        train_ids = every_nth_episode(train_ids, config.episodes_every)
    if config.episodes is not None:
        train_ids = listed_episodes(train_ids, Path(config.episodes))
    if config.val_features is None:
        return train_ids, (source if val_ids else None), val_ids
    if val_ids:
        raise UserError("pass either --val-episodes (held out of the training cache) or --val-features, not both.")
    val_source = _open_source(config.val_features, config)
    return train_ids, val_source, list(val_source.episode_ids)


def _resume(resume_from: Path, model, optimizer, scheduler, policy_config: PolicyConfig, n_windows: int, config: TrainConfig,
            device) -> tuple[int, list[dict], Normalizer]:
    """Load a checkpoint's weights, optimiser, schedule and RNG; returns (its step, its log, its normalizer)."""
    saved = read_config(resume_from)
    differences = config_differences(policy_config_from_dict(saved["policy"]), policy_config)
    if differences:
        raise CheckpointMismatchError(f"cannot resume from {resume_from}: " + "; ".join(differences))
    try:
        state = torch.load(resume_from / TRAINING_STATE_FILE, weights_only=False, map_location="cpu")
    except Exception as error:  # a file cut by a kill while it was written, or another file
        raise UserError(f"{resume_from / TRAINING_STATE_FILE} cannot be read ({type(error).__name__}): resume from an "
                        f"earlier checkpoint with --resume-from {resume_from.parent}/<step>, or train again without "
                        "--resume") from None
    if state["n_windows"] != n_windows:
        raise CheckpointMismatchError(f"cannot resume from {resume_from}: it was trained on {state['n_windows']} windows, "
                                      f"these features give {n_windows}.")
    load_state_dict_strict(model, {k: v.to(device) for k, v in state["model"].items()}, str(resume_from / TRAINING_STATE_FILE))
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    torch.set_rng_state(state["torch_rng"])
    if state["step"] > config.steps:
        raise UserError(f"{resume_from} is at step {state['step']}, beyond --steps {config.steps}; raise --steps.")
    return state["step"], state["log"], Normalizer.load(resume_from / "normalization.json")


def _train(config: TrainConfig, source: FeatureSource, out: Path, resume_from: Path | None,
           dist_info: Distributed = Distributed(), stale: Path | None = None, called: float | None = None) -> Path:
    torch.manual_seed(config.seed)
    policy = config.policy
    train_ids, val_source, val_ids = _episodes(config, source)
    codec = make_codec(config.action_mode, source_embodiment(source))  # the body the demos were collected with
    codec.fit(source, train_ids, val_source, val_ids)
    dataset = WindowDataset(source, policy.history, policy.chunk, codec, episode_ids=train_ids)
    val_set = WindowDataset(val_source, policy.history, policy.chunk, codec, val_ids) if val_ids else None
    policy_config = _policy_config(config, dataset)
    device = _start_distributed(dist_info, config.device) if dist_info.world_size > 1 else torch.device(config.device)
    model = LegoPolicy(policy_config).to(device)  # the same seed on every rank: the same initial weights
    optimizer = build_optimizer(model, config)
    warmup, min_ratio = config.resolved_warmup(), config.min_lr / config.lr
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: warmup_cosine(s, config.steps, warmup, min_ratio))
    start_step, rows = 0, []
    if resume_from is None:
        normalizer = dataset.fit_normalizer()
    else:
        start_step, rows, normalizer = _resume(resume_from, model, optimizer, scheduler, policy_config, len(dataset),
                                               config, device)
        dataset.normalizer = normalizer
    if val_set is not None:
        val_set.normalizer = normalizer  # held-out episodes are normalised with the training statistics
    windows = windows_tensors(dataset, device) if config.windows_on_device else None
    joint_noise = joint_noise_std(normalizer, codec.body, config.state_noise).to(device) if config.state_noise > 0 else None

    run_config = {
        "embodiment": codec.body.name,  # the runner, evaluation and server read the state and action layout from it
        "train": {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(config).items() if k != "policy"},
        "features": _features_meta(config, source),
        "action_codec": codec.to_dict(),
    }
    # DDP averages the gradients of the ranks; `model` stays the plain module for saving and validation
    trained = model
    if dist_info.world_size > 1:
        from torch.nn.parallel import DistributedDataParallel

        trained = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    if stale is not None and dist_info.main:
        shutil.rmtree(stale)
    if dist_info.main:
        print(
            f"training LegoPolicy ({model.num_parameters() / 1e6:.2f}M parameters, width={policy_config.width} "
            f"depth={policy_config.depth}, input={policy_config.input_kind}) on {len(dataset)} windows from "
            f"{len(dataset.episode_ids)} episodes, {config.action_mode} actions, steps {start_step}->{config.steps}"
            + (f", {dist_info.world_size} processes" if dist_info.world_size > 1 else "")
        )

    def save(step: int) -> Path:
        if not dist_info.main:  # rank 0 writes; the others wait so that nobody runs ahead of a checkpoint
            _barrier(dist_info)
            return out / "checkpoints" / f"{step:06d}"
        training_state = {
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "step": step,
            "log": rows,
            "n_windows": len(dataset),
        }
        folder = out / "checkpoints" / f"{step:06d}"
        path = save_checkpoint(folder, model, normalizer, {**run_config, "step": step}, training_state)
        last = out / "checkpoints" / "last"
        if last.is_symlink() or last.exists():
            last.unlink()
        last.symlink_to(path.name)
        write_log(rows, out)
        plot_loss(rows, out / "loss.png")
        _barrier(dist_info)
        return path

    out.mkdir(parents=True, exist_ok=True)
    model.train()
    started = time.perf_counter()
    deadline = None if config.stop_after_s is None else (called or started) + config.stop_after_s
    last_step = config.steps
    bar = tqdm(range(start_step, config.steps), initial=start_step, total=config.steps,
               disable=not config.progress or not dist_info.main)
    # Ctrl-C or SIGTERM ends the step under way, saves it and stops (in one process; torchrun's ranks are stopped by
    # torchrun): a half-applied optimizer step would break --resume's bit-exact continuation
    with StopAtStepEnd(enabled=dist_info.world_size == 1) as signals:
        for step in bar:
            indices = batch_indices(step, len(dataset), config.batch_size, config.seed)
            indices = indices[dist_info.rank :: dist_info.world_size]  # this rank's share of the batch
            if windows is None:
                batch = {k: v.to(device, non_blocking=True) for k, v in dataset.batch(indices).items()}
            else:
                picked = torch.from_numpy(indices).to(device)
                batch = {k: v[picked] for k, v in windows.items()}
            if config.history_noise > 0:
                batch["state"] = noisy_history(batch["state"], config.history_noise)
            if joint_noise is not None:
                batch["state"] = noisy_joints(batch["state"], joint_noise)
            pred = trained(batch["vision"], batch["state"])
            loss = chunked_l1_loss(pred, batch["action"], batch["mask"])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            lr = optimizer.param_groups[0]["lr"]
            optimizer.step()
            scheduler.step()
            rows.append(
                {
                    "step": step + 1,
                    "epoch": round((step + 1) * config.batch_size / len(dataset), 3),
                    "loss": _mean_over_ranks(loss.detach(), dist_info),
                    "val_loss": "",
                    "lr": lr,
                    "grad_norm": grad_norm.item(),
                    "elapsed_s": round(time.perf_counter() - started, 3),
                }
            )
            if val_set is not None and dist_info.main and ((step + 1) % config.eval_every == 0 or step + 1 == config.steps):
                rows[-1]["val_loss"] = validation_loss(model, val_set, device)
            if step % 10 == 0:
                bar.set_postfix(loss=f"{rows[-1]['loss']:.4f}")
            if deadline is not None and step + 1 < config.steps and _on_any_rank(time.perf_counter() > deadline, dist_info, device):
                last_step = step + 1
                break
            if signals.signum is not None and step + 1 < config.steps:  # saved with signals still deferred
                bar.close()
                path = save(step + 1)
                raise Interrupted(f"stopped at step {step + 1} of {config.steps} (loss {rows[-1]['loss']:.4f}); checkpoint "
                                  f"{path}: the same command with --resume continues it", signals.signum)
            if config.save_every and (step + 1) % config.save_every == 0 and step + 1 < config.steps:
                save(step + 1)
    path = save(last_step)
    bar.close()
    if not dist_info.main:
        return path
    val = f", held-out {rows[-1]['val_loss']:.4f}" if rows[-1].get("val_loss") not in ("", None) else ""
    if last_step < config.steps:
        print(f"stopped after {config.stop_after_s:g} s (--stop-after-s) at step {last_step} of {config.steps}: "
              f"loss {rows[-1]['loss']:.4f}{val}; checkpoint {path} (--resume continues it)")
    else:
        print(f"final loss {rows[-1]['loss']:.4f}{val}; checkpoint {path}")
    return path
