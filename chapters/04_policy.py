# GENERATED FILE: made by `lego-min course build` from solutions/04_policy.py; do not edit it by hand.
# Fill in the exercises (each raises NotImplementedError) and check them with `lego-min grade 4`.
# %% [markdown]
# # Chapter 4 — The LEGO policy: from object features to action chunks
#
# Chapter 3 turned every camera frame into one object-centric vector (DetPool). This chapter builds the part
# that turns those vectors into motion. The paper's policy (Sec. 3.2, "Transformer Policy") is short to state:
#
# * at every step $t$ the visual embeddings of the two tabletop cameras $e_t^{1:N}$ and the proprioception
#   $s_t$ (7 joint positions + the gripper) are **concatenated into one vector and projected by an MLP into a
#   token**;
# * a **transformer** reads the tokens of the past $C$ steps and, **from the last token**, predicts the next
#   $K$ actions at once, $\pi(i_{t-C+1:t}, s_{t-C+1:t}) \to a_{t:t+K-1}$, as absolute joint targets;
# * the loss is the **mean $\ell_1$ distance** over the chunk, $\frac{1}{K d_a}\|\hat a_{t:t+K-1} - a_{t:t+K-1}\|_1$.
#
# The paper uses $C = K = 16$, a ViT-B-sized transformer (86M parameters), AdamW with learning rate
# $5\times10^{-4}$ and weight decay 0.01, 900 epochs with 30 of warm-up (appendix, "Training Details").
# We keep every choice except the size: our default transformer (width 256, depth 4) trains on a laptop CPU,
# and `preset="vit-b"` gives the paper's.
#
# **Objectives.** By the end you can cut demos into training windows, normalise states and actions, build the
# policy's per-step tokens and its forward pass, write its loss and its learning-rate schedule, and train it.
#
# **Prerequisites.** Chapter 3's feature cache (or the synthetic one the library makes), PyTorch modules and
# optimisers, what a transformer encoder does.
#
# **What you implement**
# 1. the training windows: history with start padding, chunk with end repetition and a mask (4.1),
# 2. normalisation statistics for states and actions (4.2),
# 3. delta actions, the paper's ablation of absolute control (4.3),
# 4. one token per step: concatenate and project (4.4),
# 5. the forward pass: positions, transformer, the last token, the chunk head (4.5),
# 6. the chunked L1 loss with its padding mask (4.6),
# 7. the warm-up + cosine learning-rate schedule (4.7).
#
# Then we train a small policy on a feature cache (the pipeline's, if you ran it; otherwise a synthetic one
# made by the library) and look at what it predicts.

# %%
from __future__ import annotations
from lego_min.course.reference import exercise  # LEGO_REFERENCE=1 runs the exercises you have not solved yet on the reference answers

import math

import numpy as np
import torch
import torch.nn as nn

GRIPPER_DIM = 7  # index of the gripper in the 8-D state / action
MIN_SCALE = 1e-3  # a dimension that never moves in the data keeps this scale instead of 0

# %% [markdown]
# ## 4.1 Training windows
#
# A demonstration is a sequence of observations and actions; observation $t$ is what the robot saw *before*
# applying action $t$. The training sample at step $t$ pairs the **history** of observations
# $t-C+1, \dots, t$ with the **chunk** of actions $t, \dots, t+K-1$. Two edge cases:
#
# * near the **start** there are fewer than $C$ past steps: we repeat the first frame (the robot stood still
#   before the episode began). The runner on the robot pads its history the same way, so training and
#   deployment see the same kind of inputs;
# * near the **end** the chunk runs past the last action: we repeat the final action and return a mask that
#   marks those steps invalid, so the loss ignores them (otherwise the policy would learn to freeze).
#
# Example, $T=5, C=4, K=3$: at $t=1$ the history is frames $[0,0,0,1]$; at $t=4$ the chunk is actions
# $[4,4,4]$ with mask $[1,0,0]$.


