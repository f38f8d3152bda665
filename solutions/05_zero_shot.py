# %% [markdown]
# # Chapter 5 — Zero-shot grasping: evaluating four poolings on YCB
#
# The claim of the paper fits in one table (its Table "Results of zero-shot grasping in simulation"): policies
# trained **only on random toys** grasp YCB objects they have never seen, and how well depends mostly on
# *how the image features are pooled*. Detection pooling (DetPool), which restricts the ViT's attention to the
# target's patches and averages them, beats attention pooling, CLS pooling and mean pooling at every dataset
# size (56.6% vs 34.7 / 24.7 / 33.0 at 250 demos; 80.0% vs 51.6 / 49.8 / 40.6 at 2500).
#
# In this chapter we rebuild that table at course scale. Everything except the pooling is held fixed: the same
# toy demonstrations, the same frozen MAE encoder, the same policy size and training budget.
#
# **The protocol** (paper, appendix "Evaluation"): each object is put at the 16 points of a 4x4 grid,
# x, y in {-0.075, -0.025, 0.025, 0.075} m around the workspace centre, its yaw drawn from a seed. At every
# control step the policy sees the two tabletop cameras and the ground-truth mask of the target; it predicts
# K=16 future joint targets, of which we execute the first `execute_steps` open loop (the paper does not say
# how many; we use 8). A trial succeeds if the gripper holds the object above 0.3 m (its centre of mass) for
# 5 consecutive control steps before the time limit.
#
# **Objectives.** By the end you can run the paper's evaluation protocol, write its closed loop, put an honest
# interval on a success rate, compare two policies trial by trial, and read a results table for what it can and
# cannot say.
#
# **Prerequisites.** Chapters 3 and 4 (a feature cache and a trained policy; the pipeline makes both), a little
# statistics (a binomial proportion).
#
# **What you implement** — the statistics and bookkeeping that turn trials into a claim:
# 1. the Wilson interval of a success rate (5.1),
# 2. the evaluation grid (5.2),
# 3. the open-loop chunk schedule (5.3),
# 4. the closed-loop rollout: history padding, replanning, the time limit (5.4),
# 5. aggregating per-object results (5.5),
# 6. the paired difference between two poolings (5.6).
#
# The heavy lifting (training four policies, running ~256 closed-loop episodes each) is done by the pipeline:
# `lego-min pipeline --profile course`. This chapter reads its results if they exist; otherwise it runs the
# quick profile (or, with `LEGO_QUICK=1`, the tiny smoke profile, a couple of minutes).

# %%
from __future__ import annotations

import itertools
import math
from collections import defaultdict

import numpy as np

# The paper's simulation table (success %, mean over YCB objects x 16 grid placements), by number of demos.
from lego_min.paper import PAPER_DEMOS, PAPER_SIM_TABLE, POOLING_NAMES

GRID_OFFSETS = (-0.075, -0.025, 0.025, 0.075)  # metres, around the workspace centre (paper appendix)
SUCCESS_HEIGHT = 0.3  # metres
Z_95 = 1.959964  # standard normal quantile for a two-sided 95% interval



# %% [markdown]
# ## 5.1 How sure are we about a success rate?
#
# An object tried 16 times and grasped 8 times has an observed rate of 50%, but a 95% interval of roughly
# 28%-72%. The textbook interval p ± z·sqrt(p(1-p)/n) breaks down exactly where we need it: at 0/16 or 16/16
# it has zero width. The **Wilson score interval** inverts the normal test instead:
#
# $$\frac{p + \frac{z^2}{2n}}{1 + \frac{z^2}{n}} \pm \frac{z}{1 + \frac{z^2}{n}}\sqrt{\frac{p(1-p)}{n} + \frac{z^2}{4n^2}}$$
#
# It always stays inside [0, 1] and has nearly the nominal coverage even for small n.


# %%
def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval (low, high) for successes / trials, as fractions in [0, 1]."""
    if trials <= 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials > 0, got {successes}/{trials}")
    ### BEGIN SOLUTION Exercise 5.1: the Wilson score interval of a success rate
    ## Hint: the Wilson interval inverts the normal test for a proportion, so it never leaves [0, 1] and is not
    ## Hint: zero-width at 0 or n.
    ## Code hint: p = successes / trials; compute the centre and the half-width from the formula above,
    ## Code hint: then clip to [0, 1] (rounding can push an end a hair outside).
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)
    ### END SOLUTION


# %% [markdown]
# ## 5.2 The evaluation grid
#
# Sixteen placements: the Cartesian product of `GRID_OFFSETS` for x and y (x in the outer loop), each with a
# yaw drawn uniformly from [0, 2 pi) by `np.random.default_rng(seed)` in the same order. The seed makes the
# yaws reproducible, so two policies are tested on exactly the same 16 trials — which is what makes the
# paired comparison of 5.6 possible.


# %%
def grid_placements(seed: int) -> list[tuple[float, float, float]]:
    """The 16 (x, y, yaw) placements of the paper's 4x4 evaluation grid."""
    ### BEGIN SOLUTION Exercise 5.2: the 4x4 evaluation grid with seeded yaws
    ## Hint: the same 16 (x, y) points for every object, with yaws drawn once, in order, from the seed.
    ## Code hint: itertools.product(GRID_OFFSETS, GRID_OFFSETS) gives (x, y) with x in the outer loop;
    ## Code hint: draw all 16 yaws at once with rng.uniform(0.0, 2 * np.pi, size=16).
    rng = np.random.default_rng(seed)
    yaws = rng.uniform(0.0, 2 * np.pi, size=len(GRID_OFFSETS) ** 2)
    return [(x, y, float(yaw)) for (x, y), yaw in zip(itertools.product(GRID_OFFSETS, GRID_OFFSETS), yaws)]
    ### END SOLUTION


