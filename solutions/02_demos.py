# %% [markdown]
# # Chapter 2 — Grasp demonstrations: from one toy on the table to a dataset
#
# The LEGO policy learns to grasp by imitation, so it needs demonstrations: trajectories of a Franka Panda
# picking up each toy. The paper collected most of its data by teleoperation, but "grasping individual
# primitives in simulation [was] performed using motion planning" (Sec. 3), in ManiSkill with a Franka arm,
# and it insists on "a diverse set of grasping poses per object". Its simulation set has 2,500 trajectories:
# 10 successful grasps for each of the 250 toys.
#
# Here we automate the whole thing for *every* toy, composite ones included: geometry proposes grasps,
# a motion planner (mplib) makes them collision-free, the simulator checks them, and only successes are kept.
#
# **Objectives.** By the end you can
# - put a toy in the `LegoPick-v1` scene and look through its cameras,
# - state and test the *antipodal* condition for a two-finger grasp under Coulomb friction,
# - choose an approach direction from above, back off to a pre-grasp pose, and rank grasp candidates,
# - say exactly when a pick counts as a success (the paper's 0.3 m lift),
# - collect a small dataset in ManiSkill's trajectory format, render its images by replaying env states,
#   and draw the subsets the scaling studies need.
#
# **Prerequisites.** Chapter 1 (toys), rigid transforms (4x4 matrices), a little mechanics (friction).
#
# **Contents.**
# 1. One toy in the scene ........................................ (worked: cameras and masks)
# 2. When do two fingers hold? .................................. Exercises 2.1, 2.2
# 3. Ranking grasps ............................................. Exercises 2.3, 2.4
# 4. One grasp, end to end ...................................... Exercises 2.5, 2.6
# 5. From grasps to a dataset ................................... Exercise 2.7
# 6. Where the policy will be tested
#
# Run it as a script (`python chapters/02_demos.py`; `LEGO_QUICK=1` for a couple of minutes), as a notebook
# (`lego-min course notebook`), and check your answers with `lego-min grade 2`. Outputs go to
# `$LEGO_DATA/ch02` (default `data/ch02`).

# %%
from __future__ import annotations

import math
import os
import time

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")  # the simulator and the planner are single-threaded anyway

PANDA_MAX_OPENING = 0.08  # metres: each Panda finger travels 0-4 cm
SUCCESS_HEIGHT = 0.3  # metres: the object's centre of mass above the table top (paper)
GRID_OFFSETS = (-0.075, -0.025, 0.025, 0.075)  # the paper's 4x4 evaluation grid, metres

if __name__ == "__main__":
    import torch

    from lego_min.course.figures import pyplot, show  # PNG files always; inline too in a notebook

    plt = pyplot()

    torch.set_num_threads(1)
    from lego_min.paths import data_dir, quick_mode

    QUICK = quick_mode()
    OUT = data_dir() / "ch02"
    OUT.mkdir(parents=True, exist_ok=True)
    print(f"quick mode: {QUICK}; outputs in {OUT}")


# %% [markdown]
# ## 1. One toy in the scene
#
# `lego_min.sim.make_env(ObjectSpec.toy(toy), SceneConfig())` builds ManiSkill's `LegoPick-v1`: a table, the
# Panda at x = -0.615 m looking along +x, and the toy dropped in one of its stable resting poses somewhere in
# a 20 x 20 cm workspace. Two tabletop cameras, *left* and *right*, feed the policy (as in DROID, the
# paper's real set-up); `observe(env)` returns their RGB images, the **target mask** (which pixels are the
# toy: DetPool in chapter 3 needs it) and the 8-D robot state (7 joints + gripper opening).
#
# The controller is `pd_joint_pos`: an action is 8 *absolute* targets, 7 joint angles and one gripper
# value (+1 open, -1 closed). Absolute targets make a planned path trivial to execute and easy to learn.

