# %% [markdown]
# # Chapter 6 — Scaling studies: what makes toy training generalise
#
# Half of the paper is its studies. With DetPool fixed, it asks what the toys and the demos have to be like for a
# policy trained on them to grasp YCB objects: more demos or more distinct toys (its scaling figure), which
# primitives matter (removing the sphere hurts most), how complex a toy should be (two primitives are the most
# useful), and how robust the policy is to dim light, clutter and a sloppy segmentation mask (its robustness
# tables: 56.6 % at full light, 55.0 % at 40 %, 53.2 % with masks of 60 % IoU, all at 250 demos). And it asks
# whether success depends on how much a test object looks like some training toy; it finds that it does not.
#
# A study is only as good as its comparison. Every cell of a study is a policy (or an evaluation setting) measured
# on the same trials as the others, so two cells are compared **trial by trial**, with an interval on the
# difference, and a trend over many cells is read with a curve fitted through them, not from two points. This
# chapter builds those tools, then reads the studies this kit has run (`lego-min study NAME`, committed under
# `results/studies/`) beside the paper's numbers, and says where they agree and where they cannot be told apart.
#
# **Objectives.** By the end you can cut nested training subsets by toy and demo count, measure how far a test
# object's shape is from the closest toy (the Chamfer distance) and whether that predicts success (a rank
# correlation), fit a saturating scaling curve and read what it predicts, and compare two cells of a study with
# a paired bootstrap interval.
#
# **Prerequisites.** Chapter 5 (Wilson intervals, paired trials, the evaluation protocol); numpy.
#
# **What you implement**
# 1. nested subsets of a demo collection by toy and demo count (6.1),
# 2. the Chamfer distance between two point clouds (6.2),
# 3. Spearman's rank correlation, ties included (6.3),
# 4. a saturating scaling curve fitted by least squares (6.4),
# 5. a paired bootstrap interval on the difference of two cells (6.5).
#
# The chapter trains nothing: it reads the committed results (seconds), and with `LEGO_QUICK=1` it is the same.
# Outputs go to `data/ch06/`.

# %%
from __future__ import annotations

import json

import numpy as np

from lego_min.paper import PAPER_DEMOS, PAPER_SIM_TABLE


# %% [markdown]
# ## 6.1 Nested subsets: one collection, many dataset sizes
#
# The paper's scaling figure trains on 250 to 2,500 demos. Collecting a new set for every size would cost hours
# per cell and, worse, change two things at once: the size *and* which toys and placements happen to be in it.
# A scaling study cuts **nested** subsets out of one collection instead: the 10-toy subset lies inside the 50-toy
# one, and 1 demo per toy inside 2 per toy, so a larger cell only *adds* data and the difference between two cells
# is the added data alone. Two rules make that true: the toys are taken in one fixed (seeded) order, the first
# `n_toys` of it; and each toy's demos by their `demo_index`, the first `demos_per_toy` of them
# (`lego_min.sim.dataset.DemoDataset.subset` cuts the demos the same way).


# %%
def nested_subset(records: list[dict], n_toys: int, demos_per_toy: int, seed: int = 0) -> list[dict]:
    """The demos of the first `n_toys` toys of a seeded order, the first `demos_per_toy` of each by demo_index.

    records: dicts with "toy_id" and "demo_index" (trajectories.json's episodes). The toy order is a permutation,
    drawn with np.random.default_rng(seed), of the sorted distinct toy ids; the result keeps the records' own
    order. Raises ValueError when there are fewer toys than `n_toys` or either count is below 1.
    """
    ### BEGIN SOLUTION Exercise 6.1: nested subsets by toy and demo count
    ## Hint: fix one order of the toys from the seed alone; a subset is then a prefix of it, so subsets nest.
    ## Code hint: toys = sorted({r["toy_id"] for r in records}); order = [toys[i] for i in rng.permutation(len(toys))]
    ## Code hint: per chosen toy, keep the demo_index values that are among its `demos_per_toy` smallest.
    if n_toys < 1 or demos_per_toy < 1:
        raise ValueError(f"n_toys and demos_per_toy must be at least 1, got {n_toys} and {demos_per_toy}")
    toys = sorted({r["toy_id"] for r in records})
    if n_toys > len(toys):
        raise ValueError(f"asked for {n_toys} toys, the collection has {len(toys)}")
    order = [toys[i] for i in np.random.default_rng(seed).permutation(len(toys))]
    chosen = set(order[:n_toys])
    indices: dict[str, list[int]] = {}
    for r in records:
        if r["toy_id"] in chosen:
            indices.setdefault(r["toy_id"], []).append(r["demo_index"])
    keep = {toy: set(sorted(ix)[:demos_per_toy]) for toy, ix in indices.items()}
    return [r for r in records if r["toy_id"] in chosen and r["demo_index"] in keep[r["toy_id"]]]
    ### END SOLUTION