# %% [markdown]
# ## 5.3 Executing action chunks open loop
#
# The policy predicts K=16 future actions from the last C=16 observations. Running the policy at every step
# and keeping only the first action is possible but slow and jittery; running all 16 blind is fast but cannot
# react. We take a new chunk every `execute_steps` steps: chunk i is predicted at step `i * execute_steps`
# and its actions 0 .. execute_steps-1 are applied at the following steps.


# %%
def action_at(t: int, chunks: list[np.ndarray], execute_steps: int) -> np.ndarray:
    """The action applied at control step t, given the chunks (K, action_dim) predicted so far."""
    if execute_steps < 1:
        raise ValueError(f"execute_steps must be >= 1, got {execute_steps}")
    ### BEGIN SOLUTION Exercise 5.3: which action of which chunk runs at step t
    ## Hint: a new chunk starts every execute_steps steps; inside it, the offset since that start picks the action.
    ## Code hint: the chunk index is t // execute_steps, the index inside it t % execute_steps.
    ## Code hint: raise IndexError if that chunk has not been predicted, ValueError if execute_steps > K.
    i, j = divmod(t, execute_steps)
    if i >= len(chunks):
        raise IndexError(f"step {t} needs chunk {i}, but only {len(chunks)} chunks were predicted")
    if execute_steps > len(chunks[i]):
        raise ValueError(f"execute_steps={execute_steps} exceeds the chunk length K={len(chunks[i])}")
    return chunks[i][j]
    ### END SOLUTION


# %% [markdown]
# ## 5.4 The closed loop
#
# Now the trial itself, with the simulator behind two plain functions so the loop is all that is left:
# `reset()` gives the first observation, `step(action)` the next one and whether the trial succeeded (the
# held-grasp rule of chapter 2). The policy reads a **window** of the last C observations, oldest first:
# at the start of a trial fewer than C exist, and the window is padded at the front with the first one,
# exactly as training padded the first steps of every demo (exercise 4.1). It is asked for a chunk at the
# replanning steps of 5.3 only, but its window always holds C *consecutive* steps, every step counted, as
# in training; a window that skipped the steps between replans would be a history the policy never saw.
# The trial ends at the step whose observation is a success, or after `max_steps` steps.


# %%
def rollout(policy, reset, step, history: int, execute_steps: int, max_steps: int) -> dict:
    """One closed-loop trial: {"success": bool, "steps": steps taken, "actions": the actions sent, in order,
    "windows": the window the policy read at each replanning step}. `policy(window) -> (K, action_dim)`."""
    ### BEGIN SOLUTION Exercise 5.4: the closed-loop rollout (history padding, replanning, the time limit)
    ## Hint: the policy always reads the last C steps (padded at the start), but asks for a new chunk only when one
    ## Hint: ends.
    ## Code hint: keep every observation in a list; the window is the last `history` of them, padded at the front
    ## Code hint: with observations[0] while the list is shorter. Ask the policy when t % execute_steps == 0.
    observations = [reset()]
    chunks, actions, windows = [], [], []
    success, steps = False, 0
    for t in range(max_steps):
        if t % execute_steps == 0:
            recent = observations[-history:]
            window = [observations[0]] * (history - len(recent)) + recent
            windows.append(window)
            chunks.append(np.asarray(policy(window)))
        action = action_at(t, chunks, execute_steps)
        observation, success = step(action)
        observations.append(observation)
        actions.append(action)
        steps = t + 1
        if success:
            break
    return {"success": bool(success), "steps": steps, "actions": actions, "windows": windows}
    ### END SOLUTION


# %% [markdown]
# `lego_min.policy.evaluation.run_episode` is this loop with ManiSkill behind `reset` / `step`, the frozen
# encoder turning each observation's images and target masks into DetPool features, and `PolicyRunner`
# holding the window (and timing each part).


# %% [markdown]
# ## 5.5 From trials to a table row
#
# Episodes come back as records `{"object_id", "placement", "success", ...}`. The paper reports the mean
# success rate; we compute it as the **mean over objects of the per-object rates** (with 16 trials each this
# equals the mean over all trials, but it stays meaningful when some objects have fewer trials).


# %%
def aggregate_results(episodes: list[dict]) -> tuple[dict[str, float], float]:
    """({object_id: success % of that object}, mean of those percentages)."""
    if not episodes:
        raise ValueError("no episodes to aggregate")
    ### BEGIN SOLUTION Exercise 5.5: per-object success and the mean over objects
    ## Hint: average within each object first, then over objects, so every object weighs the same.
    ## Code hint: group the successes by object_id (a defaultdict(list)), average each group, then average the groups.
    groups: dict[str, list[bool]] = defaultdict(list)
    for episode in episodes:
        groups[episode["object_id"]].append(bool(episode["success"]))
    per_object = {k: 100.0 * float(np.mean(v)) for k, v in groups.items()}
    return per_object, float(np.mean(list(per_object.values())))
    ### END SOLUTION


# %% [markdown]
# ## 5.6 Is DetPool really better? The paired difference
#
# Both poolings were tried on the *same* (object, placement, yaw) trials. Pairing them cancels the difficulty
# both share (a far corner is hard for every policy), so we look at the difference per trial. Trials where
# only one policy succeeded (the *discordant* pairs) carry all the information: McNemar's test uses only them.