# %%
if __name__ == "__main__":
    from lego_min.sim import ObjectSpec, SceneConfig, make_env, observe, render_camera_grid
    from lego_min.toys import paper_toy_set

    toys = paper_toy_set()
    toy = toys[240]  # a five-primitive composite
    print(toy.toy_id, toy.n_primitives, "primitives:", [p.kind for p in toy.primitives])
    env = make_env(ObjectSpec.toy(toy), SceneConfig(image_size=128, cameras=("left", "right", "wrist")))
    env.reset(seed=0)
    observation = observe(env)
    print({c: im.shape for c, im in observation.rgb.items()}, "state:", observation.state.round(3))
    plt.imsave(OUT / "cameras.png", render_camera_grid(env, observation))
    print("action space:", env.action_space)
    env.close()

# %% [markdown]
# ![cameras](../data/ch02/cameras.png) — top: left, right and wrist images; bottom: the target mask.

# %% [markdown]
# ## 2. When do two fingers hold?
#
# A parallel gripper touches the object at two points p1, p2 with outward surface normals n1, n2. Finger 1
# pushes along the line from p1 to p2; Coulomb friction with coefficient mu lets the contact force deviate
# from the inward normal by at most atan(mu): the *friction cone*. The pair can squeeze the object in
# equilibrium (an **antipodal** pair) when the line p1 -> p2 lies inside both cones:
#
#     angle(-n1, p2 - p1) <= atan(mu)   and   angle(-n2, p1 - p2) <= atan(mu).
#
# The library finds candidate pairs by sampling a surface point and casting a ray through the object to the
# opposite wall (a small numpy Möller–Trumbore ray caster, `lego_min.sim.grasps.first_hits`), then keeps the
# pairs that pass this test and fit the 8 cm jaw.


# %%
def is_antipodal(p1, n1, p2, n2, friction: float) -> bool:
    """True if contacts (p1, n1) and (p2, n2) (outward unit normals) form an antipodal pair under `friction`."""
    ### BEGIN SOLUTION Exercise 2.1: the antipodal (friction cone) test for two contacts
    ## Hint: the squeeze line between the two contacts must lie inside both friction cones (half-angle atan(mu)).
    ## Code hint: let d = (p2 - p1) / |p2 - p1|. Finger 1 pushes along d, finger 2 along -d.
    ## Code hint: each push must be within atan(friction) of the inward normal: compare cosines with cos(atan(mu)).
    p1, n1, p2, n2 = (np.asarray(v, dtype=float) for v in (p1, n1, p2, n2))
    line = p2 - p1
    length = np.linalg.norm(line)
    if length < 1e-9:
        return False
    d = line / length
    cos_limit = math.cos(math.atan(friction))
    return bool(np.dot(-n1, d) >= cos_limit and np.dot(-n2, -d) >= cos_limit)
    ### END SOLUTION


# %% [markdown]
# A grasp is more than two contacts: the hand must also come from somewhere. The fingers close along the
# *closing* axis c = (p2 - p1)/|p2 - p1|, so the *approach* axis a (the direction the hand travels) must be
# perpendicular to c. From above is safest on a table: among all a ⟂ c, the most vertical one is the
# projection of straight down, a0 ∝ down - (down·c) c. If even a0 is tilted more than the allowed cone
# (we use 40°), no top grasp exists for this pair; e.g. a vertical closing axis can only be reached sideways.


# %%
def top_approach(closing, cone_deg: float = 40.0):
    """The most downward unit approach axis perpendicular to `closing`, or None if it is tilted beyond cone_deg."""
    ### BEGIN SOLUTION Exercise 2.2: the most vertical approach direction for a closing axis
    ## Hint: the most vertical direction perpendicular to the closing axis is 'straight down' with its closing
    ## Hint: component removed.
    ## Code hint: down = (0, 0, -1). Remove its component along the (normalised) closing axis, then normalise.
    ## Code hint: a closing axis (almost) parallel to down leaves nothing: return None. Then check the tilt.
    c = np.asarray(closing, dtype=float)
    c = c / np.linalg.norm(c)
    down = np.array([0.0, 0.0, -1.0])
    a = down - np.dot(down, c) * c
    if np.linalg.norm(a) < 1e-6:
        return None
    a = a / np.linalg.norm(a)
    tilt = math.degrees(math.acos(np.clip(np.dot(a, down), -1.0, 1.0)))
    return a if tilt <= cone_deg else None
    ### END SOLUTION


