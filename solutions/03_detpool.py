# %% [markdown]
# # Chapter 3 — Detection pooling: an object-centric feature from a ViT
#
# The paper's claim is that a grasping policy trained only on random toys transfers to real objects *because*
# its visual feature describes the target object and nothing else. It gets that feature with **detection
# pooling** (DetPool, paper Sec. 3.3): take the target's segmentation mask, turn it into the set of image
# patches that overlap the object, set the ViT's attention mask so that *no attention flows between object
# and non-object patch tokens*, and average the object tokens at the output. The position embeddings still tell
# the network *where* the object is; everything else in the scene is invisible to the feature.
#
# Our encoder is a small ViT (128x128 images, 16x16 patches, so 8x8 = 64 patch tokens, width 192, depth 6) with
# the same parameter names as MAE/MVP/timm, so the paper's MVP ViT-L loads into the same code. We pretrain it
# MAE-style on toy frames (the paper uses MVP, which is MAE pretraining on real videos) and then freeze it.
#
# **Objectives.** By the end you can turn a segmentation mask into the set of object patches, restrict a ViT's
# attention with it, show that the pooled feature ignores everything outside the object, produce masks of
# controlled error for the paper's mask-noise study, and pretrain the encoder MAE-style.
#
# **Prerequisites.** Chapter 2's demos (or the synthetic frames quick mode makes), PyTorch tensors, what
# self-attention computes (softmax(q k^T / sqrt(d)) v).
#
# **What you implement**
# 1. the patch mask from a pixel mask (3.1),
# 2. the DetPool attention mask from a patch mask (3.2),
# 3. self-attention under that mask, the step inside every ViT block where DetPool happens (3.3),
# 4. masked mean pooling (3.4),
# 5. the invariance check: scramble everything outside the object's patches, measure the feature change (3.5),
# 6. the IoU of two boxes (3.6) and 7. a box shifted to an exact IoU, for the paper's mask-noise study (3.7),
# 8. MAE's loss: masked patches only, per-patch normalised pixels (3.8).
#
# Outputs go to `data/ch03/`. With `LEGO_QUICK=1` the chapter runs in about 5 minutes on a 2-core laptop
# (most of it the short MAE pretraining).

# %%
from __future__ import annotations

import math

import numpy as np
import torch

PATCH = 16
IMAGE_SIZE = 128
GRID = IMAGE_SIZE // PATCH


# %% [markdown]
# ## 3.1 Which patches are the object?
#
# A 16x16 patch belongs to the object when at least a fraction `threshold` of its 256 pixels are on the object's
# mask. The paper only says "patches overlapping with the object"; taken literally that is `threshold = 0`
# (any pixel). We default to 0.1 (26 pixels): a stray mask pixel at an anti-aliased edge, or from a noisy
# segmenter, then does not pull a 99%-background patch into the object — and background leaking into the
# object tokens is exactly what DetPool is there to stop. Too high a threshold drops thin parts instead.
# Patches are numbered row by row (patch `n` is row `n // GRID`, column `n % GRID`), as the ViT flattens them.


# %%
def patch_mask(masks: np.ndarray, patch_size: int = PATCH, threshold: float = 0.1) -> np.ndarray:
    """bool (B, H, W) pixel masks -> bool (B, N), patches in row-major order: True for a patch holding at least
    max(1, ceil(threshold * p * p)) of the object's pixels (p = patch_size). So threshold = 0 means "any pixel
    at all", 0.1 means "a tenth of the patch", and a patch exactly at the threshold counts.
    """
    masks = np.asarray(masks, dtype=bool)
    B, H, W = masks.shape
    ### BEGIN SOLUTION Exercise 3.1: the patch mask from a pixel mask
    ## Hint: count the object pixels inside each patch and compare the count with what the threshold asks for.
    ## Code hint: reshape to (B, H/p, p, W/p, p) and sum over the two p axes to count object pixels per patch;
    ## Code hint: flatten the grid row by row to (B, N) and compare with the pixel count the threshold asks for.
    g_h, g_w = H // patch_size, W // patch_size
    counts = masks.reshape(B, g_h, patch_size, g_w, patch_size).sum(axis=(2, 4)).reshape(B, g_h * g_w)
    needed = max(1, math.ceil(threshold * patch_size * patch_size - 1e-6))
    return counts >= needed
    ### END SOLUTION