# %%
def paired_difference(episodes_a: list[dict], episodes_b: list[dict]) -> tuple[float, int, int]:
    """(mean success of A minus B in percentage points over shared trials, #A-only successes, #B-only successes)."""
    ### BEGIN SOLUTION Exercise 5.6: the paired difference between two policies on the same trials
    ## Hint: compare the two policies trial by trial, on the trials both ran, not their overall rates.
    ## Code hint: key each episode by (object_id, placement); use only keys present in both; raise ValueError if none.
    a = {(e["object_id"], e["placement"]): bool(e["success"]) for e in episodes_a}
    b = {(e["object_id"], e["placement"]): bool(e["success"]) for e in episodes_b}
    shared = sorted(a.keys() & b.keys())
    if not shared:
        raise ValueError("the two evaluations share no (object_id, placement) trial")
    diff = 100.0 * float(np.mean([a[k] - b[k] for k in shared]))
    return diff, sum(a[k] and not b[k] for k in shared), sum(b[k] and not a[k] for k in shared)
    ### END SOLUTION


# %% [markdown]
# ## Check your functions on a hand case
#
# 8 of 16 gives the Wilson interval 28.0%-72.0%; 0 of 16 gives 0%-19.4% (not the zero-width 0%-0%).

# %%
if __name__ == "__main__":
    for k in (0, 8, 16):
        lo, hi = wilson_interval(k, 16)
        print(f"{k:2d}/16: {100 * k / 16:5.1f}%  Wilson 95% CI {100 * lo:5.1f} - {100 * hi:5.1f}")
    grid = grid_placements(seed=0)
    print(f"{len(grid)} placements; first three: " + ", ".join(f"({x:+.3f}, {y:+.3f}, {yaw:+.2f})" for x, y, yaw in grid[:3]))
    chunks = [np.arange(16)[:, None] + 100 * i for i in range(3)]
    print("actions applied at t = 0..11 with execute_steps=4:", [int(action_at(t, chunks, 4)[0]) for t in range(12)])
    # a toy world: the observation is the step count; the trial succeeds when the action reaches 3
    clock = {"t": 0}

    def toy_reset():
        clock["t"] = 0
        return 0

    def toy_step(action):
        clock["t"] += 1
        return clock["t"], float(action[0]) >= 3

    trial = rollout(lambda window: np.arange(16.0)[:, None] + window[-1], toy_reset, toy_step, history=4, execute_steps=2, max_steps=20)
    print("rollout:", {k: trial[k] for k in ("success", "steps")}, "windows:", trial["windows"])

# %% [markdown]
# ## The experiment: four poolings, one encoder, one dataset
#
# `lego_min.pipeline` runs toys -> demos -> MAE pretraining -> feature caches -> one policy per pooling ->
# closed-loop evaluation per pooling, and skips every step whose output already exists. We use the largest
# finished run we find (course, then quick, then smoke); if there is none we run one now.

# %%
if __name__ == "__main__":
    import json

    from lego_min import pipeline
    from lego_min.paths import data_dir

    out_dir = data_dir() / "ch05"
    out_dir.mkdir(parents=True, exist_ok=True)
    run = pipeline.finished_or_new_run(("course", "quick", "smoke"))
    profile = pipeline.PROFILES[run.name]
    print(f"using the {run.name!r} run in {run.root}: {profile.n_toys} toys x {profile.demos_per_toy} demos")
    results = {pooling: json.loads(path.read_text()) for pooling, path in run.eval_infos().items()}

# %% [markdown]
# ## Our table beside the paper's
#
# Our column is one dataset size (the profile's number of demos). Each of our numbers comes with a 95%
# Wilson interval over all trials; the paper's numbers have none (65 objects x 16 trials = 1040 trials per cell,
# so theirs would be about ±3 points wide; ours, with 16 objects, about twice that at best).

# %%
if __name__ == "__main__":
    n_demos = profile.n_toys * profile.demos_per_toy
    header = f"| Method | ours ({n_demos} demos) | 95% CI | " + " | ".join(f"paper {d}" for d in PAPER_DEMOS) + " |"
    lines = [header, "|---" * (3 + len(PAPER_DEMOS)) + "|"]
    for pooling in ("attn", "cls", "mean", "detpool"):
        paper = " | ".join(f"{v:.2f}" for v in PAPER_SIM_TABLE[pooling])
        if pooling in results:
            episodes = results[pooling]["per_episode"]
            _, mean = aggregate_results(episodes)
            # the mean over objects with n = all trials (equal trials per object: it is the pooled rate)
            lo, hi = wilson_interval(round(mean / 100 * len(episodes)), len(episodes))
            ours = f"{mean:.1f} | {100 * lo:.1f} - {100 * hi:.1f}"
        else:
            ours = "not run | -"
        lines.append(f"| Ours - {POOLING_NAMES[pooling]} | {ours} | {paper} |")
    table = "\n".join(lines)
    print(table)
    (out_dir / "sim_table.md").write_text(table + "\n")

# %% [markdown]
# ## Per object, with Wilson intervals
#
# Which objects does DetPool grasp and the others miss? Small, round objects (tennis ball, strawberry) and
# large flat boxes behave very differently from the toys' cuboids and cylinders.

# %%
if __name__ == "__main__":
    poolings = [p for p in ("detpool", "attn", "cls", "mean") if p in results]
    per_object = {p: aggregate_results(results[p]["per_episode"])[0] for p in poolings}
    counts = {p: defaultdict(lambda: [0, 0]) for p in poolings}
    for p in poolings:
        for e in results[p]["per_episode"]:
            counts[p][e["object_id"]][0] += bool(e["success"])
            counts[p][e["object_id"]][1] += 1
    objects = list(per_object[poolings[0]])
    print("| object | " + " | ".join(POOLING_NAMES[p] for p in poolings) + " |")
    print("|---" * (1 + len(poolings)) + "|")
    for obj in objects:
        cells = []
        for p in poolings:
            k, n = counts[p][obj]
            lo, hi = wilson_interval(k, n) if n else (float("nan"),) * 2
            cells.append(f"{k}/{n} ({100 * lo:.0f}-{100 * hi:.0f})")
        print(f"| {obj} | " + " | ".join(cells) + " |")