# %%
if __name__ == "__main__":
    mu = 0.6
    print("a 5 cm wide face pair:", is_antipodal([0, 0, 0], [-1, 0, 0], [0.05, 0, 0], [1, 0, 0], mu))
    print("a 40 deg tilted face:", is_antipodal([0, 0, 0], [-math.cos(0.7), math.sin(0.7), 0], [0.05, 0, 0], [1, 0, 0], mu))
    print("approach for a horizontal closing axis:", top_approach([0, 1, 0]))
    print("approach for a 60 deg tilted closing axis:", top_approach([0, math.cos(math.radians(60)), math.sin(math.radians(60))]))

# %% [markdown]
# ## 3. Ranking grasps
#
# A composite toy has hundreds of antipodal pairs. Which first? The library scores each candidate with four
# terms (see `lego_min.sim.grasps.score_grasp`): how deep inside the friction cones the contacts are, how close
# the **centre of mass** is to the closing line, how vertical the approach is, and how high the fingertips
# are above the table. The centre-of-mass term matters most when lifting: gravity pulls at the centre of mass
# and the fingers must resist the torque m·g·r, where r is the distance from the centre of mass to the line
# through the two contacts (the axis the object would swing about). Small r: no swinging, no slipping.


# %%
def torque_arm(center_of_mass, grasp_center, closing) -> float:
    """Distance (m) from the centre of mass to the closing line through `grasp_center` along `closing`."""
    ### BEGIN SOLUTION Exercise 2.3: distance from the centre of mass to the grasp's closing line
    ## Hint: the torque arm is the distance from a point to a line: remove the offset's component along the line.
    ## Code hint: take the offset v = com - grasp_center and remove its component along the unit closing axis.
    c = np.asarray(closing, dtype=float)
    c = c / np.linalg.norm(c)
    v = np.asarray(center_of_mass, dtype=float) - np.asarray(grasp_center, dtype=float)
    return float(np.linalg.norm(v - np.dot(v, c) * c))
    ### END SOLUTION


# %% [markdown]
# Now the loop that turns contact pairs into grasps, the way `lego_min.sim.grasps.sample_grasps` does it
# (it also scores friction, approach and height; here the torque arm alone ranks). For each pair
# (p1, n1, p2, n2) from the ray caster: it must be antipodal (2.1), fit the open jaw, have a top approach
# (2.2), and lie deep enough for the fingertips: the hand closes at the contacts' midpoint, and the
# fingertips reach `finger_depth` below that point along the approach axis, which must stay above the
# table (z = 0). What is left is sorted by torque arm (2.3), smallest first.


# %%
def grasp_candidates(pairs, center_of_mass, friction: float = 0.6, max_width: float = PANDA_MAX_OPENING,
                     finger_depth: float = 0.01, cone_deg: float = 40.0) -> list[dict]:
    """Grasps two fingers can take from above: one dict per kept pair with `center` (midpoint, (3,)),
    `closing` (unit p1 -> p2), `approach` (unit, from top_approach), `width` (m) and `torque_arm` (m),
    sorted by torque arm (ties keep the order of `pairs`)."""
    ### BEGIN SOLUTION Exercise 2.4: the grasp candidate loop (antipodal test, jaw width, top approach, depth, ranking)
    ## Hint: filter the pairs with the tests you wrote (friction, jaw width, top approach, table), then rank what
    ## Hint: survives.
    ## Code hint: reuse is_antipodal, top_approach and torque_arm; a pair is dropped by the first test it fails.
    ## Code hint: the fingertips sit at center + finger_depth * approach (the approach points down, into the object).
    kept = []
    for p1, n1, p2, n2 in pairs:
        p1, p2 = np.asarray(p1, dtype=float), np.asarray(p2, dtype=float)
        width = float(np.linalg.norm(p2 - p1))
        if width > max_width or not is_antipodal(p1, n1, p2, n2, friction):
            continue
        closing = (p2 - p1) / width
        approach = top_approach(closing, cone_deg)
        if approach is None:
            continue
        center = (p1 + p2) / 2
        if (center + finger_depth * approach)[2] < 0.0:  # the fingertips would go through the table
            continue
        kept.append({"center": center, "closing": closing, "approach": approach, "width": width,
                     "torque_arm": torque_arm(center_of_mass, center, closing)})
    return sorted(kept, key=lambda g: g["torque_arm"])
    ### END SOLUTION


