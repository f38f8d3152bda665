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
# ## The demonstrator on the same trials
#
# A cloned policy can at best do what its demonstrator does. So before asking why a policy misses, ask how often
# the demonstrator itself lifts the object *on the very trials the policy was given*: `lego-min demonstrator` runs
# the demos' own grasp choice and planner from the object's true pose on exactly the trials of `lego-min eval`
# (the same objects, grid placements, yaws and reset seeds), and `--pair eval_info.json` sets a policy beside it,
# trial for trial. The number to read is the share of the demonstrator's lifts the policy keeps: the part of the
# gap that is the cloning, not the demonstrator.
#
# The demos' grasp choice matters as much as how often it lifts. The `best` grasp is the argmax of a score over
# randomly sampled surface points: where many grasps score alike (every point of a ring's wall) the choice jumps
# with the generator's seed, and a regression of such labels lands between the answers
# (`benchmarks/grasp_divergence.py`). The `rule` grasp (`lego_min.sim.grasp_rule`) draws nothing: top-down, nearest
# the footprint's centre, across its short axis, ties toward the robot, a label that is a function of what the
# cameras see. The lab book with every measurement is `results/labels/README.md`.

# %%
if __name__ == "__main__":
    from pathlib import Path

    from lego_min.paths import REPO_ROOT

    labels_dir = REPO_ROOT / "results" / "labels"
    divergence_file = labels_dir / "grasp-divergence.json"
    if divergence_file.exists():
        print("| grasp choice | toys | centre moves between generator seeds (median / mean cm) | ring toys | toys without a ring |")
        print("|---|---:|---:|---:|---:|")
        for choice, rows in json.loads(divergence_file.read_text())["choices"].items():
            classes = rows["classes"]
            cells = [f"{classes[c]['seed_cm']['median']:.2f} / {classes[c]['seed_cm']['mean']:.2f}"
                     for c in ("all", "ring", "no ring")]
            print(f"| {choice} | {classes['all']['toys']} | " + " | ".join(cells) + " |")
    paired_files = sorted(labels_dir.glob("paired-*.json"))
    if paired_files:
        print("\n| policy | trials | demonstrator | its lifts | policy lifts | kept | share kept | policy alone |")
        print("|---|---|---|---:|---:|---:|---:|---:|")
    for path in paired_files:  # the shipped policy beside its demonstrator (`lego-min demonstrator --pair`)
        paired = json.loads(path.read_text())
        s, objects = paired["summary"], ", ".join(paired["config"]["objects"])
        print(f"| {str(paired['policy']).split('data/runs/')[-1]} | {objects} x {s['trials']} | {paired['config']['grasp_choice']} | "
              f"{s['demonstrator_first']} | {s['policy']} | {s['kept']} | {100 * (s['kept_share'] or 0):.0f} % | "
              f"{s['policy_only']} |")
    # the ladder's rungs on the rule's demos, each beside the same demonstrator on the same trials
    for rung_file in sorted((REPO_ROOT / "results" / "ladder").glob("*.json")):
        rung = json.loads(rung_file.read_text())
        if not isinstance(rung, dict) or not rung.get("demonstrator"):
            continue
        for set_name, s in rung["demonstrator"].items():
            choice = Path(s["file"]).parent.name.split("-val")[0]  # data/demonstrator/<choice>-val-toys/...
            print(f"| {rung['rung']} | {set_name.replace('_', ' ')} x {s['trials']} | {choice} | {s['demonstrator_first']} | "
                  f"{s['policy']} | {s['kept']} | {100 * (s['kept_share'] or 0):.0f} % | {s['policy_only']} |")

# %% [markdown]
# ## The course's recipe, measured once on ycb16
#
# What the rungs above adopted, the course profile now runs: the `rule` grasp's demos, and a policy that predicts
# hand poses relative to where the two cameras' masks put the target (`--action-mode tcp-anchored-mask`,
# `lego_min.policy.anchored_actions`; beyond the paper, which predicts joint targets). The anchor is the
# triangulated centroid of the target's silhouettes at the first frame, the same function of the masks in
# training and in the closed loop, so "go to the object" becomes the zero of the problem instead of a map the
# network must learn from 500 demos. The table is the committed course run (`lego-min pipeline --profile course
# --poolings detpool mean`), each policy beside its demonstrator on the same 256 trials, the paper's policy as
# the course shipped it before as a row (`results/course/README.md` has every command).