# %% [markdown]
# ## 6.2 How far is a shape from the toys? The Chamfer distance
#
# The paper's similarity study asks whether an object that resembles a training toy is grasped more often. It
# needs a distance between shapes: sample points on both surfaces and average how far each point is from the
# closest point of the other cloud, both ways,
#
# $$ CD(A, B) = \tfrac12 \Big( \tfrac{1}{|A|}\sum_{a \in A} \min_{b \in B} \lVert a-b \rVert
#   + \tfrac{1}{|B|}\sum_{b \in B} \min_{a \in A} \lVert a-b \rVert \Big). $$
#
# Before that, both clouds are normalised (centred, unit RMS radius, turned into their principal axes:
# `normalise_points` below, given), so that a soup can and a toy cylinder of another size still count as alike:
# the question is the *shape*. One direction alone is not a distance: a small cloud inside a large one is close
# to it one way and far the other.


# %%
def normalise_points(points: np.ndarray) -> np.ndarray:
    """Centred on the centroid, unit RMS radius, rotated into the principal axes (largest variance first)."""
    points = np.asarray(points, np.float64)
    points = points - points.mean(axis=0)
    points = points / np.sqrt((points**2).sum(axis=1).mean())
    _, _, axes = np.linalg.svd(points, full_matrices=False)
    if np.linalg.det(axes) < 0:  # a rotation, not a mirror
        axes[2] *= -1
    return points @ axes.T


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """The symmetric Chamfer distance between point clouds a (N, 3) and b (M, 3): the mean distance from each
    point to the closest point of the other cloud, averaged over the two directions (plain distances, not squared)."""
    ### BEGIN SOLUTION Exercise 6.2: the Chamfer distance between two point clouds
    ## Hint: all N x M pairwise distances, then the minimum along each axis gives both directions at once.
    ## Code hint: d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)   # (N, M)
    ## Code hint: return 0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean())
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return float(0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean()))
    ### END SOLUTION


# %% [markdown]
# ## 6.3 Does the distance predict success? Spearman's rank correlation
#
# With 16 objects, each a success rate out of 16 trials, a straight-line (Pearson) correlation is at the mercy
# of one odd object. Spearman's rho asks only whether the *order* agrees: replace each value by its rank (1 for
# the smallest) and take the Pearson correlation of the ranks. Success rates tie often (three objects at 2/16),
# and tied values share the mean of the ranks they occupy: 0.1, 0.5, 0.5, 0.9 rank as 1, 2.5, 2.5, 4.


# %%
def spearman_rho(x, y) -> float:
    """Spearman's rank correlation of two equal-length sequences, ties given their average rank.
    Raises ValueError for fewer than 2 values or sequences of different lengths."""
    ### BEGIN SOLUTION Exercise 6.3: Spearman's rank correlation with ties
    ## Hint: rank each sequence (ties share the mean of their ranks), then the Pearson correlation of the ranks.
    ## Code hint: order = np.argsort(v, kind="stable"); ranks[order] = np.arange(1, n + 1); then average within ties
    ## Code hint: with np.unique(v, return_inverse=True), the mean rank of each tie group is a np.bincount away.
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.shape != y.shape or x.ndim != 1 or len(x) < 2:
        raise ValueError(f"need two sequences of the same length >= 2, got shapes {x.shape} and {y.shape}")

    def ranks(v):
        r = np.empty(len(v))
        r[np.argsort(v, kind="stable")] = np.arange(1, len(v) + 1)
        _, group = np.unique(v, return_inverse=True)
        return (np.bincount(group, weights=r) / np.bincount(group))[group]

    rx, ry = ranks(x) - ranks(x).mean(), ranks(y) - ranks(y).mean()
    return float((rx * ry).sum() / np.sqrt((rx**2).sum() * (ry**2).sum()))
    ### END SOLUTION


# %% [markdown]
# ## 6.4 A scaling curve: how much would more demos buy?
#
# The paper's DetPool column rises from 56.6 % at 250 demos to 80.0 % at 2,500, each step buying less. A curve
# that saturates describes it: $s(n) = s_\infty - b\,n^{-\alpha}$, the success a very large dataset would reach
# ($s_\infty$) minus a gap that shrinks as a power of the data. For a fixed $\alpha$ the model is linear in
# $s_\infty$ and $b$ (regress $s$ on $n^{-\alpha}$), so the least-squares fit is: for each $\alpha$ on a grid,
# solve the linear problem, and keep the $\alpha$ with the smallest squared error. Read a fitted curve with care:
# $s_\infty$ extrapolates beyond the data, and three points (what a CPU study has) fix it only loosely.


# %%
def fit_saturating_curve(n, success, alphas=np.linspace(0.05, 2.0, 391)) -> tuple[float, float, float]:
    """Least-squares fit of success = s_inf - b * n**(-alpha) over the grid `alphas`; returns (s_inf, b, alpha).
    Needs at least 3 points with distinct n > 0 (ValueError otherwise)."""
    ### BEGIN SOLUTION Exercise 6.4: a saturating scaling curve by least squares
    ## Hint: for one alpha, s = s_inf - b * x with x = n**-alpha is a straight line in x: fit it, keep the best alpha.
    ## Code hint: A = np.stack([np.ones_like(x), -x], axis=1); coef, *_ = np.linalg.lstsq(A, s, rcond=None)
    ## Code hint: the squared error of that alpha is ((A @ coef - s) ** 2).sum(); keep the alpha that minimises it.
    n, s = np.asarray(n, np.float64), np.asarray(success, np.float64)
    if n.shape != s.shape or len(np.unique(n)) < 3 or (n <= 0).any():
        raise ValueError("need at least 3 points with distinct, positive n and one success value each")
    best = None
    for alpha in alphas:
        x = n ** -float(alpha)
        A = np.stack([np.ones_like(x), -x], axis=1)
        coef, *_ = np.linalg.lstsq(A, s, rcond=None)
        error = float(((A @ coef - s) ** 2).sum())
        if best is None or error < best[0]:
            best = (error, float(coef[0]), float(coef[1]), float(alpha))
    return best[1], best[2], best[3]
    ### END SOLUTION