# %%
if __name__ == "__main__":
    # a 4 x 6 x 3 cm box resting on the table: which of its face pairs can a top grasp use?
    half = np.array([0.02, 0.03, 0.015])
    middle = np.array([0.0, 0.0, half[2]])
    faces = [(middle - half[i] * e, -e, middle + half[i] * e, e) for i, e in enumerate(np.eye(3))]
    for g in grasp_candidates(faces, middle):
        print(f"  width {g['width'] * 100:.1f} cm, closing {np.round(g['closing'], 2)}, approach {np.round(g['approach'], 2)}")
    print("(the 3 cm vertical pair has no top approach, so two grasps remain)")

# %%
if __name__ == "__main__":
    from lego_min.sim.demos import object_world_mesh
    from lego_min.sim.grasps import GraspConfig, sample_grasps

    env = make_env(ObjectSpec.toy(toy), SceneConfig(cameras=()), obs_mode="none")
    env.reset(seed=0)
    mesh, com = object_world_mesh(env)
    t0 = time.perf_counter()
    grasps = sample_grasps(mesh, com, table_z=0.0, config=GraspConfig(), rng=np.random.default_rng(0))
    print(f"{len(grasps)} candidates in {time.perf_counter() - t0:.2f}s; best five:")
    for g in grasps[:5]:
        print(f"  width {g.width * 100:.1f} cm  torque arm {torque_arm(com, g.center, g.closing) * 100:.1f} cm  "
              f"score {g.score:.2f}  terms {{{', '.join(f'{k}: {float(v):.2f}' for k, v in g.terms.items() if k not in ('n1', 'n2'))}}}")
    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    surface = mesh.sample(1500)
    ax.scatter(*surface.T, s=1, c="0.6")
    top = grasps[:30]
    for g in top:
        p1, p2 = g.contacts
        ax.plot(*np.stack([p1, p2]).T, c=plt.cm.viridis((g.score - top[-1].score) / max(top[0].score - top[-1].score, 1e-9)))
    ax.scatter(*com, c="red", s=40, label="centre of mass")
    ax.set_title(f"{toy.toy_id}: 30 best contact pairs (yellow = best)")
    ax.legend()
    show(fig, OUT / "grasp_candidates.png")

# %% [markdown]
# **Which of the good grasps should a demo use?** This choice matters more than it looks. A policy trained
# with an L1 loss predicts one action per situation; if the demos of similar toys at similar places close the
# hand at *different* good grasps (another point of the toy, another tilt of up to 40°, the wrist turned by π
# because the jaw is symmetric), the regression lands between them, on no grasp at all. We found this by
# measurement (chapter 5's ladder): a policy handed the object's *true* position and size, on demos that draw
# each grasp at random among the best twelve, still closed the gripper a median 3.9 cm from the object's
# centre (the demos themselves close 1.7 cm from it) and succeeded on a quarter of the validation toys. So the
# kit's demos (1) keep the closing sign that turns the wrist least from its rest angle
# (`GraspConfig.closing_reference`: a grasp and its π-turned twin are one grasp), and (2) in the course
# profile take the best-scoring feasible grasp (`grasp_choice="best"`), so one object state has one grasp to
# imitate. The paper's varied grasps (`grasp_choice="diverse"`) came from teleoperation with 10 demos per toy
# and a ViT-B policy. Measured on the validation toys, (2) did **not** help: DetPool reached 27 % (13/48) on
# diverse demos and 25 % (12/48) on best-grasp demos, a difference well inside the noise. The course profile
# keeps "best" because its committed ycb16 table was measured with it; the lever lies elsewhere (chapter 5).
# Two stricter rules are there to try: `grasp_choice="canonical"` also fixes the closing axis by the object's
# footprint (across a long object, along the rest pose's axis for a round one), and `--approach-cone-deg 5`
# keeps only top-down grasps. Both make the grasp more predictable from the object's state (chapter 5 measures
# by how much), and neither raised DetPool's success on the validation toys.