# %%
@exercise('4.1')
def window_indices(length: int, t: int, history: int, chunk: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(history frame indices (C,), chunk action indices (K,), chunk valid mask (K,) bool) for step t."""
    if not 0 <= t < length:
        raise IndexError(f"step t={t} outside an episode of length {length}.")
    ## Hint: each window looks back C steps and ahead K steps; indices before the start or after the end are
    ## Hint: clamped, and the mask says which actions are real.
    raise NotImplementedError('Exercise 4.1: training windows with start padding and end repetition + mask')


# %% [markdown]
# ## 4.2 Normalisation
#
# Joint angles live on different ranges (joint 4 near -2 rad, the gripper opening between 0 and 0.08 m, the
# gripper command +1 open / -1 closed), and an L1 loss on raw values would weigh them by those ranges. We map
# every dimension to $(x - \text{offset}) / \text{scale}$ with statistics of the **training set** (stored with
# the checkpoint: a policy is useless without them):
#
# * arm joints: offset = mean, scale = standard deviation;
# * gripper: it is nearly binary (open / closed), so its std says little about its range; we use min/max
#   mapped to $[-1, 1]$: offset = (max + min) / 2, scale = (max - min) / 2;
# * a dimension that never moves (scale 0) would divide by zero: floor the scale at `MIN_SCALE`.


# %%
@exercise('4.2')
def fit_offset_scale(x: np.ndarray, minmax_dims: tuple[int, ...] = (GRIPPER_DIM,)) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension (offset, scale), float32 (A,), of samples x (N, A)."""
    x = np.asarray(x, dtype=np.float64)
    ## Hint: mean/std for the joints, a min/max range for the gripper (it only takes two values), and never a scale
    ## Hint: of zero.
    raise NotImplementedError('Exercise 4.2: normalisation statistics (mean/std, min/max on the gripper, a floor)')


# %% [markdown]
# ## 4.3 Absolute or delta actions?
#
# LEGO predicts **absolute** joint targets. The paper's appendix ("Delta vs. Absolute") compares delta
# control, where the policy predicts the target *minus the current joint position*; absolute control wins at
# every data scale (56.6% vs 29.7% at 250 demos, 80.0% vs 37.0% at 2500). The gripper stays absolute in both:
# "open" and "closed" are positions, not motions. Every action of a chunk is relative to the state at the
# chunk's first step, the only state the robot knows when it receives the chunk.
#
# A third frame, beyond the paper, is the one this course's own run ends up with (chapter 5, "The course's
# recipe"): hand poses relative to where the two cameras' masks put the target (`--action-mode
# tcp-anchored-mask`, `lego_min.policy.anchored_actions`). At course scale a network fed 500 demos learns where
# the training toys were, not that the hand goes to the object; anchoring the targets on the object builds that
# in, and the runner turns the hand poses back into absolute joint targets by inverse kinematics. The policy,
# its loss and this chapter's exercises are the same in every frame: only what the targets mean changes.


# %%
@exercise('4.3')
def to_delta(actions: np.ndarray, current_state: np.ndarray) -> np.ndarray:
    """actions (..., K, 8), current_state (..., 8) -> delta actions (..., K, 8) as float32 (the dtype of the
    policy's tensors; the checks compare values, so float64 passes too); the gripper column is unchanged."""
    ## Hint: joint targets become offsets from the joint positions at the chunk's first step; the gripper stays
    ## Hint: absolute.
    raise NotImplementedError('Exercise 4.3: delta actions (joints minus the current joint position, gripper absolute)')


# %% [markdown]
# ## 4.4 One token per step
#
# At each step the features of the $n$ cameras, each $D$-dimensional, and the 8-D normalised state are
# concatenated into one vector of size $nD + 8$ and projected by an MLP to the transformer width. We put a
# LayerNorm on each camera feature first: ViT features have an arbitrary scale that changes with the encoder,
# and the LayerNorm puts them on the same footing as the normalised state.


# %%
@exercise('4.4')
def step_tokens(vision: torch.Tensor, state: torch.Tensor, feature_norm: nn.Module, mlp: nn.Module) -> torch.Tensor:
    """vision (B, C, n, D), state (B, C, 8) -> tokens (B, C, width)."""
    ## Hint: one vector per step: every camera's normalised feature and the state, side by side, through the MLP.
    raise NotImplementedError('Exercise 4.4: concatenate camera features and state, project with the MLP')


# %% [markdown]
# ## 4.5 The forward pass
#
# The tokens of the $C$ steps get **learned positional embeddings** (the transformer itself is blind to
# order), go through the transformer blocks, and the **last token** — the current step, which has attended to
# all the others — is normalised and mapped by one linear layer to $K \cdot 8$ numbers: the whole chunk.
# Predicting $K$ actions at once (action chunking) gives smooth, consistent motion and lets the robot execute
# several steps between two policy calls.
#
# `ChapterPolicy` below is the same architecture as `lego_min.policy.LegoPolicy`, written with PyTorch's
# `nn.TransformerEncoderLayer` (pre-norm, like ViT).


# %%
class ChapterPolicy(nn.Module):
    def __init__(self, feature_dim: int, n_cams: int = 2, history: int = 16, chunk: int = 16, width: int = 128,
                 depth: int = 2, heads: int = 4, state_dim: int = 8, action_dim: int = 8):
        super().__init__()
        self.chunk, self.action_dim = chunk, action_dim
        self.feature_norm = nn.LayerNorm(feature_dim)
        self.token_mlp = nn.Sequential(nn.Linear(n_cams * feature_dim + state_dim, width), nn.GELU(), nn.Linear(width, width))
        self.pos_embed = nn.Parameter(torch.randn(1, history, width) * 0.02)
        layer = nn.TransformerEncoderLayer(width, heads, 4 * width, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, chunk * action_dim)

    @exercise('4.5')
    def forward(self, vision: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """vision (B, C, n, D), state (B, C, 8) -> actions (B, K, 8)."""
        ## Hint: embed each step, add its position, run the transformer, and read the chunk from the last step's
        ## Hint: token.
        raise NotImplementedError('Exercise 4.5: the forward pass (tokens + positions -> transformer -> last token -> chunk)')


# %% [markdown]
# ## 4.6 The chunked L1 loss
#
# Mean absolute error over the chunk, counting only valid steps: a masked step contributes nothing, and the
# mean divides by the number of valid entries (valid steps x 8), not by $K \cdot 8$.


# %%
@exercise('4.6')
def chunked_l1_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """pred, target (B, K, A); mask (B, K) bool (True = real action) -> scalar mean L1 over valid entries."""
    ## Hint: an L1 that ignores the padded steps of the chunk: average only over the valid ones.
    raise NotImplementedError('Exercise 4.6: the chunked L1 loss with its padding mask')


# %% [markdown]
# ## 4.7 Warm-up, then cosine decay
#
# A transformer trained with Adam at full learning rate from step 0 can diverge: the optimiser's second-moment
# estimates are still poor. A linear **warm-up** ramps the rate from $1/W$ of its value up to its full value
# over the first $W$ steps (the paper: 30 of 900 epochs); then a **cosine** brings it smoothly down to
# `min_ratio` at the last step:
#
# $$m(s) = \begin{cases} (s+1)/W & s < W \\ r + (1-r)\,\tfrac12\left(1 + \cos\left(\pi\, \min(1, \tfrac{s-W}{S-W})\right)\right) & s \ge W\end{cases}$$


# %%
@exercise('4.7')
def warmup_cosine(step: int, total_steps: int, warmup_steps: int, min_ratio: float = 0.0) -> float:
    """Learning-rate multiplier at optimiser step `step` (0-based) of a run of `total_steps`: (step + 1) / W for
    the first W = `warmup_steps` steps (so step W - 1 reaches 1), then the cosine from 1 at step W down to
    `min_ratio` at step `total_steps` (and `min_ratio` after it)."""
    ## Hint: a linear ramp to 1 during warm-up, then half a cosine period down to min_ratio.
    raise NotImplementedError('Exercise 4.7: the warm-up + cosine learning-rate schedule')


# %% [markdown]
# ## Check your functions against the library
#
# The library's versions (`lego_min.policy`) are the reference; yours must agree on the same inputs.

# %%
if __name__ == "__main__":
    from lego_min import policy as lib

    for t in (0, 1, 4):
        ours, ref = window_indices(5, t, 4, 3), lib.window_indices(5, t, 4, 3)
        assert all(np.array_equal(a, b) for a, b in zip(ours, ref)), t
        print(f"t={t}: history {ours[0].tolist()}, chunk {ours[1].tolist()}, valid {ours[2].astype(int).tolist()}")
    x = np.random.default_rng(0).normal(size=(100, 8))
    assert np.allclose(fit_offset_scale(x)[1], lib.Normalizer.fit(x, x).state_scale)
    assert np.allclose(to_delta(x[:16], x[0]), lib.to_delta(x[:16], x[0]))
    pred, target, mask = torch.randn(4, 3, 8), torch.randn(4, 3, 8), torch.rand(4, 3) > 0.3
    assert torch.isclose(chunked_l1_loss(pred, target, mask), lib.chunked_l1_loss(pred, target, mask))
    assert all(math.isclose(warmup_cosine(s, 100, 10), lib.warmup_cosine(s, 100, 10)) for s in range(101))
    print("windows, statistics, delta actions, loss and schedule agree with lego_min.policy")

# %% [markdown]
# ## Data: a feature cache
#
# Policy training reads the frozen encoder's features, computed once per frame by `lego-min features`
# (chapter 3), never the images. We use the newest DetPool cache found under `data_dir()` (written by the
# pipeline or by chapter 3). If there is none, the library makes a small synthetic one,
# `lego_min.policy.synthetic_features`: the joints move from a home pose towards a goal that only the
# "vision features" encode, then the gripper closes — a policy can only predict the chunk by reading them.
# One episode is held out to see how the policy does on a demonstration it was not trained on.

# %%
if __name__ == "__main__":
    import time

    from lego_min.paths import data_dir, quick_mode
    from lego_min.policy import WindowDataset, synthetic_features

    QUICK = quick_mode()
    torch.set_num_threads(min(4, torch.get_num_threads()))
    out_dir = data_dir() / "ch04"
    out_dir.mkdir(parents=True, exist_ok=True)
    HISTORY, CHUNK = 16, 16

    def newest_detpool_cache():
        from lego_min.vision import FeatureCache

        metas = sorted(data_dir().glob("**/features/detpool-*/meta.json"), key=lambda p: p.stat().st_mtime)
        for meta in reversed(metas):
            try:
                cache = FeatureCache(meta.parent)
                if len(cache.episode_ids) >= 3:
                    return cache
            except (OSError, KeyError, ValueError):  # a cache still being written by a running pipeline
                continue
        return None

    source = newest_detpool_cache()
    if source is None:
        print("no DetPool feature cache under", data_dir(), "- using a synthetic one from lego_min.policy")
        source = synthetic_features(n_episodes=12 if QUICK else 48, length=60, feature_dim=64, seed=0)
    else:
        print(f"using the feature cache {source.path} ({len(source.episode_ids)} episodes)")
    episode_ids = list(source.episode_ids)
    if QUICK:
        episode_ids = episode_ids[:24]
    train_ids, held_out_id = episode_ids[:-1], episode_ids[-1]
    dataset = WindowDataset(source, HISTORY, CHUNK, episode_ids=train_ids)
    normalizer = dataset.fit_normalizer()
    batch = dataset.batch(np.arange(4))
    print(f"{len(dataset)} training windows from {len(train_ids)} episodes")
    print({k: tuple(v.shape) for k, v in batch.items()})

# %% [markdown]
# ## Train your policy
#
# A plain loop: draw a batch of windows, predict, chunked L1, AdamW (weight decay on matrices only), the
# schedule. In quick mode a few hundred steps of a tiny model; the loss should fall by an order of magnitude.

# %%
if __name__ == "__main__":
    torch.manual_seed(0)
    steps = 300 if QUICK else 3000
    model = ChapterPolicy(dataset.feature_dim, dataset.n_cams, HISTORY, CHUNK, width=64 if QUICK else 128,
                          depth=2, heads=4)
    decay = [p for p in model.parameters() if p.dim() >= 2]
    no_decay = [p for p in model.parameters() if p.dim() < 2]
    optimizer = torch.optim.AdamW([{"params": decay, "weight_decay": 0.01}, {"params": no_decay, "weight_decay": 0.0}],
                                  lr=1e-3 if QUICK else 5e-4)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: warmup_cosine(s, steps, max(1, steps // 30)))
    rng = np.random.default_rng(0)
    curve, started = [], time.perf_counter()
    for step in range(steps):
        b = dataset.batch(rng.integers(len(dataset), size=64))
        loss = chunked_l1_loss(model(b["vision"], b["state"]), b["action"], b["mask"])
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        schedule.step()
        curve.append(loss.item())
    print(f"{steps} steps in {time.perf_counter() - started:.1f} s: loss {np.mean(curve[:10]):.3f} -> {np.mean(curve[-10:]):.3f}")

# %% [markdown]
# ## The loss curve

# %%
if __name__ == "__main__":
    from lego_min.course.figures import pyplot, show  # PNG files always; inline too in a notebook

    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(curve, lw=0.8, label="per step")
    smooth = np.convolve(curve, np.ones(20) / 20, mode="valid")
    ax.plot(np.arange(len(smooth)) + 19, smooth, lw=1.5, label="mean of 20")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("chunked L1 (normalised units)")
    ax.legend()
    ax.set_title("Chapter policy: training loss")
    fig.tight_layout()
    show(fig, out_dir / "loss_curve.png", dpi=120)

# %% [markdown]
# ## The library does the same, with checkpoints
#
# `lego_min.policy.train(TrainConfig)` (or `lego-min train --features DIR --out DIR`) runs this loop with
# `LegoPolicy`, writes `config.json`, `model.safetensors`, `normalization.json` and `training_state.pt`
# (for `--resume`), a CSV log and a loss plot. `PolicyRunner` then runs the checkpoint step by step, as on a
# robot: it keeps the 16-step history itself (padding it at the start exactly as 4.1 does).

# %%
if __name__ == "__main__":
    from lego_min.policy import InMemoryFeatures, PolicyConfig, PolicyRunner, TrainConfig, train

    train_source = InMemoryFeatures({eid: source.load_episode(eid) for eid in train_ids}, getattr(source, "meta", {}))
    config = TrainConfig(
        out=out_dir / "policy",
        steps=300 if QUICK else 2000,
        batch_size=64,
        lr=1e-3 if QUICK else 5e-4,
        policy=PolicyConfig(history=HISTORY, chunk=CHUNK, width=64 if QUICK else 256, depth=2 if QUICK else 4,
                            heads=4),
        num_threads=torch.get_num_threads(),
        overwrite=True,
        progress=False,
    )
    checkpoint = train(config, source=train_source)
    print("checkpoint files:", sorted(p.name for p in checkpoint.iterdir()))

# %% [markdown]
# ## Predicted vs demonstrated joint trajectories
#
# We replay a training episode and the held-out one through `PolicyRunner`: at every step it gets the step's
# features and state and returns a chunk; we plot the first action of each chunk against the demonstration.
# (With the real encoder, `runner.act(rgb, mask, state)` takes the camera images instead.)

# %%
if __name__ == "__main__":
    runner = PolicyRunner(checkpoint, encoder=nn.Identity())  # features are already encoded
    fig, axes = plt.subplots(2, 4, figsize=(12, 5), sharex="row")
    for row, (name, eid) in enumerate((("training episode", train_ids[0]), ("held-out episode", held_out_id))):
        episode = source.load_episode(eid)
        vision = episode.get("features", episode.get("tokens"))
        runner.reset()
        predicted = np.stack([runner.act_features(vision[t], episode["state"][t])[0] for t in range(len(vision))])
        error = np.abs(predicted - episode["action"]).mean(axis=0)
        joints = " ".join(f"{e:.3f}" for e in error[:7])
        print(f"{name}: mean |error| per joint (rad) {joints}; gripper command {error[7]:.3f}")
        for col, dim in enumerate((0, 1, 3, 7)):
            ax = axes[row, col]
            ax.plot(episode["action"][:, dim], label="demonstration", lw=2, alpha=0.6)
            ax.plot(predicted[:, dim], label="policy", lw=1)
            ax.set_title(f"{name}: {'gripper' if dim == 7 else f'joint {dim + 1}'}", fontsize=9)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    show(fig, out_dir / "trajectories.png", dpi=120)

# %% [markdown]
# ## What to take away
#
# * The policy is small and simple: one token per step, a transformer, one linear head for the whole chunk.
# * A low training loss is not a grasp. Teacher-forced windows start on the demo's own trajectory; in closed
#   loop the policy starts from its own mistakes. Chapter 5's ladder shows that at course scale even a policy
#   given the object's *true* position closes the gripper centimetres off, so what the demos ask it to imitate
#   and how it recovers matter as much as the encoder.
# * Windows, normalisation and masking are where behaviour cloning code usually goes wrong; the runner must
#   pad its history exactly like the training windows, and denormalise with the training statistics.
# * Next, chapter 5 runs such policies in closed loop on YCB objects they have never seen.

# %% [markdown]
# ## Questions
#
# Answer each in a few sentences after *Your answer:* (in a notebook, double-click this cell to edit it).
# The reference answers are in `solutions/`.
#
# **Q1.** The current image seems to say where the object is. Why does the policy read 16 steps of history, and
# what did the paper measure with fewer?
#
# *Your answer:*
#
#
# **Q2.** Why are the padded steps at the end of an episode masked out of the L1 loss instead of trained on as
# repeated final actions?
#
# *Your answer:*
#
#
# **Q3.** Why predict absolute joint targets rather than deltas from the current position?
#
# *Your answer:*
#
#
# **Going further.** Train with C = 2, 8 and 16 on the same cache and compare validation L1 and closed-loop
# success; train with `--action-mode delta`; double the width (`--preset small`) and see whether 500 demos can use
# it.