def saturating_curve(n, s_inf: float, b: float, alpha: float) -> np.ndarray:
    return s_inf - b * np.asarray(n, np.float64) ** -alpha


# %% [markdown]
# ## 6.5 Two cells, the same trials: a paired bootstrap
#
# Chapter 5 compared two poolings trial by trial. A study compares many pairs of cells, and the question each
# time is "how large is the difference, and how sure are we?". The bootstrap answers it without a formula: the
# trials are what we sampled, so resample them (with replacement, the same trial for both cells, which keeps
# the pairing) many times, and read the spread of the mean difference. The 2.5th and 97.5th percentiles of the
# resampled differences give a 95 % interval. A cell that is "better" by 6 points with an interval from -8 to
# +20 is not better yet.


# %%
def paired_bootstrap(a: dict, b: dict, n_resamples: int = 10000, seed: int = 0) -> tuple[float, float, float]:
    """a, b: {trial id: success (bool)}. Over the trials both hold: (mean of a - b in points, 95 % percentile
    interval low, high) from `n_resamples` resamples of the shared trials with replacement (np.random.default_rng(seed)).
    Raises ValueError when the two share no trial."""
    ### BEGIN SOLUTION Exercise 6.5: a paired bootstrap interval on the difference of two cells
    ## Hint: one difference per shared trial (+1, 0 or -1); resample those differences, not the two cells apart.
    ## Code hint: keys = sorted(a.keys() & b.keys()); diff = np.array([float(a[k]) - float(b[k]) for k in keys])
    ## Code hint: idx = rng.integers(0, len(diff), size=(n_resamples, len(diff))); boot = diff[idx].mean(axis=1)
    keys = sorted(a.keys() & b.keys())
    if not keys:
        raise ValueError("the two cells share no trial: compare cells evaluated on the same trials")
    diff = np.array([float(a[k]) - float(b[k]) for k in keys])
    rng = np.random.default_rng(seed)
    boot = diff[rng.integers(0, len(diff), size=(n_resamples, len(diff)))].mean(axis=1)
    low, high = np.percentile(boot, [2.5, 97.5])
    return 100 * float(diff.mean()), 100 * float(low), 100 * float(high)
    ### END SOLUTION


# %% [markdown]
# ## Check your functions on hand cases

# %%
if __name__ == "__main__":
    records = [{"toy_id": f"toy_{t}", "demo_index": d} for t in range(5) for d in range(3)]
    small, large = nested_subset(records, 2, 1), nested_subset(records, 4, 2)
    print(f"nested subsets: {len(small)} and {len(large)} demos; the small one inside the large: "
          f"{all(r in large for r in small)}")
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    print(f"Chamfer distance of a cube's corners to themselves {chamfer_distance(cube, cube):.3f}, "
          f"to the same cube moved by 0.5 along x {chamfer_distance(cube, cube + [0.5, 0, 0]):.3f}")
    print(f"Spearman rho of 1, 2, 3, 4 and 10, 20, 20, 40: {spearman_rho([1, 2, 3, 4], [10, 20, 20, 40]):.3f}")
    s_inf, b, alpha = fit_saturating_curve(PAPER_DEMOS, PAPER_SIM_TABLE["detpool"])
    print(f"the paper's DetPool column: s(n) = {s_inf:.1f} - {b:.1f} n^-{alpha:.2f}; at 5,000 demos "
          f"{saturating_curve(5000, s_inf, b, alpha):.1f} %")
    diff, low, high = paired_bootstrap({i: i < 30 for i in range(48)}, {i: i < 24 for i in range(48)})
    print(f"30/48 against 24/48, the second's successes a subset of the first's: {diff:+.1f} points ({low:+.1f} to {high:+.1f})")

# %% [markdown]
# ## The data scaling this kit measured: demos and toys at CPU scale
#
# The training studies of `lego-min study` wait for a policy that grasps (see the end of this chapter), but
# chapter 5's ladder already trained DetPool and the oracle on three nested demo counts of the course toys (one,
# two and four demos per toy: 250, 500 and 1,000 demos; the 1,000 a new collection of the same 243 toys), and on
# 500 demos of 483 toys instead of 243 (one demo each), all 10 epochs, each evaluated on the 48 validation toys.
# Those are the first cells of the paper's toys x demos grid. Every file read here is in `results/ladder/` with
# the command that made it.