# %% [markdown]
# ## 4. One grasp, end to end
#
# A grasp pose is a TCP frame whose z axis is the approach and y axis the closing direction (ManiSkill's
# `build_grasp_pose` convention). The arm must not come down on the object sideways, so we first go to a
# **pre-grasp** pose 8 cm *behind* the grasp along its own approach axis, then descend in a straight line,
# close, and lift. `lego_min.sim.planner.ArmPlanner` wraps mplib 0.1.1 (screw motions first, RRTConnect
# when a straight motion is blocked); the object's surface and the table are point-cloud obstacles, except
# that the descent may touch what lies *between* the open fingers.


# %%
def pregrasp_pose(grasp_pose, distance: float):
    """The 4x4 pose `distance` metres back along the grasp pose's approach axis (its z column), same rotation."""
    ### BEGIN SOLUTION Exercise 2.5: a pre-grasp pose from a grasp pose
    ## Hint: back off along the approach axis (the pose's z column) and keep the orientation.
    ## Code hint: the approach axis is grasp_pose[:3, 2]; moving *back* means subtracting distance times it.
    pose = np.array(grasp_pose, dtype=float, copy=True)
    pose[:3, 3] = pose[:3, 3] - distance * pose[:3, 2]
    return pose
    ### END SOLUTION


# %% [markdown]
# When is a pick a success? The paper's rule is a *held* grasp: the object's centre of mass lifted above
# 0.3 m while the gripper holds it. A quick jerk can fling an object above the line for one frame, and a
# finger can knock it upward without holding it, so the env (`lego_min.sim.success`) asks for both
# conditions during `hold_steps` consecutive control steps (5, a quarter of a second).


# %%
def lift_success(heights, grasped, success_height: float = SUCCESS_HEIGHT, hold_steps: int = 5) -> bool:
    """True if for `hold_steps` consecutive steps the object's height (centre of mass above the table, m)
    exceeded success_height *and* the gripper held it (`grasped`, one bool per step)."""
    ### BEGIN SOLUTION Exercise 2.6: the held-lift success predicate
    ## Hint: a success needs both conditions at once, for several consecutive steps: a running count that resets.
    ## Code hint: combine the two conditions per step, then count the longest run of consecutive Trues.
    held = (np.asarray(heights, dtype=float).reshape(-1) > success_height) & np.asarray(grasped, dtype=bool).reshape(-1)
    if hold_steps < 1:
        return False
    run = 0
    for ok in held:
        run = run + 1 if ok else 0
        if run >= hold_steps:
            return True
    return False
    ### END SOLUTION


# %%
if __name__ == "__main__":
    from lego_min.sim.demos import DemoConfig, plan_and_execute
    from lego_min.sim.planner import ArmPlanner

    planner = ArmPlanner(env)
    best = grasps[0].matrix()
    print("grasp TCP position", best[:3, 3].round(3), "-> pre-grasp", pregrasp_pose(best, 0.08)[:3, 3].round(3))
    result = plan_and_execute(env, planner, grasps, DemoConfig())
    heights, grasped = [], []
    if result.success:
        heights = result.env_states["actors"]["target"][1:, 2]  # after each step; actor origin (the env uses the centre of mass)
        grasped = result.grasped_flags
    print(f"demo: {result.reason}, {0 if result.actions is None else len(result.actions)} steps, "
          f"planning {result.plan_seconds:.2f}s, physics {result.sim_seconds:.2f}s, "
          f"held up: {lift_success(heights, grasped, SUCCESS_HEIGHT)}")
    env.close()