# %% [markdown]
# ## 3.2 The attention mask
#
# `torch.nn.functional.scaled_dot_product_attention` takes a boolean mask where `True` means "query row `i` may
# attend to key column `j`". The token order is `[CLS, patch_0, ..., patch_{N-1}]`. Our rule:
#
# | query \ key | CLS | object | non-object |
# |---|---|---|---|
# | CLS | yes | yes | no |
# | object | yes | yes | no |
# | non-object | no | no | yes |
#
# CLS sits on the object side, so it too depends on the object only. Non-object tokens are thrown away at the
# end, but they must attend to *something*: a row that is all `False` makes the softmax divide 0 by 0 (NaN).
# Since every token is on its own side, the diagonal is always `True` and no row is ever empty — even for an
# object that covers no patch at all.


# %%
def detpool_attention(patch_mask: np.ndarray) -> np.ndarray:
    """bool (B, N) object patches -> bool (B, 1+N, 1+N): True where query row i may attend to key column j."""
    patch_mask = np.asarray(patch_mask, dtype=bool)
    ### BEGIN SOLUTION Exercise 3.2: the DetPool attention mask from a patch mask
    ## Hint: put CLS on the object side; a token may attend to another exactly when both are on the same side.
    ## Code hint: prepend a True column for CLS (it is on the object side): side = (B, 1+N).
    ## Code hint: i may attend to j exactly when side[i] == side[j]; broadcast (B, 1+N, 1) against (B, 1, 1+N).
    side = np.concatenate([np.ones((len(patch_mask), 1), dtype=bool), patch_mask], axis=1)
    return side[:, :, None] == side[:, None, :]
    ### END SOLUTION


# %% [markdown]
# ## 3.3 Attention under the mask
#
# The mask acts inside every ViT block, in self-attention: each query row i scores every key j, q_i·k_j/√d,
# and a softmax over j weighs the values v_j. DetPool sets the scores of forbidden pairs to -inf before the
# softmax, so they get weight exactly 0: an object token's output is a mix of object (and CLS) values only,
# whatever the other tokens hold. Stack six such blocks and no information ever crosses from the background to
# the object side. `lego_min.vision.ViT` does this with `F.scaled_dot_product_attention(q, k, v, attn_mask=...)`;
# here you write the same step by hand, for one head.


# %%
def masked_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """Single-head attention: q, k, v (B, L, d); allowed bool (B, L, L), True where query i may attend to key j
    (every row has at least one True). Returns (B, L, d): softmax(q k^T / sqrt(d), masked) v."""
    ### BEGIN SOLUTION Exercise 3.3: self-attention under the DetPool mask
    ## Hint: forbidden pairs must get weight exactly zero after the softmax, whatever their scores.
    ## Code hint: scores = q @ k.transpose(-2, -1) / sqrt(d); masked_fill the forbidden pairs with -inf, not a large
    ## Code hint: negative number: -inf gives those keys a weight of exactly 0 after the softmax over the last axis.
    scores = q @ k.transpose(-2, -1) / math.sqrt(q.shape[-1])
    scores = scores.masked_fill(~allowed, float("-inf"))
    return torch.softmax(scores, dim=-1) @ v
    ### END SOLUTION


# %%
if __name__ == "__main__":
    generator = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(1, 5, 8, generator=generator) for _ in range(3))
    allowed = torch.from_numpy(detpool_attention(np.array([[True, True, False, False]])))  # CLS + 2 object patches
    out = masked_attention(q, k, v, allowed)
    v_changed = v.clone()
    v_changed[:, 3:] = 100.0  # the background tokens' values, replaced
    gap = (masked_attention(q, k, v_changed, allowed) - out)[:, :3].abs().max().item()
    print(f"object-side outputs after changing the background: max change {gap:.1e} (exactly 0: no path from them)")
    reference = torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=allowed)
    print(f"against torch's scaled_dot_product_attention: max difference {(out - reference).abs().max().item():.1e}")