# %%
if __name__ == "__main__":
    from lego_min.paths import REPO_ROOT, data_dir

    out_dir = data_dir() / "ch06"
    out_dir.mkdir(parents=True, exist_ok=True)
    results = REPO_ROOT / "results"

    def trials_of(path) -> dict:
        """{trial: success} of a ladder rung file or a validation-toy eval_info.json (one trial per toy)."""
        data = json.loads((results / path).read_text())
        if "per_trial_success" in data:
            return {k: bool(v) for k, v in data["per_trial_success"].items()}
        return {str(e["object_id"]): bool(e["success"]) for e in data["per_episode"]}

    from lego_min.policy.stats import wilson_interval

    # (policy, unique toys, demos) -> the cell's file; 500 demos of 243 toys is the course run the ladder used
    cells = {
        ("DetPool", 243, 250): "ladder/detpool-c16-best-half.json",
        ("DetPool", 243, 500): "course-paper/eval-val/detpool/eval_info.json",  # the course run before issue 39
        ("DetPool", 243, 1000): "ladder/detpool-c16-demos4.json",
        ("DetPool", 483, 500): "ladder/detpool-c16-toys500.json",
        ("oracle", 243, 250): "ladder/oracle-c16-best-half.json",
        ("oracle", 243, 500): "ladder/oracle-c16-best.json",
        ("oracle", 483, 500): "ladder/oracle-c16-toys500.json",
    }
    outcomes = {cell: trials_of(path) for cell, path in cells.items() if (results / path).exists()}
    print("| policy | unique toys | demos | validation toys | 95 % CI |")
    print("|---|---:|---:|---:|---:|")
    for (policy, toys, demos), trials in outcomes.items():
        wins, n = sum(trials.values()), len(trials)
        lo, hi = wilson_interval(wins, n)
        print(f"| {policy} | {toys} | {demos} | {wins}/{n} ({100 * wins / n:.1f} %) | {100 * lo:.0f}-{100 * hi:.0f} |")
    for policy in ("DetPool", "oracle"):
        for bigger, smaller, what in (((243, 500), (243, 250), "twice the demos (250 -> 500)"),
                                      ((243, 1000), (243, 500), "twice again (500 -> 1,000)"),
                                      ((483, 500), (243, 500), "the same 500 demos from twice the toys")):
            a, b = outcomes.get((policy, *bigger)), outcomes.get((policy, *smaller))
            if a and b:
                diff, low, high = paired_bootstrap(a, b)
                print(f"{policy}, {what}: {diff:+.1f} points, 95 % CI {low:+.1f} to {high:+.1f}")

# %% [markdown]
# Read against the paper: its DetPool gains 11.5 points from 250 to 500 demos and 3.0 more from 500 to 1,000,
# and finds demos matter more than toys. At CPU scale the first doubling of the demos is the one change on the
# whole ladder whose interval clears zero for DetPool; the second doubling and twice the toys are inside the
# noise of 48 trials. The direction agrees with the paper; the level (a third of the toys grasped, where the
# paper's policy grasps over half of the YCB objects) does not.
#
# Next, the paper's curve with the fit of 6.4, and what three CPU points can and cannot say about theirs.

# %%
if __name__ == "__main__":
    from lego_min.course.figures import pyplot, show

    s_inf, b, alpha = fit_saturating_curve(PAPER_DEMOS, PAPER_SIM_TABLE["detpool"])
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    grid = np.geomspace(200, 5000, 100)
    ax.plot(PAPER_DEMOS, PAPER_SIM_TABLE["detpool"], "s", color="tab:gray", label="paper, DetPool (YCB)")
    ax.plot(grid, saturating_curve(grid, s_inf, b, alpha), "--", color="tab:gray",
            label=f"fit: {s_inf:.0f} - {b:.0f} n^-{alpha:.2f}")
    ours = sorted((demos, trials) for (policy, toys, demos), trials in outcomes.items() if policy == "DetPool" and toys == 243)
    if ours:
        xs = np.array([d for d, _ in ours], float)
        rates = np.array([100 * np.mean(list(t.values())) for _, t in ours])
        bounds = np.array([wilson_interval(sum(t.values()), len(t)) for _, t in ours]) * 100
        ax.errorbar(xs, rates, yerr=[rates - bounds[:, 0], bounds[:, 1] - rates], fmt="o", capsize=3,
                    color="tab:blue", label="ours, DetPool (48 validation toys)")
    ax.set_xscale("log")
    ax.set_xlabel("toy demos")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    fig.tight_layout()
    show(fig, out_dir / "demo_scaling.png", dpi=120)
    print(f"the paper's DetPool curve: s(n) = {s_inf:.1f} - {b:.1f} n^-{alpha:.2f}; wrote {out_dir / 'demo_scaling.png'}")

# %% [markdown]
# ## Similarity to the toys (the paper's similarity study)
#
# `lego-min study similarity` samples each ycb16 object's collision mesh and each of the 250 course toys',
# normalises both (6.2's `normalise_points`, plus the best of the four sign flips of the principal frame), and
# finds each object's closest toy by the Chamfer distance; then it sets the distance beside the object's success
# under the course DetPool policy (16 placements each). The paper buckets its 65 objects at the 33rd and 66th
# percentiles of the distance and finds success flat across them (75.6, 83.0, 81.5 %). Here is our result,
# with the rank correlation recomputed by your `spearman_rho`.