# %% [markdown]
# ## 5. From grasps to a dataset
#
# `lego_min.sim.collect_demos(CollectConfig(...))` (also `lego-min collect`) runs this for many toys:
# toys are split over `--shard i/n` jobs and spawned worker processes; each demo of a toy prefers a grasp far
# from the grasps of its earlier demos (diverse grasp poses per object); each success is written at once to
# its own crash-safe file, so an interrupted run resumes where it stopped. The result is ManiSkill's own
# format: `trajectories.h5` (actions, env states) and `trajectories.json` (env kwargs that rebuild each
# scene, reset seeds, `source_type: "motionplanning"`), plus `index.json` and `stats.json`.
#
# Planning needs no pixels. The images are rendered afterwards by **replaying the env states**
# (`lego-min render`): so a dataset can be re-rendered at another resolution or lighting without planning
# again. `DemoDataset` then serves episodes; its `subset` draws the training sets of the paper's scaling
# studies (fewer toys, fewer demos per toy, fewer demos in total) with no I/O.
#
# For scaling curves, subsets must be **nested**: the 2-demos-per-toy set should contain the 1-demo set,
# or the curve mixes "more data" with "different data". Keeping the first k demos of each toy does that.


# %%
def first_k_per_toy(records: list[dict], k: int) -> list[dict]:
    """The records whose demo_index is among the k smallest of their toy_id, in the input order."""
    ### BEGIN SOLUTION Exercise 2.7: nested demos-per-toy subsets
    ## Hint: keep, per toy, the demos with the k smallest demo indices, and keep the records in their original
    ## Hint: order.
    ## Code hint: collect each toy's demo indices, sort them, keep a record if its index is in its toy's first k.
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    by_toy: dict[str, list[int]] = {}
    for r in records:
        by_toy.setdefault(r["toy_id"], []).append(r["demo_index"])
    keep = {toy: set(sorted(indices)[:k]) for toy, indices in by_toy.items()}
    return [r for r in records if r["demo_index"] in keep[r["toy_id"]]]
    ### END SOLUTION


# %%
if __name__ == "__main__":
    from lego_min.sim import CollectConfig, DemoDataset, collect_demos, render_observations
    from lego_min.sim.collect import format_stats
    from lego_min.sim.recording import read_json
    from lego_min.sim.replay import write_demo_video
    from lego_min.toys import save_toys

    # a few toys of every size; quick mode keeps it to a couple of minutes on a laptop
    picks = [0, 70, 90, 160, 240] if QUICK else list(range(0, 250, 10))
    demos_per_toy, image_size = (1, 64) if QUICK else (3, 128)
    save_toys([toys[i] for i in picks], OUT / "toys.json")
    t0 = time.perf_counter()
    dataset_dir = collect_demos(CollectConfig(out=OUT / "demos", toys=str(OUT / "toys.json"),
                                              demos_per_toy=demos_per_toy, workers=1, progress=False))
    plan_s = time.perf_counter() - t0
    stats = read_json(dataset_dir / "stats.json")
    print(format_stats(stats))
    t0 = time.perf_counter()
    render_observations(dataset_dir, image_size=image_size, cameras=("left", "right"), progress=False)
    render_s = time.perf_counter() - t0
    print(f"planning + physics {plan_s:.0f}s, rendering {render_s:.0f}s for {stats['episodes']} demos")

    ds = DemoDataset(dataset_dir, image_size=image_size)
    print(ds)
    episode = ds.load_episode(ds.episode_ids[0])
    print({k: (v.shape if hasattr(v, "shape") else {c: x.shape for c, x in v.items()}) for k, v in episode.items()})
    one = first_k_per_toy(ds.records, 1)
    print(f"first demo of each toy: {len(one)} records; library subset agrees:",
          sorted(r["episode_id"] for r in one) == sorted(ds.subset(demos_per_toy=1).episode_ids))
    video = write_demo_video(dataset_dir, OUT / "demos", image_size=image_size, max_episodes=3)
    print("video:", video)
    strip = np.concatenate([episode["rgb"]["left"][t] for t in np.linspace(0, len(episode["action"]) - 1, 6).astype(int)], axis=1)
    plt.imsave(OUT / "demo_strip.png", strip)