# %% [markdown]
# ## 3.4 Masked mean pooling
#
# The DetPool feature is the mean of the object's output patch tokens. An object with no patch (out of view,
# fully occluded) gets the zero vector — never NaN — and the encoder reports it as not `visible`.


# %%
def masked_mean_pool(tokens: torch.Tensor, patch_mask: torch.Tensor) -> torch.Tensor:
    """tokens (B, N, D), patch_mask bool (B, N) -> (B, D) mean of the selected tokens; zeros where none is."""
    ### BEGIN SOLUTION Exercise 3.4: masked mean pooling of the object tokens
    ## Hint: an average over the selected tokens only, and a defined answer (zeros) when none is selected.
    ## Code hint: weight the tokens by the mask (as float), sum over N, divide by the count clamped to at least 1.
    weights = patch_mask.to(tokens.dtype)[..., None]
    return (tokens * weights).sum(dim=1) / weights.sum(dim=1).clamp(min=1.0)
    ### END SOLUTION


# %% [markdown]
# ## 3.5 The invariance property
#
# If the attention mask does its job, *any* change to pixels outside the object's patches leaves the DetPool
# feature unchanged (up to float rounding), because every other layer of a ViT acts on one token at a time:
# the patch embedding is a stride-16 convolution and LayerNorm normalises each token on its own. A mean-pooled
# feature, by contrast, sees the whole scene. We test it by replacing those pixels with noise.
# `encoder` is a `lego_min.vision.VisionEncoder`: `encoder(images, masks) -> (B, D)`; the object patches it uses
# come from `lego_min.vision.object_patches(masks, PATCH, encoder.patch_threshold)`.