# %%
if __name__ == "__main__":
    similarity_file = results / "studies" / "similarity" / "similarity.json"
    if similarity_file.exists():
        similarity = json.loads(similarity_file.read_text())
        rows = similarity["objects"]
        distance = [r["chamfer"] for r in rows]
        success = [r["pc_success"] for r in rows]
        rho = spearman_rho(distance, success)
        print(f"Spearman rho of distance and success over {len(rows)} objects: {rho:+.2f} "
              f"(the study's own, scipy: {similarity['spearman_rho']:+.2f}, p = {similarity['spearman_p']:.2f})")
        for name, bucket in similarity["buckets"].items():
            print(f"  {name:6s} {bucket['n_objects']} objects, distance {bucket['cd_min']:.3f}-{bucket['cd_max']:.3f}: "
                  f"{bucket['pc_success']:.1f} % ({bucket['ci_low']:.0f}-{bucket['ci_high']:.0f}); the paper {bucket['paper_pc_success']:.1f} %")
        fig, ax = plt.subplots(figsize=(6, 3.6))
        ax.scatter(distance, success)
        for r in rows:
            ax.annotate(r["object_id"].split("_", 1)[1], (r["chamfer"], r["pc_success"]), fontsize=7)
        ax.set_xlabel("Chamfer distance to the closest toy")
        ax.set_ylabel("success (%)")
        ax.set_title(f"Spearman rho = {rho:+.2f}")
        fig.tight_layout()
        show(fig, out_dir / "similarity.png", dpi=120)
    else:
        print(f"no similarity study yet: `lego-min study similarity` writes {similarity_file}")

# %% [markdown]
# Flat, as the paper finds, but for another reason: the paper's policy grasps most objects whatever their
# distance, ours grasps few of them whatever their distance (about 20 % in every bucket), and with 16 trials per
# object no trend of a few points could show. The distances themselves span a range like the paper's.
#
# ## Robustness, evaluation only
#
# `lego-min study robustness --scale cpu` evaluates one policy (the paper's DetPool policy, as the course shipped
# it before issue 39: `checkpoints/course-detpool-paper`) under dimmer light, with distractor toys beside the
# target, and with masks cut from the ground-truth box shifted to an IoU of 0.8 or 0.6 (chapter 3's box
# perturbation), each on a ycb16 transversal (4 placements per object) and the 48 validation toys. Every cell's
# trials are the baseline's trials under one change, so each is compared paired.

# %%
if __name__ == "__main__":
    cells_dir = results / "studies" / "robustness" / "cpu" / "cells"
    robustness = {p.stem: json.loads(p.read_text()) for p in sorted(cells_dir.glob("*.json"))} if cells_dir.exists() else {}
    if "baseline" in robustness:
        base = robustness["baseline"]
        print("| cell | ycb16 | against the baseline, paired (95 % CI) | validation toys | against the baseline | paper, 250 demos |")
        print("|---|---:|---:|---:|---:|---:|")
        for cell, r in robustness.items():
            row = f"| {cell} |"
            for key in ("ycb16", "val_toys"):
                if key not in r or key not in base:
                    row += " - | - |"
                    continue
                diff, low, high = paired_bootstrap(r[key]["per_trial"], base[key]["per_trial"])
                row += f" {r[key]['n_success']}/{r[key]['n_trials']} | {diff:+.1f} ({low:+.1f} to {high:+.1f}) |"
            print(row + f" {r['paper_pc_success_250_demos']:.1f} |")
    else:
        print(f"no robustness study yet: `lego-min study robustness --scale cpu` writes {cells_dir}")