# %% [markdown]
# ![a demo](../data/ch02/demo_strip.png) — six frames of one demo from the left camera.
#
# Reading `stats.json`: a reset counts as an *attempt*; candidate failures say why grasps were rejected
# (`no_grasp`: the toy rests so that nothing fits the 8 cm jaw from above, e.g. a wide plate lying flat;
# `ik_fail`/`plan_fail`: the arm cannot reach the pre-grasp without collision; `approach_fail`: the descent
# would hit the object; `missed`/`slipped`: physics disagreed with the geometry).

# %% [markdown]
# ## 6. Where the policy will be tested
#
# Chapter 5 evaluates zero-shot on YCB objects placed at the paper's 16 grid points: x and y each in
# {-7.5, -2.5, 2.5, 7.5} cm around the workspace centre, with a yaw drawn from a seed, so every method sees
# exactly the same 16 placements. Our demos cover the whole 20 x 20 cm workspace around those points.


# %%
if __name__ == "__main__":
    from lego_min.sim import evaluation_grid

    mine = [(p.x, p.y, p.yaw) for p in evaluation_grid(0)]  # chapter 5 builds this grid itself (exercise 5.2)
    starts = [r["reset_kwargs"]["options"]["placement"] for r in read_json(dataset_dir / "trajectories.json")["episodes"]]
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.scatter([p[0] for p in mine], [p[1] for p in mine], marker="s", label="evaluation grid")
    ax.scatter([s["x"] for s in starts], [s["y"] for s in starts], marker=".", label="demo placements")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=7)
    show(fig, OUT / "placements.png")
    print("done: outputs in", OUT)

# %% [markdown]
# **Next.** Chapter 3 trains the vision encoder on frames of these demos and builds DetPool features from the
# target masks recorded here. For the full dataset: `lego-min collect --toys paper --demos-per-toy 4
# --workers 2 --render --out data/demos` (resumable; `--shard i/n` splits it over a job array).

# %% [markdown]
# ## Questions
#
# Answer each in a few sentences after *Your answer:* (in a notebook, double-click this cell to edit it).
# The reference answers are in `solutions/`.
#
# **Q1.** Why must the squeeze line lie inside *both* friction cones, and what happens to the test as the friction
# coefficient goes to 0?
#
# ### BEGIN ANSWER
# Each finger can only push within its own cone (a force outside it slips), and the two finger forces must be
# equal and opposite along the line between the contacts to hold the object still. So the line must be inside both
# cones. As mu goes to 0 the cones shrink to the normals themselves: only pairs whose normals are exactly opposite
# and aligned with the line pass, and randomly sampled contact pairs essentially never do.
# ### END ANSWER
#
# **Q2.** DART executes the plan plus a smooth joint offset but records the plan's actions. What would the policy
# learn if the executed, perturbed actions were recorded instead?
#
# ### BEGIN ANSWER
# It would learn to reproduce the noise: the labels would say 'move off the plan' in states that are already off
# it. Recording the plan's action in a perturbed state is what makes the demo a recovery lesson: from here, this
# is the way back.
# ### END ANSWER
#
# **Q3.** Why is a demo kept only when the held-lift rule succeeds, not whenever the object ends up above the
# success height?
#
# ### BEGIN ANSWER
# An object can rise without being held: knocked, flipped or flung by a finger. Demos of those would teach the
# policy to hit objects. Keeping only held lifts, with the same rule the evaluation uses, means the policy
# imitates exactly what will be counted as success.
# ### END ANSWER
#
# **Going further.** Collect with `--grasp-choice diverse` and with `best` and compare the demos' closing offsets
# (`python benchmarks/demo_offsets.py DIR`); add DART noise (`--reach-noise 0.05`) and watch a perturbed demo
# recover in its video; set `GraspConfig(friction=0.3)` and count how many toys still give demos.