# %%
def invariance_gap(encoder, images: np.ndarray, masks: np.ndarray, rng: np.random.Generator) -> float:
    """Largest absolute change of the encoder's feature when every pixel outside the object's patches is
    replaced by uniform noise (uint8). images (B, H, W, 3) uint8, masks (B, H, W) bool."""
    from lego_min.vision import object_patches

    patches, _ = object_patches(masks, PATCH, encoder.patch_threshold)
    patches = patches.numpy().reshape(len(images), images.shape[1] // PATCH, images.shape[2] // PATCH)
    ### BEGIN SOLUTION Exercise 3.5: check the invariance property
    ## Hint: scramble only the pixels of patches that are not the object's and compare the two features.
    ## Code hint: blow the (B, g, g) patch grid up to pixels with np.repeat along both axes (PATCH times each).
    ## Code hint: copy the images, write rng.integers(0, 256, ...) into the pixels outside, encode both under
    ## Code hint: torch.no_grad() and return the max absolute difference as a float.
    inside = np.repeat(np.repeat(patches, PATCH, axis=1), PATCH, axis=2)
    scrambled = images.copy()
    noise = rng.integers(0, 256, size=images.shape, dtype=np.uint8)
    scrambled[~inside] = noise[~inside]
    with torch.no_grad():
        before, after = encoder(images, masks), encoder(scrambled, masks)
    return float((before - after).abs().max())
    ### END SOLUTION


# %% [markdown]
# ## 3.6-3.7 Mask noise
#
# On a real robot the mask comes from a detector box fed to SAM 2, and boxes are noisy. The paper (appendix
# "Mask Noise") perturbs the ground-truth box to an IoU of 0.8 and 0.6 with the original and finds the success
# rate barely drops, "since attention masks are applied over patches, small spatial perturbations often
# result in the same set of object patches". To reproduce that we need boxes at an *exact* IoU.
#
# Shift a box of size w x h by t·(cos a · w, sin a · h). The overlap keeps a fraction
# f = (1 - t|cos a|)(1 - t|sin a|) of the area, and IoU = f / (2 - f). So f = 2·IoU / (1 + IoU), a quadratic
# in t; take its smaller root. (The library's `perturb_box_to_iou` also rescales the box and solves by
# bisection; this closed form is the pure-shift case.)


# %%
def box_iou(a, b) -> float:
    """IoU of two boxes (x0, y0, x1, y1)."""
    ### BEGIN SOLUTION Exercise 3.6: the IoU of two boxes
    ## Hint: the intersection is a box too, possibly empty; IoU is its area over the area of the union.
    ## Code hint: the intersection's width is max(0, min(right edges) - max(left edges)); same for the height.
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0
    ### END SOLUTION


def shift_box_to_iou(box, iou: float, angle: float) -> np.ndarray:
    """The box shifted in direction `angle` (radians, scaled by the box size) so that its IoU with `box` is `iou`."""
    x0, y0, x1, y1 = (float(v) for v in box)
    w, h = x1 - x0, y1 - y0
    c, s = abs(math.cos(angle)), abs(math.sin(angle))
    ### BEGIN SOLUTION Exercise 3.7: shift a box to an exact IoU
    ## Hint: a shift keeps a known fraction of the area; from IoU = f / (2 - f) solve for the shift length.
    ## Code hint: f = 2 iou / (1 + iou); solve c*s*t^2 - (c + s)*t + (1 - f) = 0 for its smaller root
    ## Code hint: (if c*s is ~0 the equation is linear: t = (1 - f) / (c + s)), then move the box by
    ## Code hint: (t cos(angle) w, t sin(angle) h) -- with the signs of cos and sin.
    f = 2 * iou / (1 + iou)
    if c * s < 1e-12:
        t = (1 - f) / (c + s)
    else:
        t = ((c + s) - math.sqrt((c + s) ** 2 - 4 * c * s * (1 - f))) / (2 * c * s)
    dx, dy = t * math.cos(angle) * w, t * math.sin(angle) * h
    return np.array([x0 + dx, y0 + dy, x1 + dx, y1 + dy])
    ### END SOLUTION


# %% [markdown]
# ## 3.8 The MAE loss
#
# MAE (and MVP) hide 75% of the patches, encode the visible 25%, and let a small decoder predict the pixels of
# the hidden ones. Two details matter: the loss counts *only the masked patches* (predicting visible ones is
# copying), and each target patch is standardised by its own mean and variance (`norm_pix_loss`), which makes
# the encoder learn edges and shapes rather than average colour.


# %%
def mae_loss(pred: torch.Tensor, patches: torch.Tensor, masked: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """pred, patches (B, N, P) (P = p*p*3 pixel values per patch), masked bool (B, N) -> scalar loss.

    Target: each patch minus its mean, divided by sqrt(its variance + eps) (torch's unbiased var, over P).
    Loss: mean over the masked patches of the per-patch mean squared error.
    """
    ### BEGIN SOLUTION Exercise 3.8: MAE's loss on masked patches with per-patch normalised pixels
    ## Hint: the loss counts only the patches the encoder did not see, each normalised by its own mean and variance.
    ## Code hint: mean and var over the last axis with keepdim=True; the per-patch MSE is a mean over P;
    ## Code hint: then sum it over masked patches only and divide by how many there are.
    mean = patches.mean(dim=-1, keepdim=True)
    var = patches.var(dim=-1, keepdim=True)
    target = (patches - mean) / (var + eps) ** 0.5
    per_patch = ((pred - target) ** 2).mean(dim=-1)
    weights = masked.to(per_patch.dtype)
    return (per_patch * weights).sum() / weights.sum()
    ### END SOLUTION


# %% [markdown]
# ## Helpers for the pictures (not exercises)


# %%
def render_scenes(toy_seeds, ycb_ids, placements: int, seed: int = 0) -> list[dict]:
    """Left-camera views of toys and YCB objects in the ManiSkill scene: dicts name, group, rgb, mask.

    Returns [] when the simulator cannot render here; the caller then uses synthetic images.
    """
    try:
        from lego_min.rendering import configure_vulkan

        configure_vulkan()
        from lego_min.sim import ObjectSpec, SceneConfig, make_env, observe
        from lego_min.toys import sample_toy
    except Exception as error:  # noqa: BLE001 -- any missing piece means "no renders", not a crash
        print(f"(no simulator renders: {error})")
        return []
    objects = [("toy", f"toy {s}", lambda s=s: ObjectSpec.toy(sample_toy(s))) for s in toy_seeds]
    objects += [("ycb", i, lambda i=i: ObjectSpec.ycb(i)) for i in ycb_ids]
    scenes = []
    try:
        for group, name, spec in objects:
            env = make_env(spec(), SceneConfig(image_size=IMAGE_SIZE, cameras=("left",)))
            for k in range(placements):
                env.reset(seed=seed + k)
                obs = observe(env)
                scenes.append({"name": name, "group": group, "rgb": obs.rgb["left"], "mask": obs.mask["left"]})
            env.close()
    except Exception as error:  # noqa: BLE001
        print(f"(simulator rendering failed: {error}); using synthetic images")
        return []
    return scenes


def synthetic_scenes(n_objects: int, placements: int) -> list[dict]:
    """Fallback: cartoon scenes from lego_min.vision.synthetic; one 'object' = one seed, moved by re-drawing."""
    from lego_min.vision.synthetic import synthetic_scene

    scenes = []
    for o in range(n_objects):
        for k in range(placements):
            rgb, mask = synthetic_scene(1000 * o + k)
            scenes.append({"name": f"synthetic {o}", "group": "toy" if o % 2 == 0 else "ycb", "rgb": rgb,
                           "mask": mask})
    return scenes


def find_demo_dataset():
    """A rendered demo dataset under data/ (a folder with observations_128.h5), or None."""
    from lego_min.paths import data_dir

    hits = sorted(data_dir().glob(f"**/observations_{IMAGE_SIZE}.h5"))
    return hits[0].parent if hits else None


def overlay_patches(ax, rgb, mask, patches, title):
    """Image with the mask tinted and the selected patches outlined."""
    import matplotlib.patches as mpatches

    tinted = rgb.astype(float) / 255
    tinted[mask] = 0.5 * tinted[mask] + 0.5 * np.array([0.1, 1.0, 0.1])
    ax.imshow(tinted)
    for n in np.flatnonzero(patches):
        r, c = divmod(int(n), GRID)
        ax.add_patch(mpatches.Rectangle((c * PATCH - 0.5, r * PATCH - 0.5), PATCH, PATCH, fill=False,
                                        edgecolor="yellow", lw=1.5))
    ax.set_xticks(np.arange(0, IMAGE_SIZE + 1, PATCH) - 0.5, labels=[])
    ax.set_yticks(np.arange(0, IMAGE_SIZE + 1, PATCH) - 0.5, labels=[])
    ax.grid(color="white", lw=0.4, alpha=0.6)
    ax.set_title(title, fontsize=9)


# %%
if __name__ == "__main__":
    import json
    import time

    from lego_min.course.figures import pyplot, show  # PNG files always; inline too in a notebook

    plt = pyplot()
    from lego_min import vision
    from lego_min.paths import data_dir, quick_mode

    QUICK = quick_mode()
    OUT = data_dir() / "ch03"
    OUT.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    print(f"quick mode: {QUICK}; outputs in {OUT}")

# %% [markdown]
# ## Scenes: toys and YCB objects on the table
#
# A few toys and a few of the 16 YCB evaluation objects, each at several random placements, seen by the left
# tabletop camera with the simulator's ground-truth mask of the target.

# %%
if __name__ == "__main__":
    toy_seeds = [0, 1, 2] if QUICK else [0, 1, 2, 3, 4]
    ycb_ids = ["003_cracker_box", "011_banana", "056_tennis_ball"]
    if not QUICK:
        ycb_ids += ["006_mustard_bottle", "048_hammer"]
    placements = 2 if QUICK else 4
    scenes = render_scenes(toy_seeds, ycb_ids, placements)
    if not scenes:
        scenes = synthetic_scenes(len(toy_seeds) + len(ycb_ids), placements)
    images = np.stack([s["rgb"] for s in scenes])
    masks = np.stack([s["mask"] for s in scenes])
    print(f"{len(scenes)} scenes in {time.perf_counter() - started:.0f} s; mask pixels per scene: {masks.reshape(len(masks), -1).sum(1).tolist()}")

# %% [markdown]
# ## The patch grid at three thresholds
#
# Yellow squares are object patches. Compare your `patch_mask` with the library's `patch_mask_from_pixels`.

# %%
if __name__ == "__main__":
    example = int(np.argmax(masks.reshape(len(masks), -1).sum(1)))
    rgb0, mask0 = images[example], masks[example]
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
    axes[0].imshow(rgb0)
    axes[0].set_title(scenes[example]["name"], fontsize=9)
    axes[0].axis("off")
    for ax, threshold in zip(axes[1:], (0.0, 0.1, 0.5)):
        mine = patch_mask(mask0[None], PATCH, threshold)[0]
        reference = vision.patch_mask_from_pixels(mask0[None], PATCH, threshold)[0].numpy()
        assert np.array_equal(mine, reference), "patch_mask disagrees with lego_min.vision.patch_mask_from_pixels"
        overlay_patches(ax, rgb0, mask0, mine, f"threshold {threshold}: {mine.sum()} patches")
    fig.tight_layout()
    show(fig, OUT / "patch_grid.png")

# %% [markdown]
# ## The attention mask
#
# 65 x 65 for 64 patches plus CLS. Rows are queries. The object block (with CLS) and the background block never
# mix; your mask must equal the one `lego_min.vision.detpool_attention_mask` hands to the ViT.

# %%
if __name__ == "__main__":
    patches0 = patch_mask(mask0[None], PATCH, vision.DEFAULT_PATCH_THRESHOLD)
    allowed = detpool_attention(patches0)[0]
    reference = vision.detpool_attention_mask(torch.from_numpy(patches0))[0, 0].numpy()
    assert np.array_equal(allowed, reference), "detpool_attention disagrees with the library"
    assert allowed.any(axis=1).all(), "a fully masked row would make attention NaN"
    order = np.concatenate([[0], 1 + np.flatnonzero(patches0[0]), 1 + np.flatnonzero(~patches0[0])])
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.2))
    axes[0].imshow(allowed, cmap="gray_r", interpolation="nearest")
    axes[0].set_title("token order: CLS, patch 0..63 (black: may attend)")
    axes[1].imshow(allowed[np.ix_(order, order)], cmap="gray_r", interpolation="nearest")
    axes[1].set_title(f"sorted: CLS, {patches0.sum()} object, {(~patches0).sum()} other")
    for ax in axes:
        ax.set_xlabel("key")
        ax.set_ylabel("query")
    fig.tight_layout()
    show(fig, OUT / "attention_mask.png")