# %% [markdown]
# What the committed cells say (`results/studies/robustness/cpu/`, that policy; ycb16 at 4
# placements per object, 64 trials, and the 48 validation toys, each cell paired with the baseline's trials):
# - *Dim light* is where this kit and the paper part ways. At 40 % light the paper's policy keeps 55.0 % of its
#   56.6 %; ours falls from 14 to 5 of 64 on ycb16 (-14.1 points, 95 % CI -26.6 to -1.6) and from 14 to 2 of 48 on
#   the validation toys (-25.0, CI -39.6 to -10.4). Our encoder was pretrained for minutes on toy frames under one
#   lighting, the paper's (MVP) on millions of real images: a darker image is a new input to ours, not to theirs.
# - *Clutter* (3 distractor toys beside the target): ycb16 unchanged (14 of 64 both, CI -9.4 to +9.4), the
#   validation toys down from 14 to 7 (-14.6, CI -29.2 to 0.0), against the paper's -9.9 points with 2-5 YCB
#   objects. DetPool's mask keeps the distractors out of the feature; what they still change is the scene the
#   arm moves in, and a distractor toy looks much more like a validation toy than like a YCB object.
# - *Mask noise* (the target's mask cut from its ground-truth box shifted to an IoU of 0.6): ycb16 from 14 to 6
#   of 64 (-12.5, CI -23.4 to -1.6), the validation toys from 14 to 6 of 48 (-16.7, CI -33.3 to -2.1); the paper
#   loses 3.4 points. Our patches are 16 px of a 128 px image, about 5 cm of table each: a box shifted by a
#   third of its size moves the object-patch set by a whole patch for a small object, where the paper's 14 x 14
#   grid moves it by a fraction of one. DetPool's feature is only as good as the patches its mask selects.
# - The milder cells follow the same pattern, smaller: at 70 % light ycb16 holds (15 of 64, +1.6 points, CI -10.9
#   to +14.1) while the validation toys fall from 14 to 6 of 48 (-16.7, CI -29.2 to -4.2); one distractor changes
#   nothing (15 of 64, +1.6, CI -3.1 to +6.2; 15 of 48, +2.1, CI -6.2 to +10.4); masks at IoU 0.8 cost 6.2 points
#   on ycb16 (10 of 64, CI -17.2 to +4.7) and 10.4 on the toys (9 of 48, CI -25.0 to +4.2), inside the noise. The
#   paper's policy loses 0.2, 6.4 and 0.8 points in these three cells.
#
# So at CPU scale the policy is *less* robust than the paper's on every axis but clutter on YCB, and the strong
# perturbations' losses (40 % light, masks at IoU 0.6) are outside the noise of the paired trials. The paper's
# robustness rests on an encoder and a token grid this course does not have; it is a claim about MVP's ViT-L as
# much as about DetPool.
#
# ## The training studies
#
# The paper's other studies train one policy per cell. `lego-min study NAME --scale cpu` runs them on nested
# subsets of the course collection (`lego_min.studies.training`: the first n toys of one fixed shuffled order,
# their demos round-robin, 6.1's rule), each cell with chapter 5's recipe (the `mini` policy, 10 epochs over the
# cell's own demos), evaluated on a ycb16 transversal (64 trials) and the 48 validation toys, and compared trial
# by trial with the study's first cell. On this machine a cell costs 5-20 minutes; at the course policy's level
# (a third of the validation toys, a fifth of ycb16) retraining alone moves a cell by about 6 points (chapter 5's
# ladder), so read every difference against its interval. The cells committed so far:

# %%
if __name__ == "__main__":
    from lego_min.studies.training import STUDY_QUESTIONS, study_cells

    for study, question in STUDY_QUESTIONS.items():
        cells_dir = results / "studies" / study / "cpu" / "cells"
        found = sorted(cells_dir.glob("*.json")) if cells_dir.exists() else []
        if not found:
            print(f"{study}: not run yet (`lego-min study {study} --scale cpu`)")
            continue
        order = [c.name for c in study_cells(study, "cpu")]
        cells = sorted((json.loads(f.read_text()) for f in found), key=lambda c: order.index(c["cell"]))
        reference = cells[0] if cells[0]["cell"] == order[0] else None
        print(f"\n{study}: {question}")
        print("| cell | toys | demos | validation toys | vs first cell | ycb16 | vs first cell | paper (demos: %) |")
        print("|---|---:|---:|---:|---:|---:|---:|---|")
        for cell in cells:
            row = f"| {cell['cell']} | {cell['n_toys']} | {cell['n_demos']} |"
            for key in ("val_toys", "ycb16"):
                r = cell[key]
                row += f" {r['n_success']}/{r['n_trials']} ({r['pc_success']:.0f} %) |"
                if reference is None or cell is reference:
                    row += " - |"
                else:
                    diff, low, high = paired_bootstrap(r["per_trial"], reference[key]["per_trial"])
                    row += f" {diff:+.1f} ({low:+.1f} to {high:+.1f}) |"
            paper = ", ".join(f"{d}: {v:.1f}" for d, v in cell["paper"]) or "-"
            print(row + f" {paper} |")

# %% [markdown]
# The colour study's validation toys come in the four colours, so a policy trained on red toys meets three colours it
# never saw. Its trials split by the toy's colour:

# %%
if __name__ == "__main__":
    from lego_min.toys import validation_toy_set

    colour_of = {toy.toy_id: toy.color for toy in validation_toy_set()}
    for name in ("four-d500", "red-d500"):
        path = results / "studies" / "colour" / "cpu" / "cells" / f"{name}.json"
        if not path.exists():
            print(f"colour/{name}: not run yet (`lego-min study colour --scale cpu`)")
            continue
        by_colour: dict[str, list[int]] = {}
        for trial, success in json.loads(path.read_text())["val_toys"]["per_trial"].items():
            toy_id = trial.rsplit("#", 1)[0].split(":", 1)[1]  # "toy:val_007#3" -> "val_007"
            counts = by_colour.setdefault(colour_of[toy_id], [0, 0])
            counts[0] += int(success)
            counts[1] += 1
        print(f"colour/{name}, validation toys by colour: "
              + ", ".join(f"{colour} {n}/{total}" for colour, (n, total) in sorted(by_colour.items())))