# %%
if __name__ == "__main__":
    from lego_min.paths import REPO_ROOT

    course_file = REPO_ROOT / "results" / "course" / "ycb16-paired.json"
    if course_file.exists():
        course = json.loads(course_file.read_text())
        print("| policy (ycb16) | success | 95% CI | demonstrator lifts | kept | share kept | lifts the demonstrator fails |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for row in course["rows"]:
            print(f"| {row['name']} | {row['policy']}/{row['trials']} ({row['pc_success']:.1f}%) | {row['ci'][0]:.1f}-"
                  f"{row['ci'][1]:.1f} | {row['demonstrator_first']} | {row['kept']} | {100 * row['kept_share']:.0f} % | "
                  f"{row['policy_only']} |")
        for pair in course["pairs"]:
            print(f"{pair['a']} - {pair['b']}: {pair['diff']:+.1f} points (95% CI {pair['ci_low']:+.1f} to "
                  f"{pair['ci_high']:+.1f}; {pair['a_only']} trials only the first, {pair['b_only']} only the second)")
        for seeds in course["seeds"]:
            print(f"{seeds['a']} and {seeds['b']} share {seeds['shared']} of their {seeds['a_successes']} and "
                  f"{seeds['b_successes']} successes ({100 * seeds['shared_of_smaller']:.0f} % of the smaller)")

# %% [markdown]
# ## No learning at all: grasp planning on the cameras' depth
#
# A roboticist handed this kit asks first how a learned policy compares with the classical pipeline, which needs
# no demos: look at the object, plan a grasp on what you see, execute it with a motion planner (GPD, Dex-Net and
# Contact-GraspNet are its learned successors; the paper's baselines include ShapeGrasp, an analytic grasp on a
# shape decomposition). `lego-min eval --policy depth-grasp` (`lego_min.policy.evaluation.depth_grasp`) is that
# pipeline built from the kit's own parts. At the first step of a trial it renders the two fixed cameras' depth,
# lifts the target's masked pixels to the world with each camera's intrinsics and pose, drops the table plane,
# and turns the cloud into a surface the grasp tools can cast rays on: a height map, extruded down to the table
# (`lego_min.sim.depth_cloud`; what the cameras cannot see is assumed solid, the usual guess for a partial
# view). The demos' own rule ranks grasps on that surface and the demos' planner executes the first it can
# plan, once. Nothing of the true mesh or pose is read: the planner's obstacles are the observed surface too.
#
# Set beside the demonstrator, which runs the same rule and planner from the *true* mesh, the baseline says what
# seeing the object through two 128-pixel cameras costs; set beside the policies, what learning from 500 toy
# demos buys over no learning. Every row is on the same 256 trials, and each trial's ending is read in the same
# words for all of them (`lego_min.report.ending`): no candidate (no grasp on what was seen), blocked (no motion
# plan), never closed, missed (closed, nothing lifted), slipped (lifted, then lost).
#
# What the committed run shows (`results/course/depth-grasp/README.md` has the commands): the depth planner lifts
# **204 of the 256 ycb16 trials (79.7 %)**, as many as the demonstrator from the true mesh (205), and keeps 201
# of its lifts; the course's DetPool policy lifts 99, mean pooling 115, so no learning at all is ahead by 41 and
# 35 points (paired). Two things explain it. The cameras see enough: two 128-pixel views put 1,000-7,000 points
# on a ycb16 object, within a millimetre of its surface, and the rule only needs the top of the material and the
# sides the fingers meet. And the planner is closed-loop in the one way that matters here: it starts from where
# the object *is*, measured, while the policy must regress a grasp from 500 toy demos and lands 2-5 cm off, the
# "missed" column. Where the baseline loses (52 trials; 50 of them on four objects: the cracker, gelatin and
# potted-meat boxes, on which the demonstrator from the true mesh finds no feasible grasp in 37 trials at all,
# and the mustard bottle), the extruded surface offers a grasp the real shape does not hold: the price of
# guessing what the cameras cannot see. On the validation toys it lifts 72 of 96 (the demonstrator 73) and on the
# validation objects 47 of 48 (the demonstrator 46, the shipped DetPool 35). With the robustness study's box
# prompt instead of the simulator's mask it lifts the same 204: the box only adds table, which the cloud drops. Read it as the bar this kit's learned
# policies have not reached: the paper's own claim is about generalisation from toys in a model that must also
# work where no depth camera and no motion planner are at hand, not about beating a planner in simulation.

# %%
if __name__ == "__main__":
    from lego_min.paths import REPO_ROOT
    from lego_min.report import ENDINGS

    depth_dir = REPO_ROOT / "results" / "course" / "depth-grasp"
    for set_name in ("ycb16", "val-objects", "val-toys"):
        paired_file = depth_dir / f"{set_name}-paired.json"
        if not paired_file.exists():
            continue
        paired = json.loads(paired_file.read_text())
        print(f"\n{set_name}, the same trials:\n")
        print("| policy | success | 95% CI | demonstrator lifts | kept | share kept | " + " | ".join(ENDINGS) + " |")
        print("|---|---:|---:|---:|---:|---:|" + "---:|" * len(ENDINGS))
        for row in paired["rows"]:
            print(f"| {row['name']} | {row['policy']}/{row['trials']} ({row['pc_success']:.1f}%) | {row['ci'][0]:.1f}-"
                  f"{row['ci'][1]:.1f} | {row['demonstrator_first']} | {row['kept']} | {100 * row['kept_share']:.0f} % | "
                  + " | ".join(str(row["endings"][k]) for k in ENDINGS) + " |")
        demonstrator = paired["rows"][0]["demonstrator_endings"]
        print("| the demonstrator (true mesh) | | | | | | " + " | ".join(str(demonstrator[k]) for k in ENDINGS) + " |")
        for pair in paired["pairs"]:
            print(f"{pair['a']} - {pair['b']}: {pair['diff']:+.1f} points (95% CI {pair['ci_low']:+.1f} to "
                  f"{pair['ci_high']:+.1f}; {pair['a_only']} trials only the first, {pair['b_only']} only the second)")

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
    course_dir = REPO_ROOT / "results" / "course-paper"  # the course run before issue 39: best-grasp demos, joint targets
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
# **What the ladder showed** (the full lab book, rung by rung: `results/ladder/README.md`; every number there has
# its file and command in `results/ladder/`). In short:
# - *The inputs are not the limit.* The oracle, fed the object's true state instead of the cameras, grasps no
#   more validation toys than DetPool (25 % against 27 %), and a linear probe reads the object's position from
#   the DetPool features to 1.5 cm. Perfect vision would not fix the course numbers.
# - *Neither are the usual suspects.* A short history (C = 2), noise on the past states, one grasp per object
#   state, a smoother oracle, three times the training, a four times wider policy, hand-pose actions (with or
#   without an anchor on the object), an ensemble, DART recovery data and top-down grasps all stay inside the
#   noise of 48 trials. The validation L1 does not predict the closed-loop success along any of them.
# - *The number of demos is the one lever that moved it*: half the demos (250) lose 16.7 points (95 % CI +2.1 to
#   +33.3), as the paper's own curve gains 11.5 points from 250 to 500.
# - *Where the success goes*: the policy finds the object but misses the last centimetre. A demo's grasp
#   tolerates about 5 mm to 1 cm along the closing axis; the course policies close 2-3 cm above or beside
#   where the demo closed, a finger resting on the object.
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
# fingers 3 cm high, on the object instead of beside it: the height at which the course policies close.
#
# *Slow-descent demos* test that reading: the same toys and seeds, the last move to the grasp stretched to 24
# control steps and 8 steps of waiting before the close (`lego-min pipeline --descent-steps 24
# --grasp-settle-steps 8`), so closing a few steps early closes on a hand that has stopped at the grasp. The
# oracle gained on both validation sets (toys 19/48 against 12/48, everyday objects 12/24 against 10/24); DetPool
# split (toys 12/48 against 14/48, everyday objects 11/24 against 6/24; one encoder for both). And the closing
# height did not move: every one of these policies closes a median 2.7-3.2 cm above the centre of mass, slow
# demos or not, where the demos close 0.8 cm above it. So the miss is where the hand stops, not when it closes:
# the policy's targets end the descent about 3 cm short. For DetPool the two validation sets disagree, so the
# course profile keeps the planner's timing (`results/README.md`, "issue 20"); the slow demos stay an option.
#
# *DAgger* asks the question the other way round: if the policy drifts into states no demo visited, label those
# states. The policy runs on its training toys; at two of the states it reached (the step before it closed the
# gripper, and one from its approach) the env is restored and the demos' planner grasps from there; these episodes
# join the demos, trained on from the takeover step only (the policy's own steps are history, never targets), and
# the policy is retrained (`lego_min.experiments.dagger`, `benchmarks/dagger.py`). One round moved both policies
# the same way on both validation sets, for the first time on this ladder: the oracle from 12/48 to 14/48 toys
# and from 10/24 to 17/24 everyday objects, DetPool from 14/48 to 17/48 and from 6/24 to 7/24. Only the oracle's
# objects reach the edge of the noise, and a second round for the oracle fell back to 8/48 and 8/24, 17 trials
# never closing (`results/ladder/README.md`): not adopted. Why does round 2 hesitate? A first guess: the planner
# takes over as it makes a demo, so from a hand 2-3 cm off it first backs up to a pre-grasp 8 cm away, and the
# policy learns "near the object, go back up". An expert that starts from where the hand is (the good grasp
# nearest it, the rest of the descent only: `--expert near`) gave 17/48 and 13/24 after one round, and 12/48 and
# 17/24 after two, still with 17 trials that never close, so backing off was not it: what both experts teach at
# the step before the policy closed is "not yet", since the expert itself closes later. Labelling that step
# "close here" wherever closing there lifts (`--close-here`) removes the hesitation and brings back the early
# close 2.5 cm off (11/48, 13/24), as dropping that takeover does: DAgger moves *when* the policy closes, not
# how precisely it places the hand. DetPool's own round with the near expert (250 rollouts) repeats the pattern
# with the camera policy: 9/48 toys and 11/24 objects against 14/48 and 6/24, the hand 2.4 cm beside the centre
# of mass instead of 3.2, and 8 toy trials that never close. Nor do demos with more forgiving grasps close the
# gap (`--grasp-choice tolerant`: the oracle 13/48 and 15/24, DetPool 9/48 and 4/24, below its 14/48 and 6/24): the toys' parts are
# 4-7 cm wide in an 8 cm jaw, so most grasps forgive a centimetre at most (`benchmarks/grasp_clearance.py`), and
# the closed loop lands 2-3 cm off. And training ten times longer (100 epochs) grasped less on both sets (8/48,
# 8/24), yet reproduced more of its own training demos from their starts (18/24 against 15/24, closing 0.7 cm
# beside the centre of mass instead of 1.2): the closer the fit, the better on the demos and the worse between
# them (that difference alone is inside the noise). At course scale this points to a generalisation gap, not to
# a loop that loses its own demos.
#
# The paper's own schedule, 900 epochs at batch 512, would take about 11 hours on this CPU. On a GPU it takes
# minutes, and `scripts/paper_length_on_device.py` prepares that run. It packs the course features in float16
# (the same validation loss to 0.1 %, `results/ladder/fp16-features-check.json`), trains within a time budget,
# and brings back checkpoints at 100, 300 and 900 epochs to evaluate here like any rung. Its docstring gives the
# three commands. It has not run yet: this project has not been lent a GPU.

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