# %% [markdown]
# ## An encoder: MAE pretraining on toy frames
#
# If `lego-min pretrain` (or the pipeline) has already written an encoder under `data/`, we use it. Otherwise we pretrain a
# small one here: on the rendered demo frames if there are any under `data/`, else on synthetic table-top
# scenes (a stand-in; the pipeline pretrains on the real demos). The figure shows, per row: the frame, the 25%
# of patches the encoder sees, the decoder's guess for the hidden 75%, and the guess with visible patches pasted
# back. (Each reconstructed patch is shown with the true patch's mean and variance, because the loss is on
# normalised pixels — the same convention as MAE's own figures.)

# %%
if __name__ == "__main__":
    # `lego-min pretrain` writes data/encoder; the pipeline writes data/runs/<profile>/encoder
    candidates = [data_dir() / "encoder"] + [data_dir() / "runs" / p / "encoder" for p in ("course", "quick")]
    existing = [c for c in candidates if (c / "config.json").exists()]
    if existing:
        encoder_dir = existing[0]
        print(f"using the pretrained encoder in {encoder_dir}")
    else:
        demos = find_demo_dataset()
        config = vision.PretrainConfig(data=str(demos) if demos else "synthetic", out=str(OUT / "encoder"),
                                       steps=60 if QUICK else 1500, batch_size=16 if QUICK else 32,
                                       warmup_steps=10 if QUICK else 100, synthetic_frames=256 if QUICK else 3000,
                                       max_frames=2000 if QUICK else 20000)
        print(f"pretraining on {config.data} for {config.steps} steps")
        encoder_dir = vision.pretrain(config)
    vit, report = vision.load_encoder(encoder_dir, image_size=IMAGE_SIZE)
    print(f"encoder ready at {time.perf_counter() - started:.0f} s:", vit.config, "|", report.summary())
    if (encoder_dir / "reconstruction.png").exists():
        fig = plt.figure(figsize=(8, 8))
        plt.imshow(plt.imread(encoder_dir / "reconstruction.png"))
        plt.axis("off")
        show(fig)