# %% [markdown]
# What the committed cells say (`results/studies/<study>/cpu/`, each with its command in `results/studies/README.md`;
# the intervals above are your 6.5 bootstrap over the trials, the studies' own tables stratify it by object and
# come out a little narrower on ycb16):
# - *Toys x demos* (5 cells, 0.8 h). Against every toy at 500 demos, every smaller cell grasps fewer ycb16 trials
#   (5-7 of 64 against 11; -6.2 to -9.4 points, every interval containing zero), while on the validation toys the
#   cells scatter between 7 and 15 of 48 in no order. Twice the demos from every toy (250 -> 500) gains on both
#   sets, +12.5 points on the toys and +6.2 on ycb16, inside the noise; chapter 5's ladder measured the same
#   doubling at +16.7 on the toys. Half the toys with two demos each do no worse than every toy with one (7 of 64
#   both at 250 demos), which is the paper's finding (demos matter more than distinct toys); its figure has no
#   numbers in the text to set beside ours.
# - *Pooling x demos* (4 cells, 0.7 h; DetPool and mean pooling, the two that one collection's caches give at
#   CPU cost). At 500 demos DetPool grasps 13 of 48 validation toys against mean pooling's 5 (-16.7 points for
#   mean, an interval that excludes zero), but on ycb16 11 against 10 of 64; at 250 demos mean pooling is ahead
#   on both, inside the noise (10 against 7 of 48, 8 against 7 of 64). The paper's gap (68.2 against 30.4 at 500
#   demos) needs more trials to show at our level: chapter 5's table, 256 ycb16 trials of another training of
#   each, found DetPool ahead by 12.1 points (CI +7.0 to +17.2); a 64-trial transversal cannot resolve that.
# - *Colour* (2 cells, 0.4 h with the re-rendering). The same 500 demos rendered again with every toy red
#   (`lego_min.studies.recolour`: colour changes no physics, so only the pixels differ) grasp 5 of 48 validation
#   toys against the four colours' 13 (-16.7 points, an interval that excludes zero) and 9 against 11 of 64 on
#   ycb16. Split by the toy's colour (above), the red policy grasps none of the 20 green and blue validation toys
#   (the four-colour policy: 6) and 5 of the 28 red and yellow ones (7): what it learnt is tied to the colour it
#   saw. The paper finds the same sign, smaller (1.3 to 6.5 points at every demo count), with an encoder
#   pretrained on other images; ours was pretrained on the four-colour frames and is shared by both cells.
# - *Leave one primitive out* (5 cells at 200 demos, 0.8 h). Every toy: 6 of 48 validation toys and 8 of 64 on
#   ycb16. **Without rings: 16 of 48 and 21 of 64** (+20.8 points, CI +6.2 to +37.5; +20.3, CI +9.4 to +31.2),
#   the most ycb16 trials any policy of this kit has grasped (chapter 5's course policy: 14 of the same 64), and
#   it does better on the validation toys that have a ring too (7 of 21 against 3 of 21). Without cuboids +14.6
#   and +1.6, without spheres +10.4 and +7.8, without cylinders -4.2 and +4.7, all inside the noise. The paper at
#   200 demos also finds the ring-less set best (67.5 against 56.4-57.6) and the sphere-less set worst (47.3);
#   we agree on the ring, not on the sphere. 91 of the 200 demos of every toy grasp a toy with a ring, often on a
#   thin wall, a grasp no solid object asks for; that is a guess to test, and so is the lead itself: one training
#   per cell, where retraining alone moves a cell by about 6 points. So the lead was taken to the validation sets,
#   where a recipe may be chosen (chapter 5's ladder, `results/ladder/README.md`, "The ring-less lead"): the 286
#   demos of every ring-less toy against 286 demos of every toy, on the rebuilt collection. The ring-less policy
#   grasps 18 of 48 validation-object trials against 5 (+27.1 points, CI +10.4 to +43.8), ahead on five of the six
#   objects, and 15 against 14 of the 48 validation toys (+2.1, CI -16.7 to +20.8); a second training of the
#   ring-less set grasps 16 of 48 objects and 18 of 48 toys, so the lead holds on retraining. A lead to test at
#   course scale (a ring-less course profile, both validation sets, then ycb16 once), not yet the recipe.
# - *Toy complexity* (5 cells at 50 demos, 0.6 h). Only single primitives: 13 of 48 and 7 of 64; two: 8 and 9;
#   three: 6 and 3; four: 8 and 0 (-10.9 points on ycb16, CI -17.2 to -4.7); five: 11 and 1 (-9.4, CI -15.6 to -1.6). On ycb16 success falls with complexity beyond two primitives and the two-primitive cell grasps
#   the most (+3.1, inside the noise), the paper's order (at 125 demos 32.6 / 15.8 / 12.4 / 10.9 for 2-5); the
#   validation toys favour single primitives instead. At 50 demos a cell trains about 620 steps, so these
#   policies sit near the floor; only the four- and five-primitive cells' drops are outside the noise.
# - *Absolute against delta joint targets* (2 cells, 0.3 h). Delta 14 of 48 and 12 of 64, absolute 13 and 11: no
#   difference (+2.1 and +1.6 points, both intervals about +-15), where the paper finds absolute ahead by 38
#   points at 500 demos. The paper's absolute policy grasps two thirds of YCB; ours, in either mode, closes the hand
#   2-3 cm off (chapter 5), and that error, not the action space, is what both modes share at this level.
# - *Condition and prediction length* (the paper's 5 cells, 1.0 h). C = 8 (12 of 48, 10 of 64), C = 4 (10, 9) and
#   K = 4 (7, 9) all sit a little below C = K = 16 (13, 11), every interval containing zero; K = 8 grasps 16 of 64
#   on ycb16 (+7.8 points, CI 0.0 to +15.6, the edge of the noise) and 11 of 48 toys. The paper's C = 4 loses 38
#   points at 500 demos and C = 8 loses 13, while its K = 8 and K = 4 gain 2 and 4: the order of its C cells holds
#   here only in the loss on held-out demos (L1 0.079 for C = K = 16, 0.095 for C = 8, both on the rebuilt
#   collection), not in closed loop. K = 4 also replans every 4 steps instead of 8 (a chunk of 4 cannot run 8
#   steps), which chapter 5's ladder found costly on its own (16.7 % against 27.1 % with K = 16): that cell changes
#   two things. The C = 8 and K = 8 cells were trained on a rebuilt course collection (243 toys against 242: the
#   demo collection is not bit-for-bit repeatable), so they differ from the reference by the collection too. The
#   reference trained again on the rebuilt collection (`results/studies/rebuilt-collection/`) grasps 16 of 48 and
#   8 of 64 against 13 and 11: +6.2 and -4.7 points, the noise this section assumes. Against that same-collection
#   reference K = 8 gains 12.5 points on ycb16 (CI +3.1 to +23.4) while losing 10.4 on the toys (CI -27.1 to +4.2):
#   a K = 8 lead seen on the test set, with the validation toys against it, so not a choice to make from here.
# - *Policy size* (3 cells, 0.7 h). The `tiny` policy (0.14M parameters) grasps 11 of 48 and 9 of 64, `mini`
#   (0.88M) 13 and 11, `small` (3.36M, trained on the rebuilt collection) 16 and 12: the paper's direction, each
#   step inside the noise (+6.2 points on the toys for `small`, CI -10.4 to +22.9; against the rebuilt reference
#   0.0 and +6.2), and chapter 5's ladder found no gain from a four times wider oracle policy either. Capacity is
#   not what holds the course policy back.
#
# So at CPU scale the training studies do not reproduce the paper's large effects: absolute against delta and a
# long history, 38 points each in the paper, are within a few points of each other here, and only the direction of
# the data scaling agrees, inside its noise. Those effects belong to a policy that already grasps most objects; at
# a fifth of the trials every setting here lands the hand the same 2-3 cm off, and 64 trials cannot show a
# difference of a few points.