# %% [markdown]
# ## DetPool against each baseline, paired

# %%
if __name__ == "__main__":
    if "detpool" in results:
        for p in poolings:
            if p == "detpool":
                continue
            diff, a_only, b_only = paired_difference(results["detpool"]["per_episode"], results[p]["per_episode"])
            print(f"DetPool - {POOLING_NAMES[p]}: {diff:+.1f} points  (DetPool-only successes {a_only}, {p}-only {b_only})")

# %% [markdown]
# ## A figure: success per pooling with intervals

# %%
if __name__ == "__main__":
    from lego_min.course.figures import pyplot, show  # PNG files always; inline too in a notebook

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.2))
    xs = np.arange(len(poolings))
    ours = [results[p]["aggregated"]["pc_success"] for p in poolings]
    err = np.array(
        [[o - results[p]["aggregated"]["ci_low"], results[p]["aggregated"]["ci_high"] - o] for p, o in zip(poolings, ours)]
    ).T
    ax.bar(xs - 0.2, ours, 0.4, yerr=err, capsize=3, label=f"ours ({n_demos} demos)")
    ax.bar(xs + 0.2, [PAPER_SIM_TABLE[p][0] for p in poolings], 0.4, label="paper (250 demos)", alpha=0.6)
    ax.set_xticks(xs, [POOLING_NAMES[p] for p in poolings], rotation=15)
    ax.set_ylabel("YCB success (%)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    show(fig, out_dir / "poolings.png", dpi=120)
    print(f"wrote {out_dir / 'sim_table.md'} and {out_dir / 'poolings.png'}")
    videos = [run.eval_dir(p) / results[p]["highlights_video"] for p in poolings if results[p].get("highlights_video")]
    if videos:
        print("episode highlights (successes, then failures):", *videos, sep="\n  ")

# %% [markdown]
# ## Why the first version failed: a ladder of measurements
#
# The first course run of this kit gave DetPool 12.9 % on ycb16 (the paper: 56.6 % at 250 demos), barely
# above mean pooling, and only 31 % on its own training toys. Guessing at fixes (a bigger encoder, more
# epochs) would have cost hours each on a CPU. Instead we asked where the success is lost, one rung at a
# time, and measured every rung on **48 validation toys** (same generator as the training toys, another
# seed, never trained on) -- never on ycb16, which stays the test set, measured once at the end.
#
# 1. **The oracle.** Same demos, same policy, same training, but the camera features are replaced by the
#    object's *true* centre of mass, size and footprint axis (`lego_min.policy.oracle`). If even this policy
#    misses, no encoder can save it: the bottleneck is the data or the policy, not vision.
# 2. **The probe.** A ridge regression from the cached features to the object's x, y, fitted on the training
#    demos and scored on the validation toys' demos (`benchmarks/ladder_probe.py`): does the feature still
#    say where the object is?
# 3. **The policy with each pooling**, then the changes the first two rungs point at.
#
# The rungs' results are committed under `results/ladder/` with the command that made each one.

# %%
if __name__ == "__main__":
    from lego_min.paths import REPO_ROOT

    ladder_dir = REPO_ROOT / "results" / "ladder"
    rungs = [json.loads(p.read_text()) for p in sorted(ladder_dir.glob("*.json")) if "val_toys" in p.read_text()]
    print("| rung | what it tests | val-toy success | 95% CI | closing offset (median cm) | train / val L1 |")
    print("|---|---|---:|---:|---:|---:|")
    for rung in sorted(rungs, key=lambda r: r.get("finished_at", "")):  # in the order they were measured
        v, ended = rung["val_toys"], rung["how_trials_ended"]
        print(f"| {rung['rung']} | {rung['note']} | {v['n_success']}/{v['n_trials']} ({v['pc_success']:.1f}%) | "
              f"{v['ci_low']:.0f}-{v['ci_high']:.0f} | {ended['close_offset_horizontal_median_cm']} | "
              f"{rung['train_l1_final']:.3f} / {'-' if rung['val_l1_final'] is None else format(rung['val_l1_final'], '.3f')} |")
    course_dir = REPO_ROOT / "results" / "course"  # the course run: best-grasp demos, 10 epochs
    for pooling_dir in sorted((course_dir / "eval-val").glob("*")):
        info = json.loads((pooling_dir / "eval_info.json").read_text())
        agg = info["aggregated"]
        wins = sum(e["success"] for e in info["per_episode"])
        print(f"course run, {pooling_dir.name}, validation toys: {wins}/{len(info['per_episode'])} "
              f"({agg['pc_success']:.1f}%, {agg['ci_low']:.0f}-{agg['ci_high']:.0f})")
    for trace_file in sorted(ladder_dir.glob("trace-*.json")):  # closed loop beside the demo (ladder_trace.py)
        t = json.loads(trace_file.read_text())["summary"]
        print(f"{trace_file.stem}: demos replayed {t['demo_success']}/{t['n']}, policy {t['policy_success']}/{t['n']}; "
              f"teacher-forced grasp {t.get('teacher_forced_grasp_cm_median')} cm off; in closed loop the hand closes "
              f"{t['close_dxy_cm_median']['policy']} cm to the side and {t['close_dz_cm_median']['policy']} cm above "
              f"the centre of mass (demos: {t['close_dxy_cm_median']['demo']} and {t['close_dz_cm_median']['demo']})"
              + (f"; {t['failures_blocked']} of {t['failures']} failures with the hand held up over 1 cm by the object, "
                 f"wrist {t['wrist_error_rad_median']} rad off the demo's" if "failures_blocked" in t else ""))
    probe_file = ladder_dir / "probe.json"
    if probe_file.exists():
        for pooling, rows in json.loads(probe_file.read_text())["poolings"].items():
            print(f"probe {pooling}: object x, y within {rows['rest']['median_cm']} cm (arm at rest), "
                  f"{rows['closing']['median_cm']} cm (hand over the object); guessing the mean: "
                  f"{rows['rest']['always_the_mean_median_cm']} cm")

# %% [markdown]
# **What the ladder showed** (numbers in `results/ladder/`, validation toys, 48 trials each; paired differences
# from `benchmarks/ladder_compare.py A.json B.json`):
# - *The oracle is not the ceiling we hoped for.* With the object's true state instead of the cameras, the
#   policy succeeded on 12 of 48 validation toys (25 %, 95 % CI 15-39) and closed the gripper a median 3.9 cm
#   from the object's centre of mass, where the demos close 1.7 cm from it. Perfect vision would not fix the
#   course numbers: the loss is between the demos and the closed-loop policy.
# - *The encoder keeps the position.* A linear probe places the object within 1.5 cm (DetPool) and 1.6 cm
#   (mean pooling) with the arm at rest, 1.9 and 2.2 cm with the hand over it, against 7.4 cm for guessing.
# - *DetPool itself* reached 27 % (13/48) on the diverse demos: as good as the oracle, so the encoder is not
#   what holds it back.
# - *One grasp per object state* (the best-scoring grasp instead of a draw among the best): DetPool 25 %, mean
#   pooling 12.5 %, the oracle 22.9 %. No gain: the grasp choice is not the lever.
# - *Not the copycat problem.* A history of C = 2 steps instead of 16 (20.8 %) and noise on the past states
#   (18.8 %) both leave the oracle where it was. The paper found the same direction: C = 4 falls to 22 % at
#   250 demos, where C = 16 gives 57 % (its appendix table of C and K).
# - *Recovery data (DART)*: demos whose reach is pushed off the plan by a smooth 0.05 rad joint offset while the
#   recorded actions stay the plan's (`--reach-noise 0.05`). The oracle rises to 33.3 % (+10.4 points over the
#   same demos without noise, 95 % CI -2.1 to +22.9), DetPool to 27.1 % (+2.1, CI -14.6 to +18.8), and the hand
#   closes nearer the object (2.4 cm to the side instead of 3.0). A hint, not a result: both intervals
#   contain zero.
# - *A smoother oracle* (3 octaves instead of 6): its validation L1 improves (0.089 -> 0.071), its success does
#   not (20.8 %). Neither here nor for DART does the validation L1 predict the closed-loop success.
# - *Training three times longer* (30 epochs instead of 10, best-grasp demos): the training L1 falls from 0.052
#   to 0.022 and the validation L1 from 0.079 to 0.061, yet DetPool succeeds 22.9 % (-2.1 points against the
#   course run, 95 % CI -18.8 to +14.6). A closer fit, even one that generalises in L1, does not grasp more.
# - *A four times wider policy* (the oracle with preset `small`, 3.3M parameters instead of 0.8M): 27.1 %
#   against 25.0 %. The two differ on 13 of the 48 toys (7 one way, 6 the other): retraining alone moves a
#   toy in or out, and capacity is not what 500 demos lack.
# - *The gripper command, snapped to its sign.* The demos only ever command +1 (open) or -1 (closed); the
#   regressed command passes through values in between around the moment of closing, and the env maps
#   [-1, 1] linearly onto the finger targets, so +0.06 during the descent is a jaw 3.3 cm wide instead of
#   8 cm, and -0.2 a grip that barely squeezes. Sending the sign instead (what a robot client does, and what
#   chapter 7's safety layer does): DetPool 15 of 48 (31.2 %) against 12 (25.0 %), 3 toys gained and none
#   lost; the oracle 11 against 11 (one each way); on the DART demos the oracle 18 against 16 (3 gained, 1
#   lost) and DetPool 10 against 13 (3 lost). Over the four pairs, 7 trials gained and 5 lost: no gain we
#   can tell from noise. The evaluation sends the sign from here on anyway (`EvalConfig.binarize_gripper`,
#   on by default), because that is what the demos command and what a robot is sent (chapter 7), so the
#   simulator measures the policy the robot would run; the table above was measured that way.
# - *Half the data* (one demo per toy: 250 demos, the same 10 epochs; `--episodes-every 2`): the oracle
#   falls from 22.9 % to 14.6 %, DetPool from 33.3 % to 16.7 % (the full data gains 16.7 points, 95 % CI
#   +2.1 to +33.3: 12 toys grasped only with 500 demos, 4 only with 250), and the validation L1 rises from
#   0.089 to 0.168 (oracle) and from 0.079 to 0.125 (DetPool). Of everything on this ladder, the number of
#   demos is the one lever that moves success by more than the noise; the paper's own curve gains 11.5
#   points from 250 to 500 demos and 3 more to 1,000.
# - *Twice the data* (four demos per toy: 1,000 demos, a new collection with the same pipeline, the same 10
#   epochs; `lego-min pipeline --profile course --demos-per-toy 4`): DetPool 33.3 % again (16 of 48, CI 22-47),
#   10 toys gained and 10 lost against two demos per toy. The validation L1 improves (0.079 -> 0.053), the
#   success does not. Between 250 and 500 demos the data was the lever; beyond 500 demos of the same 250 toys,
#   more demos per toy buy nothing we can measure (the paper's curve: +3 points from 500 to 1,000). The course
#   profile stays at two demos per toy: four cost twice the collection time for no gain.
# - *Replanning more or less often*, the four-demo policy unchanged: every 4 steps 16.7 % (3 gained, 11 lost
#   against every 8), every 16 steps 27.1 % (4 gained, 7 lost). Every 8 steps stays the default. Do
#   successive chunks disagree? `benchmarks/chunk_consistency.py` compares, at each replanning step, the new
#   chunk with the part of the previous one that covers the same future steps (TCP positions by forward
#   kinematics): before the gripper closes they differ by a median 1.0 cm in successful trials and 0.8 cm in
#   failed ones (90th percentile 2.0 and 2.4 cm; about 2 cm at the first replan, then 0.5-1 cm). The policy
#   does change its mind by about a centimetre each time, but as much when it succeeds as when it fails, so
#   this alone does not explain why replanning every 4 steps costs so much: an open question.
# - *One closing axis per look of the object* (`--grasp-choice canonical`, `benchmarks/grasp_predictability.py`).
#   A sphere or a square block can be closed along many horizontal axes that score alike, so the best-grasp
#   demos turned the wrist at random between them: for round footprints the closing axis lay a median 48
#   degrees from the rest pose's (45 is random), and predicting it from the five nearest training demos in the
#   oracle's state space missed by 24 degrees. The canonical choice adds a bonus for closing along the
#   footprint's short axis (round objects: the rest pose's axis): 10 degrees from it, a 12-degree
#   nearest-neighbour error. The oracle went from 11 to 15 of 48 (31.2 %; +8.3 points, CI -4.2 to +20.8),
#   DetPool from 16 to 13 (27.1 %; -6.2 points, CI -18.8 to +6.2). A more predictable wrist alone is not
#   the lever.
# - *Can 500 demos pin the grasp down at all?* The same script fits a small MLP from the object's true state
#   (the oracle's 8 numbers) to the arm's joint targets at the grasp and scores it on the validation demos
#   by forward kinematics: 4.6 cm from the demonstrated TCP on best-grasp demos (1.4 cm on the training
#   demos), 4.5 cm with 1,000 demos, against 9.5 cm for always the mean joints. Its error is larger on
#   the 37 % of demos whose approach tilts more than 10 degrees from vertical (the top-down validation demos:
#   2.5-3.8 cm). Horizontally, where a finger lands: the MLP's joints put the hand 4.3 cm from the demo's
#   grasp, the same MLP asked for the TCP *position* 3.0 cm, and the plain rule "centre of mass plus the
#   training demos' mean offset" 1.5 cm. The object's state decides the grasp to about 1.5 cm; learning the
#   arm's 7-joint inverse kinematics from 500 examples costs the other 2-3 cm. That is the oracle's ceiling,
#   before any vision, and the same 3-4 cm the closed loop misses by.
# - *Top-down grasps only* (`--grasp-choice canonical --approach-cone-deg 5`: the approach within 5 degrees of
#   vertical, the paper's teleoperation protocol of "above the grasp, then down"). The MLP's error on the
#   validation demos falls to 3.5 cm (0.9 cm on the training demos; horizontally 2.9 cm, against 1.4 cm for
#   the centre-of-mass rule); 460 of the 500 demos come from the main pass (the rest are top-ups of toys that
#   can be grasped from above). The oracle: 16 of 48 (33.3 %), +10.4 points over the best-grasp demos (95 % CI
#   -4.2 to +25.0) and +2.1 over the canonical ones, the hand closing 2.9 cm from the centre of mass instead of
#   4.0. But the camera policies trained on these demos (the course pipeline's own training,
#   `lego-min pipeline --profile course --root data/runs/course-topdown --grasp-choice canonical
#   --approach-cone-deg 5 --poolings detpool mean`) reach DetPool 13 of 48 (27.1 %; -6.2 points against the
#   best-grasp course run, 95 % CI -20.8 to +8.3) and mean pooling 16 of 48 (33.3 %; +16.7 against its
#   best-grasp run, CI 0.0 to +33.3). We had decided beforehand to adopt these demos only if DetPool did no
#   worse on the validation toys than with the best-grasp demos; it did worse, so the course profile keeps
#   `grasp_choice="best"` and ycb16 was not run for them.
# - *Regularisation* (dropout 0.2 in the policy transformer, best-grasp demos; a smaller or more regularised MLP
#   does regress the grasp better): DetPool 14 of 48 (29.2 %; -4.2 points against the course run, CI -18.8 to
#   +10.4), the oracle 8 of 48 (16.7 %; -6.2, CI -20.8 to +8.3), and both validation L1s get worse (DetPool
#   0.079 -> 0.094, the oracle 0.089 -> 0.128). Not the lever either.
# - *Less capacity* (the oracle with preset `tiny`: 64 wide, 2 layers, trained in 95 s): 12 of 48 (25.0 %)
#   against 11 with `mini` on the same demos (on the diverse demos: 12 with `mini`, 13 with the four times
#   wider `small`). `tiny` and `mini` agree on only 3 of the toys they grasp (9 only one, 8 only the other):
#   at this precision which toy a retrained policy grasps is close to a coin flip, and the width does not
#   change the rate.
# - *Retraining alone* (the course run's DetPool policy trained again with another seed: initialisation and
#   batch order): 13 of 48 (27.1 %) against 16 (33.3 %; -6.2 points, CI -20.8 to +8.3). 8 toys are grasped by
#   both, 8 only by the first, 5 only by the second. That is the noise floor of every rung here: a change has
#   to beat a retraining's 6 points and 13 changed toys before it means anything.
# - *Actions in the hand's space* (`--action-mode tcp`, `lego_min.experiments.tcp_actions`; beyond the paper). The
#   policy predicts the TCP's position and orientation (a quaternion) and the runner solves the inverse
#   kinematics (`lego_min.sim.panda.panda_ik`, damped least squares from the measured joints; the
#   validation demos' joint targets come back from their own hand poses a median 0.0008 rad off per 16-step
#   chunk, 0.033 rad at worst, in 8 ms: `benchmarks/tcp_checks.py`). The oracle: 12 of 48 (25.0 %; +2.1
#   points over joint angles, 95 % CI -8.3 to +12.5), the hand closing 4.3 cm from the centre of mass as before.
#   The 2-3 cm the grasp regression charged to the joint space do not show in the closed loop.
# - *Actions anchored to the object* (`--action-mode tcp-anchored`, `lego_min.experiments.anchor`; beyond the paper).
#   Hand poses relative to where the object is, estimated once per episode from the first frame by a ridge
#   probe fitted on the training demos (0.08 cm from the truth on the validation demos for the oracle's input,
#   1.3 cm for DetPool's; `results/ladder/tcp-checks-course-best.json`), and the hand's position relative to it added to the state, so that "go to the
#   object" is the zero of the problem. The oracle: 15 of 48 (31.2 %; +8.3, CI -8.3 to +25.0), closing 2.7 cm
#   from the centre of mass instead of 4.0. DetPool: 14 of 48 (29.2 %; -4.2 against the course run, CI -20.8 to
#   +12.5). How the anchored oracle's trials end says how sharp the edge is: closing within 1 cm of the centre
#   of mass it lifts 12 times in 13, between 1 and 2 cm once in 6, further away 2 times in 29 (each trial's
#   `close_offset_m` in `results/ladder/oracle-c16-best-anchored.eval_info.json`).
# - *What the oracle cannot know* (`benchmarks/grasp_offset_split.py`). 20 of the 46 validation demos close more
#   than 3 cm from the toy's centre of mass (15 more than 5 cm): long or branched composites, held by one of
#   their parts. The oracle's eight numbers (centre of mass, box, footprint axis) do not say which part. Split
#   by it (`results/ladder/split-by-grasp-offset.json`), the six oracle rungs there grasp 5-11 of the 26
#   compact toys (7.8 on average) and 3-7 of the 20 others (4.7); the five DetPool policies (the course run,
#   its retraining, anchored, 500 toys, both) 4-7 (5.6) and 4-9 (6.4); mean pooling 2 and 6. The cameras see
#   the shape and do a little better where it decides the grasp, the oracle where the position does. Neither
#   is a 90 % policy, and an oracle of position and size cannot be one on these toys: for 43 % of them its
#   input does not fix the grasp.
# - *An ensemble* (`lego_min.experiments.ensemble`: four oracle policies on the same demos, their chunks averaged
#   step by step): 9 of 48 (18.8 %), below three of its four members (11, 12, 12 and 8). The members grasp 26
#   different toys between them, yet their average grasps fewer: they disagree about *where* the grasp is, not
#   by noise around one place, and the mean of two grasps is no grasp.
# - *More toys instead of more demos of each* (`lego-min pipeline --profile course --n-toys 500
#   --demos-per-toy 1`: the same 500 demos, from 483 toys instead of 243). The oracle: 15 of 48 (31.2 %; +8.3,
#   CI -10.4 to +27.1). DetPool: 13 of 48 (27.1 %; -6.2 against the course run, CI -23.0 to +12.5), its
#   validation L1 a little lower (0.079 -> 0.074). At 500 demos, twice the toys buy no more than twice the
#   demos of each toy did. Both hints together (500 toys and the anchor): the oracle 17 of 48 (35.4 %; +12.5
#   over the plain oracle, CI -4.2 to +29.2), DetPool 9 of 48 (18.8 %; -14.6 against the course run, CI -29.2
#   to 0.0, closing 4.0 cm from the centre of mass).
#
# **Where the closed loop leaves the demos** (`benchmarks/ladder_trace.py`, printed above). Reset the env
# exactly as a demo was recorded, replay the demo (24 of 24 succeed), then run the policy from the same start.
# - *On validation toys* DetPool succeeds 5 of 24 times. Fed the demo's own history (teacher forcing), it
#   heads for a grasp 1.4 cm from the demo's; in closed loop the hand closes 3.8 cm to the side of the
#   object's centre of mass and 2.7 cm above it (the demos: 1.2 and 0.35 cm), and the target it commands
#   while hovering lies about 2 cm *below* the hand: a finger rests on the object and the hand cannot
#   descend. Counted per trial at the first closing command, the hand sits over 1 cm above the pose its
#   own joint targets give in 11 of DetPool's 19 failures (median 1.4 cm; successes -0.1 cm) and in 10 of
#   the oracle's 14 (DART demos; median 2.4 cm), and the wrist angle q7 is a median 0.6 rad (DetPool) to
#   0.8 rad (oracle) off the demo's: the fingers come down on the object instead of around it. Replanning
#   more or less often does not change this (oracle: 8/24 replanning every 8 steps, 7/24 every 16, 6/24
#   with ACT's temporal ensemble).
# - *On its own training toys, at their demos' placements*, DetPool succeeds only 10 of 24 times, although it
#   closes 1.1 cm to the side of the centre of mass and 0.6 cm above it (the demos: 0.3 cm, and 0.2 cm
#   below; teacher forcing: 0.8 cm from the demo's grasp). Watching those trials step by step (toy_053,
#   toy_054): the fingers do close on the object (`is_grasping` turns true for a step), then the object
#   squeezes out and the fingers shut on air. toy_054 lies flat, its centre of mass 8 mm above the table;
#   the demo's hand closes 5-6 mm above that centre, the policy's 8-10 mm above and 1 cm to the side, and
#   the pads miss the part that holds.
# - *How precise must a grasp be?* `benchmarks/grasp_tolerance.py` replans and executes each demo's own grasp
#   shifted on purpose. On 24 validation demos, 5 mm off in any direction still lifts 92-100 % of the time,
#   1 cm off 62-92 % (most failures: the planner refuses a descent that would land a finger on the object).
#   toy_053 and toy_054 are less forgiving: 1 cm across the pads fails in 6 of 8 tries, and toy_054 already
#   fails 5 mm higher, where the policy closed.
#
# So the course-scale policy is not failing to *find* the object: vision and the oracle agree to a centimetre
# or two. It fails the last centimetre: a demo's grasp needs about 5 mm to 1 cm, the policy reaches about
# 1 cm on its training toys and 3-4 cm on new ones, its closed loop doubling the teacher-forced error. Halving
# the demos halves the success, but doubling them (four per toy) leaves it where it was. Where the last
# centimetres go, the grasp regression above says: the object's state fixes the grasp to about 1.5 cm, and
# mapping it onto seven absolute joint angles from a few hundred examples adds 2-3 cm on a new object, with
# the true state as input, before any camera. Making the grasps themselves more predictable (one closing axis
# per look, top-down only) shrank that error without a closed-loop gain we can tell from noise, and so did
# predicting hand poses, anchored to the object or not. What the last rungs add is where the ceiling is: the
# grasps of compact toys need the object's position to about a centimetre, which no course-scale policy
# reaches (the anchored oracle, which has it, closes within 1 cm in 13 of 48 trials and then almost always
# lifts), and the grasps of branched toys need their shape, which only the cameras give. Every change that
# helped the oracle (the anchor, DART, top-down grasps, more toys; 8 to 12 points, the anchor and more toys
# together 12.5) stayed inside the noise of 48 trials, none moved DetPool past its own retraining noise, and
# none is adopted. What this ladder has not tried is what the paper has and a
# CPU session does not: a 14 x 14 token grid (224 px images; ours are 128 px, 8 x 8 patches, each about 5 cm
# wide at the workspace centre, 0.6 m from a camera with a 38 degree field of view), a ViT pretrained on real
# images (MVP), an 86M-parameter policy and 900 epochs on a GPU. Nor a wrist camera, which would see the
# fingers and the object together in the last centimetres; the paper's LEGO policy reads only the two table
# cameras (its appendix on the simulated set-up), so that rung would be ours, not the paper's.

# %% [markdown]
# **The decisive check: can the policy reproduce demos it has memorised?** A behaviour-cloning pipeline with a
# defect somewhere (an image a step late, another padding at the episode start, a different normalisation)
# fails even on the demos it was trained on, so this comes before any question of generalisation. Trained for
# 180 epochs on 14 demos of 8 toys and run from each demo's own start, DetPool reproduced 13 of 14 and the
# oracle 13 of 14 (`results/ladder/trace-memo-*.json`). Replaying the demos' actions live gives, at every step,
# the state and the features that training saw (`benchmarks/closed_loop_inputs.py`). So the closed loop itself
# is sound; one defect was found on the way, in the oracle (a round toy's undefined long axis flipped between
# training and evaluation; now weighted by the footprint's elongation). What the check also showed is *how* a
# cloned policy misses: it closes the gripper early in every one of the 14 demos, by a median 3 steps. The
# demos descend the last 8 cm in about 9 control steps, up to 1.5 cm a step, so 3 steps early can put the
# fingers 3 cm high, on the object instead of beside it: the height at which the course policies close. A
# demo that descends slowly and waits before closing turns that timing error into millimetres
# (`lego-min collect --descent-steps 24 --grasp-settle-steps 8`); the README says what it did at course scale.

# %% [markdown]
# ## What to take away
#
# - At course scale the numbers are far below the paper's (a 6-layer ViT pretrained for minutes on toy frames
#   instead of MVP's ViT-L; a few hundred demos; a small policy). Read the *ordering* and the intervals, not
#   the absolute values, and check with the paired differences whether an ordering is more than noise.
# - With 16 objects x 16 trials, a difference of less than ~10 points between two poolings is usually inside
#   the noise. The paper's 65 objects shrink that to ~5.
# - Try: change `execute_steps` (1, 4, 8, 16) with `lego-min eval --execute-steps N`; evaluate on the training
#   toys (`--objects toys`) to see the in-distribution rate the zero-shot number should be compared with.

# %% [markdown]
# ## Questions
#
# Answer each in a few sentences after *Your answer:* (in a notebook, double-click this cell to edit it).
# The reference answers are in `solutions/`.
#
# **Q1.** Why tune on the validation toys and measure ycb16 only once, for the final choice?
#
# ### BEGIN ANSWER
# With 256 trials, a success rate carries a 95 % interval of about +-6 points. Choosing among many variants by
# their ycb16 numbers picks the one that was luckiest on those trials: the reported number would be biased upward
# and would not hold on a fresh evaluation. The validation toys are never trained on and never reported as the
# result, so they can absorb that selection.
# ### END ANSWER
#
# **Q2.** Two poolings have overlapping Wilson intervals. Does that mean they are not different? Why is the paired
# difference tighter?
#
# ### BEGIN ANSWER
# No: overlapping intervals are a weak test. Both policies run the same objects at the same placements, and some
# trials are hard for every policy (an object far from the arm, a flat one). The paired difference compares them
# trial by trial, so that shared difficulty cancels and the interval of the difference is narrower than the two
# intervals side by side suggest.
# ### END ANSWER
#
# **Q3.** The validation set is 48 toys with one trial each, not 3 toys with 16 trials each. Why?
#
# ### BEGIN ANSWER
# The claim being tuned is about new *objects*, and objects differ far more from each other than placements of one
# object do: 3 toys would measure those 3 shapes, and a change that happens to suit them would look like progress.
# 48 toys for the same 48 trials spread the measurement over shapes, and the staggered placements still visit
# every cell of the grid three times. The price is that per-object rates are meaningless (one trial each); only
# the mean and the paired differences are read.
# ### END ANSWER
#
# **Going further.** Evaluate the course policy on its training toys (`--objects toys`) for the in-distribution
# rate; run the validation toys with `--execute-steps 1, 4, 8, 16`; collect a second set of demos of new toys and
# ask whether more toys or more demos per toy moves the validation rate (chapter 6).