# %% [markdown]
# ### Your MAE loss against the library's
#
# The library's `MaskedAutoencoder` returns its loss with the prediction and the masked set; your `mae_loss`
# must give the same number.

# %%
if __name__ == "__main__":
    from lego_min.vision.mae import MaskedAutoencoder, patchify

    mae = MaskedAutoencoder(vit).eval()
    pixels = vision.preprocess_images(images[:4])
    with torch.no_grad():
        library_loss, pred, hidden = mae(pixels, 0.75, torch.Generator().manual_seed(0))
    mine = mae_loss(pred, patchify(pixels, PATCH), hidden)
    print(f"MAE loss (fresh decoder): library {library_loss:.5f}, yours {mine:.5f}")
    assert torch.allclose(mine, library_loss, atol=1e-5)

# %% [markdown]
# ## Invariance: DetPool ignores the scene, the baselines do not
#
# Scramble everything outside the object's patches and measure how much each pooling's feature moves. DetPool
# should move by float rounding only (~1e-6); mean, CLS and attention pooling move a lot.

# %%
if __name__ == "__main__":
    gaps = {}
    for pooling in vision.POOLINGS:
        encoder = vision.VisionEncoder(vit, pooling).eval()
        gaps[pooling] = invariance_gap(encoder, images, masks, np.random.default_rng(1))
        print(f"{pooling:8s} max feature change {gaps[pooling]:.2e}")
    assert gaps["detpool"] < 1e-4 < gaps["mean"], "DetPool must be invariant, mean pooling must not"
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.bar(list(gaps), [max(v, 1e-9) for v in gaps.values()], color=["tab:green", "tab:gray", "tab:gray", "tab:gray"])
    ax.set_yscale("log")
    ax.set_ylabel("max |feature change|")
    ax.set_title("scrambling pixels outside the object's patches")
    fig.tight_layout()
    show(fig, OUT / "invariance.png")