# %% [markdown]
# ## What to take away
#
# - A scaling study cuts nested subsets of one collection, so that a larger cell only adds data; compare cells
#   on the same trials, with an interval on the difference.
# - A saturating fit summarises a curve and extrapolates it; its asymptote is only as firm as the points far
#   along the curve, which a CPU study does not have.
# - A flat similarity curve means "shape distance does not predict success" only where the policy succeeds
#   often enough for a trend to show.

# %% [markdown]
# ## Questions
#
# Answer each in a few sentences after *Your answer:* (in a notebook, double-click this cell to edit it).
# The reference answers are in `solutions/`.
#
# **Q1.** Why cut the 250-demo cell out of the 500-demo collection instead of collecting 250 new demos?
#
# ### BEGIN ANSWER
# Nested subsets change one thing: the larger cell holds the smaller one plus more demos, so the difference
# between the two cells is the effect of the added data. Two independent collections would also differ in which
# toys, placements and grasps they drew, and at a few hundred demos that sampling alone moves a policy by several
# points, which the comparison would wrongly charge to the dataset size. It is also cheaper: one collection
# serves every cell.
# ### END ANSWER
#
# **Q2.** The similarity study finds no correlation between shape distance and success, as the paper does. Why
# does that mean less here than in the paper?
#
# ### BEGIN ANSWER
# A correlation can only show where success varies. The paper's policy grasps about 80 % of the objects, so a
# shape effect of ten points would stand out against its 65 objects; ours grasps about 20 % of 16 objects with 16
# trials each, so every object's rate carries an interval of +-20 points and most objects sit near the floor. The
# absence of a trend here is mostly the absence of power, not evidence that shape does not matter.
# ### END ANSWER
#
# **Q3.** A fit of the paper's DetPool column predicts about 82 % at 5,000 demos. What would make you trust that
# number more, and what could make it wrong?
#
# ### BEGIN ANSWER
# More points at large n (the asymptote is set by the flattening part of the curve) and intervals on them: the
# paper gives single numbers, so the fit cannot say how uncertain its own parameters are. It can be wrong
# because the form is an assumption: a curve that keeps rising on a log scale, or one that is capped by something
# other than data (the encoder, the grasps the toys teach, the evaluation's time limit), fits six points just as
# well and predicts differently beyond them.
# ### END ANSWER
#
# **Going further.** Run `lego-min study robustness --cells light40 --scale cpu` on a policy of your own
# (`--checkpoint`), and compare it with the committed baseline cell paired; cut nested subsets of the course demos
# with `DemoDataset.subset(demos_per_toy=1)` and train a cell with `lego-min train`.