# %% [markdown]
# ## Mask noise: boxes at IoU 1.0, 0.8, 0.6
#
# As in the paper's study, the mask comes from a box: the box of each ground-truth mask, shifted to the target
# IoU with your `shift_box_to_iou` (random direction), its region taken as the mask. (The paper feeds the box
# to SAM 2; `lego_min.vision.NoisyBoxMask(refine="grabcut")` refines it with GrabCut instead.) We compare the
# object patches and the DetPool feature with those of the unshifted box (IoU 1.0): patch-level pooling is
# forgiving, so most selected patches stay the same.

# %%
if __name__ == "__main__":
    detpool = vision.VisionEncoder(vit, "detpool").eval()
    boxes = [vision.box_from_mask(m) for m in masks]
    visible = [i for i, b in enumerate(boxes) if b is not None]
    noise_rows, example_masks = [], {}
    for iou in (1.0, 0.8, 0.6):
        noisy = masks.copy()
        for i in visible:
            shifted = shift_box_to_iou(boxes[i], iou, rng.uniform(0, 2 * math.pi))
            assert abs(box_iou(boxes[i], shifted) - iou) < 1e-6, "shift_box_to_iou missed the target IoU"
            noisy[i] = vision.box_to_mask(shifted, *masks.shape[1:])
        with torch.no_grad():
            features = detpool(images[visible], noisy[visible])
        patches = patch_mask(noisy[visible])
        if iou == 1.0:
            clean_features, clean_patches = features, patches
        same = (patches & clean_patches).sum(1) / np.maximum(1, (patches | clean_patches).sum(1))
        cosine = torch.nn.functional.cosine_similarity(features, clean_features, dim=1).mean().item()
        noise_rows.append({"iou": iou, "patch_set_iou": float(same.mean()), "feature_cosine": cosine})
        example_masks[iou] = noisy[example]
        print(f"box IoU {iou:.1f}: object patches' IoU with the clean box's {same.mean():.2f}, "
              f"DetPool feature cosine {cosine:.3f}")
    fig, axes = plt.subplots(1, 3, figsize=(9, 3.2))
    for ax, (iou, noisy_mask) in zip(axes, example_masks.items()):
        overlay_patches(ax, rgb0, noisy_mask, patch_mask(noisy_mask[None])[0], f"box IoU {iou}")
    fig.tight_layout()
    show(fig, OUT / "mask_noise.png")

# %% [markdown]
# ## Object features in 2-D
#
# DetPool features of every scene, projected on their first two principal components, coloured by object.
# With DetPool the views of one object should sit together whatever else is in the frame; mean pooling also
# encodes the robot and table, so its clusters are driven by the scene. (With the small quick-mode encoder
# the structure is weaker.)

# %%
if __name__ == "__main__":

    def pca_2d(x: np.ndarray) -> np.ndarray:
        x = x - x.mean(axis=0)
        _, _, vt = np.linalg.svd(x, full_matrices=False)
        return x @ vt[:2].T

    names = [s["name"] for s in scenes]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, pooling in zip(axes, ("detpool", "mean")):
        with torch.no_grad():
            feats = vision.VisionEncoder(vit, pooling).eval()(images, masks).numpy()
        xy = pca_2d(feats)
        for k, name in enumerate(dict.fromkeys(names)):
            idx = [i for i, n in enumerate(names) if n == name]
            marker = "o" if scenes[idx[0]]["group"] == "toy" else "^"
            ax.scatter(xy[idx, 0], xy[idx, 1], marker=marker, s=40, label=name, color=plt.cm.tab10(k % 10))
        ax.set_title(f"{pooling} features (PCA); o toys, ^ YCB")
    axes[1].legend(fontsize=7, loc="best")
    fig.tight_layout()
    show(fig, OUT / "feature_pca.png")

# %% [markdown]
# ## Summary
#
# * DetPool = a boolean attention mask (object side vs the rest) + masked mean pooling; its feature is
#   provably blind to pixels outside the object's patches, which is what the paper credits for zero-shot
#   transfer from toys to YCB objects.
# * Objects covering no patch give a zero feature with `visible=False`; no attention row is ever empty.
# * The frozen encoder's features are computed once per pooling by `lego-min features` and cached beside the
#   dataset for chapter 4.

# %%
if __name__ == "__main__":
    summary = {"scenes": len(scenes), "invariance_gap": gaps, "mask_noise": noise_rows,
               "encoder": str(encoder_dir), "seconds": round(time.perf_counter() - started, 1)}
    (OUT / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))

# %% [markdown]
# ## Questions
#
# Answer each in a few sentences after *Your answer:* (in a notebook, double-click this cell to edit it).
# The reference answers are in `solutions/`.
#
# **Q1.** Both DetPool and mean pooling average output tokens. Why does DetPool ignore a distractor next to the
# target while mean pooling does not?
#
# ### BEGIN ANSWER
# In DetPool the mask acts inside every attention layer: object tokens (and CLS) never attend to non-object
# tokens, so after any number of layers their outputs depend only on the object's pixels, and the feature averages
# only them. Mean pooling averages every output token, and each of those attended to the whole scene in every
# layer, distractor included. The invariance check (3.5) measures exactly this: scrambling everything outside the
# object changes the DetPool feature by float rounding only.
# ### END ANSWER
#
# **Q2.** What would change if CLS were put on the non-object side of the mask?
#
# ### BEGIN ANSWER
# The DetPool feature itself (the mean of the object's patch tokens) would keep its invariance, but object tokens
# could no longer read CLS, and CLS would summarise the background instead of the object. CLS pooling under the
# mask would then describe the scene around the target, the opposite of what we want from it.
# ### END ANSWER
#
# **Q3.** The paper perturbs the target's box down to an IoU of 0.6 and sees the success rate barely drop. Why can
# a mask that wrong give nearly the same feature?
#
# ### BEGIN ANSWER
# The mask is used at patch granularity: a 16 x 16 patch is the object's when enough of its pixels are. A shifted
# box changes only the patches along the object's border, and often not even those, so most object tokens are the
# same; the feature is a mean over many of them. Section 'Mask noise' measures the feature change per IoU.
# ### END ANSWER
#
# **Going further.** Pool with a threshold of 0 and of 0.5 and repeat the invariance check on toys beside a
# distractor; put CLS on the non-object side and measure the CLS feature's invariance; pretrain the MAE ten times
# longer and compare the linear probe of the object's position (`benchmarks/ladder_probe.py`).
