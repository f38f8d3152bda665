# GENERATED FILE: made by `lego-min course build` from solutions/08_dexterous.py; do not edit it by hand.
# Fill in the exercises (each raises NotImplementedError) and check them with `lego-min grade 8`.
# %% [markdown]
# # Chapter 8 (7b) — A second body: the H1-2's dexterous hand
#
# The paper's second real result is a humanoid. A Unitree H1-2 with Inspire RH56DFTP hands (six drives each,
# twelve joints: every drive moves a pair of linked joints), trained from scratch on 500 teleoperated toy
# demonstrations with its left arm and hand, picked up 13 everyday objects in 50.77 % of 65 trials (5 per
# object), where $\pi_0$-FAST finetuned on the same data reached 26.15 % and OpenVLA-OFT 18.46 % (paper, table
# "Results on H1-2 humanoid robot"). Its point is that the recipe carries over: the same toys, the same DetPool
# features, the same transformer, only a different state and action.
#
# This chapter is the deployment chapter's second part (chapter 7 is the Franka). It makes that claim true in
# the kit, and measures how far it holds in simulation. ManiSkill ships the Inspire hand but disables its H1
# humanoid with hands (a simulation bug, noted in its `unitree_h1/h1_dextrous_hand.py`), so the simulated body
# is ManiSkill's *floating* left hand: six base joints (x, y, z and three turns) stand for the arm's reach, then
# the hand's six drives. On the real robot (`lego-min deploy --robot h12`) the base's pose becomes the left arm's
# seven joints by inverse kinematics, and the drives become Unitree's hand commands.
#
# What changes between the two bodies, and where the code keeps it:
#
# | | Panda (chapters 2-7) | Inspire hand (this chapter) | where |
# |---|---|---|---|
# | state | 7 arm joints + finger opening (m): 8 | 6 base joints + 6 drive angles: 12 | `Embodiment.state_joints` |
# | action | 7 joint targets + gripper command (+1 / -1): 8 | 6 base targets + 6 drive targets (rad): 12 | `Embodiment.action_joints` |
# | closing | one binary command, sent as its sign | six continuous drives, sent as regressed | `closing_dims`, `binary_closing` |
# | held | ManiSkill's two-finger grasp check | the object touches the thumb *and* a finger | `contact_links` |
# | demos | motion planner + antipodal grasps | a scripted tilted pinch from the object's footprint | `lego_min.sim.hand_demos` |
# | robot | DROID's joint commands | Unitree's arm and hand topics | `lego_min.deploy.h12` |
#
# Everything else (toys, cameras, DetPool, the policy, training, the evaluation grid, the success line at 0.3 m)
# is shared: the policy reads the layout from the checkpoint, never from a Panda constant.
#
# **Objectives.** By the end you can describe a body to the kit (its state and action layout), turn a hand pose
# into a floating base's joints and back, choose a hand grasp from an object's footprint, say what a position
# drive's torque cap and the springs behind a hand's coupled joints do to a small hand in simulation, and map the
# policy's drives onto the real hand's commands.
#
# **Prerequisites.** Chapter 2 (demos, grasps from geometry), chapter 4 (the policy's state and action), chapter
# 7 (the deploy loop and its safety layer); rotation matrices.
#
# **What you implement**
# 1. the policy's state from the simulated agent's joints, for either body (8.1),
# 2. the env's action from the policy's, the held joints filled in (8.2),
# 3. a floating base's joints from a hand pose: the inverse of its kinematics (8.3),
# 4. the grasp direction from an object's footprint (8.4),
# 5. a position drive's torque and the push it gives a fingertip (8.5),
# 6. the policy's drive angles as Unitree's hand commands (8.6).
#
# Then we run the scripted grasp with ManiSkill's hand and with the kit's, and read the measured tables: grasp
# success per torque limit, by toy complexity, the hand's course-scale policies on the validation toys and on
# ycb16, why a quarter of their trials broke the simulation, and the demonstrator on the policies' own trials.
# The chapter trains nothing; with `LEGO_QUICK=1` it is the same (about 15 seconds, most of it the three grasps).
# Outputs go to `data/ch08/`.

# %%
from __future__ import annotations
from lego_min.course.reference import exercise  # LEGO_REFERENCE=1 runs the exercises you have not solved yet on the reference answers

import json
import math

import numpy as np

from lego_min.sim.embodiment import INSPIRE_LEFT, PANDA, Embodiment, floating_hand_pose
from lego_min.sim.embodiment import _pose_matrix  # x, y, z, qw, qx, qy, qz -> 4x4 (given)
from lego_min.sim.h12 import SIM_DRIVE_CLOSED, SIM_DRIVES, UNITREE_DRIVES

# %% [markdown]
# ## 8.1 The state: the joints the policy reads, picked by name
#
# A simulated agent lists its active joints in its own order (ManiSkill's, from the URDF); the policy reads a
# state in the body's order (`Embodiment.state_joints`). For the hand that is a pick by name: its 20 active joints
# include the two wrist joints held still and eight coupled finger joints that ManiSkill moves as mimics of the
# drives, and the policy sees only the six base joints and six drives. The Panda is the one body with a rule of its
# own: its state's last number is the gripper's *opening*, the sum of its two finger joints (each moves 0-4 cm),
# because that is what a real gripper reports.


# %%
@exercise('8.1')
def policy_state(body: Embodiment, joint_names: list[str], qpos: np.ndarray) -> np.ndarray:
    """The policy's state (float32, body.state_dim numbers) from the agent's joint positions `qpos`, given in the
    agent's order `joint_names`. Panda: its first 7 joints, then the sum of joints 7 and 8 (the two fingers).
    Any other body: the positions of `body.state_joints`, in that order, found by name."""
    ## Hint: build a name -> index map of the agent's joints once; the body's own list says the order.
    raise NotImplementedError("Exercise 8.1: the policy's state from the agent's joints, by name (the Panda: the finger opening)")


# %% [markdown]
# ## 8.2 The action: what the policy sends, in the controller's order
#
# The other way round. The env's controller takes one target per controlled joint in *its* order, and some of
# them the policy never commands: the hand's two wrist joints, held at 0 (`Embodiment.held_joints`), because the
# paper's H1-2 policy commands the arm and the hand's drives only. An action of the wrong width is the classic
# bug of a second body (a Panda checkpoint served to the hand, a hard-coded 8): refuse it with the body's name and
# both counts, so the message says what went wrong.


# %%
@exercise('8.2')
def env_action(body: Embodiment, action: np.ndarray, controller_joints: list[str]) -> np.ndarray:
    """The env's action (float32) from the policy's `action` (body.action_dim numbers). Panda: unchanged.
    Any other body: one number per name of `controller_joints`, in that order: the action's number for a joint of
    `body.action_joints`, `body.held_joints[name]` for the others. Raises ValueError naming the body, the expected
    and the given count when the action does not have body.action_dim numbers."""
    ## Hint: check the width first, for both bodies; then a dict from joint name to commanded value fills the rest.
    raise NotImplementedError("Exercise 8.2: the env's action, held joints filled in, the wrong width refused by name")


# %% [markdown]
# ## 8.3 A floating base: from a hand pose to six joints
#
# The demos plan in the world: "put the hand *there*, turned *so*". The floating base moves by six joints: three
# slides along the axes of its frame (which sits at `body.base_pose`) and then three turns, about x, then about
# the new y, then about the new z: the rotation $R_x(a)\,R_y(b)\,R_z(c)$. The hand link hangs from the last turn by
# a fixed transform (`body.root_to_hand`). So, with $B$ the base frame and $H_0$ the fixed transform,
#
# $$ T_\text{hand} = B \begin{bmatrix} R_x(a) R_y(b) R_z(c) & (x, y, z)^\top \\ 0 & 1 \end{bmatrix} H_0 , $$
#
# and the inverse peels $B$ and $H_0$ off and reads the angles from the rotation left in the middle,
#
# $$ R_xR_yR_z = \begin{bmatrix} c_b c_c & -c_b s_c & s_b \\ \cdot & \cdot & -s_a c_b \\ \cdot & \cdot & c_a c_b \end{bmatrix}
#    \;\Rightarrow\; b = \arcsin r_{02},\quad a = \operatorname{atan2}(-r_{12}, r_{22}),\quad c = \operatorname{atan2}(-r_{01}, r_{00}). $$
#
# Three angles can describe one rotation in two ways; taking $b \in [-\pi/2, \pi/2]$ keeps the hand's turns near
# its home (all zero), so that a demo's joints change smoothly and the policy regresses a smooth signal. Near
# $b = \pm\pi/2$ the first and last axes line up (gimbal lock): the demos stay far from it.
# `floating_hand_pose(body, joints)` (given) is the forward direction.


# %%
@exercise('8.3')
def floating_base_joints(body: Embodiment, hand_pose: np.ndarray) -> np.ndarray:
    """The six base joints (x, y, z, a, b, c) that put a floating body's hand link at the 4x4 world `hand_pose`:
    floating_hand_pose(body, result) == hand_pose, with b in [-pi/2, pi/2]."""
    ## Hint: undo the two fixed transforms first (one on each side), then read the slides from the translation
    ## Hint: and the three angles from the rotation as the formula above says.
    raise NotImplementedError("Exercise 8.3: the floating base's six joints from a hand pose (x, y, z, then Rx Ry Rz)")


# %% [markdown]
# ## 8.4 Where to grasp: across the footprint's short side
#
# The Panda's demos search antipodal contact pairs on the mesh (chapter 2). A five-fingered hand has no two jaws,
# and a search over its grasps is a research problem of its own; the kit's scripted grasp is a **tilted pinch**
# (`lego_min.sim.hand_demos`): the thumb's tip against the index and middle fingertips, the hand tilted so that the
# line between the open tips lies level, across the object at mid-height. What has to come from the object is the
# direction of that line: across the footprint's *short* side, where the object is narrowest, so the opening of
# about 11 cm spans the most objects. The footprint's axes are the principal axes of the object's points seen from
# above (their x, y only): the eigenvector of the smallest eigenvalue of their 2x2 scatter matrix is the short axis.
# A line has two directions; the one with +x in it (away from the hand's side of the table) keeps the wrist from
# turning over, so the angle is wrapped into $[-\pi/2, \pi/2)$.


# %%
@exercise('8.4')
def grasp_yaw(points: np.ndarray) -> float:
    """The angle (rad, in [-pi/2, pi/2)) of the footprint's short axis of `points` (N, 3): the eigenvector of the
    smallest eigenvalue of the centred x-y scatter matrix, as atan2(y, x), wrapped into [-pi/2, pi/2)."""
    ## Hint: centre the x, y coordinates, form the 2x2 scatter matrix, and take the eigenvector of the smaller eigenvalue.
    raise NotImplementedError("Exercise 8.4: the pinch line's direction, across the footprint's short axis")


# %% [markdown]
# ## 8.5 Why the first hand threw what it held: a position drive's torque
#
# A joint in position control is a spring with a damper toward its target, $\tau = k_p (q^\ast - q) - k_d \dot q$,
# cut off at the drive's force limit $\tau_\text{max}$. ManiSkill drives the Inspire hand's six joints with
# $k_p = 1000$ N m/rad up to $\tau_\text{max} = 20$ N m. A finger closing on an object stops well short of its
# target (a few tenths of a radian), so it pushes with the full 20 N m; on a finger link of 3-8 g, about 4 cm from
# its joint, that is a push of some 500 N at the tip. A real RH56DFX's fingers push with 6-13 N at full force
# (the index 7 N, the thumb's bend 13 N, measured with a force meter by the Correll lab's `rh56_controller`). The
# first hand demos closed on the object and then threw it a metre or more away: the kit capped the drives at
# 0.1 N m (`Embodiment.drive_force_limit`, a 2.5 N push at a 4 cm lever), and four times as many grasps held
# (`results/hand/finger-force.json`). The cap was half the story; the other half, the springs that couple the
# fingers' joints, comes at the end of this chapter. The cap stays for what it is: forces of the real hand's order.

# %%
@exercise('8.5')
def drive_torque(stiffness: float, damping: float, target: float, position: float, velocity: float,
                 force_limit: float) -> float:
    """A position drive's torque (N m): stiffness * (target - position) - damping * velocity, clipped to
    [-force_limit, force_limit]."""
    ## Hint: the spring and the damper first, then the cut-off on both sides.
    raise NotImplementedError("Exercise 8.5: a position drive's torque, cut off at its force limit")


def fingertip_push(torque: float, lever_arm: float) -> float:
    """The force (N) a joint torque gives at a fingertip `lever_arm` metres away (given)."""
    return abs(torque) / lever_arm


# %% [markdown]
# ## 8.6 The real hand: Unitree's drive commands
#
# On the H1-2 the hand listens on Unitree's `rt/inspire/cmd` topic: 12 drives (the right hand's ids 0-5, the
# left's 6-11), each a normalised position in [0, 1], **1 open and 0 closed**, in the order pinky, ring, middle,
# index, thumb bend, thumb rotation (`UNITREE_DRIVES`). The policy's drives are angles in the simulator's order
# thumb rotation, thumb bend, index, middle, ring, pinky (`SIM_DRIVES`), 0 open and negative closed, down to
# `SIM_DRIVE_CLOSED` fully closed. So the mapping is a reorder and a rescale, clipped to the hand's range: a
# policy that overshoots its closed angle must not send a number the hand cannot take. Getting the order wrong is
# not a crash but a hand that curls its pinky when asked for the thumb: a test against example messages
# (`tests/test_h12.py`) is the only place it is caught before the robot.


# %%
@exercise('8.6')
def drives_to_unitree(drives: np.ndarray) -> np.ndarray:
    """The policy's 6 drive angles (rad, SIM_DRIVES order) -> Unitree's 6 normalised targets (UNITREE_DRIVES
    order, 1 open, 0 closed): 1 - angle / closed angle, clipped to [0, 1]. Raises ValueError unless 6 values."""
    ## Hint: the closed fraction of each drive is its angle over its closed angle (both negative); then reorder by name.
    raise NotImplementedError("Exercise 8.6: the policy's drive angles as Unitree's normalised hand targets, reordered")


# %% [markdown]
# ## Check your functions on hand cases

# %%
if __name__ == "__main__":
    names = ["left_hand_wrist_pitch_joint", *INSPIRE_LEFT.state_joints[::-1], "left_hand_wrist_yaw_joint"]
    qpos = np.arange(len(names), dtype=float)
    state = policy_state(INSPIRE_LEFT, names, qpos)
    print(f"the hand's state: {state.shape[0]} numbers, its first (root_x) at agent index {int(state[0])}")
    print(f"the Panda's state from 9 joints 0..8: last number (the opening) {policy_state(PANDA, [], np.arange(9.0))[-1]:g}")
    controller = ["left_hand_wrist_pitch_joint", *INSPIRE_LEFT.action_joints, "left_hand_wrist_yaw_joint"]
    sent = env_action(INSPIRE_LEFT, np.ones(12), controller)
    print(f"the env's action: {sent.shape[0]} numbers, the held wrist joints at {sent[0]:g} and {sent[-1]:g}")
    try:
        env_action(INSPIRE_LEFT, np.ones(8), controller)
    except ValueError as error:
        print(f"a Panda-sized action is refused: {error}")
    joints = np.array([0.05, -0.02, 0.10, 0.3, -0.4, 1.2])
    back = floating_base_joints(INSPIRE_LEFT, floating_hand_pose(INSPIRE_LEFT, joints))
    print(f"base joints -> hand pose -> base joints: largest error {np.abs(back - joints).max():.1e}")
    bar = np.array([[x, y, z] for x in (-0.06, 0.06) for y in (-0.02, 0.02) for z in (0.0, 0.03)])
    turned = bar @ np.array([[math.cos(0.5), math.sin(0.5), 0], [-math.sin(0.5), math.cos(0.5), 0], [0, 0, 1]])
    print(f"a 12 x 4 cm bar turned by 0.5 rad: pinch line at {grasp_yaw(turned):+.3f} rad (across it: {0.5 - math.pi / 2:+.3f})")
    for limit in (20.0, 0.1):
        torque = drive_torque(1000.0, 100.0, target=-1.0, position=-0.6, velocity=0.0, force_limit=limit)
        print(f"a finger stopped 0.4 rad short of its target, drive capped at {limit:g} N m: {torque:+.2f} N m, "
              f"{fingertip_push(torque, 0.04):.1f} N at a 4 cm fingertip")
    print("Unitree targets, open:", np.round(drives_to_unitree(np.zeros(6)), 2),
          "closed:", np.round(drives_to_unitree(SIM_DRIVE_CLOSED), 2),
          "index half closed:", np.round(drives_to_unitree([0, 0, -0.67, 0, 0, 0]), 2))

# %% [markdown]
# ## The grasp, with ManiSkill's hand and with the kit's
#
# The same scripted tilted pinch on a 5 x 8 cm cylinder, three times: the hand as ManiSkill ships it (drives at
# 20 N m, the mimic joints' tendons as SAPIEN builds them, stiffness $10^5$ and undamped), the same drives with the
# kit's damped tendons, and the kit's body (0.1 N m and the damped tendons). `LegoPick-v1` applies both settings of
# the body every time it loads the hand, since a new object rebuilds the scene and the hand with it. We print where
# the object is after the lift and whether the env's success rule (above 0.3 m, touching the thumb and a finger,
# 5 steps in a row) held. The env is the real one: ManiSkill, SAPIEN's physics, no cameras (the grasp needs none).

# %%
if __name__ == "__main__":
    import dataclasses

    from lego_min.paths import REPO_ROOT, data_dir
    from lego_min.sim.env import Placement, SceneConfig, make_env
    from lego_min.sim.hand_demos import HandGraspConfig, execute_hand_grasp
    from lego_min.sim.objects import ObjectSpec
    from lego_min.toys import Primitive, Toy

    out_dir = data_dir() / "ch08"
    out_dir.mkdir(parents=True, exist_ok=True)
    cylinder = ObjectSpec.toy(Toy(toy_id="cylinder5x8", seed=0, color="red",
                                  primitives=[Primitive("cylinder", {"diameter": 0.05, "height": 0.08})]))
    bodies = {"ManiSkill's hand (20 N m, SAPIEN's tendons)": dataclasses.replace(INSPIRE_LEFT, drive_force_limit=20.0, coupling_tendon=None),
              "20 N m, damped tendons": dataclasses.replace(INSPIRE_LEFT, drive_force_limit=20.0),
              "the kit's body (0.1 N m, damped tendons)": INSPIRE_LEFT}
    for name, body in bodies.items():
        env = make_env(cylinder, SceneConfig(cameras=()), embodiment=body, obs_mode="none")
        env.reset(seed=0, options={"placement": Placement(0.02, -0.01, 0.4)})
        actions, states, success, held, point = execute_hand_grasp(env, HandGraspConfig())
        where = np.asarray(env.unwrapped.obj.pose.p).reshape(-1)
        print(f"{name}: held at {int(held.sum())} of {len(actions)} steps, success {bool(success.any())}; "
              f"the object ends at ({where[0]:+.2f}, {where[1]:+.2f}, {where[2]:+.2f}) m")
        env.close()

# %% [markdown]
# How often that happens, measured: first with SAPIEN's tendons, the way the kit found the cap
# (`python benchmarks/hand_finger_force.py --out results/hand/finger-force.json`, 8 minutes: a 4 cm cube, a 5 cm
# sphere, the cylinder and a 12 x 4 x 3 cm bar, 2 placements, two grasp families): lifts, and throws (the object
# flung more than a metre), per drive torque limit; then the tilted pinch again with the damped tendons.

# %%
if __name__ == "__main__":
    from lego_min.course.figures import pyplot, show

    results = REPO_ROOT / "results" / "hand"
    force = json.loads((results / "finger-force.json").read_text())
    print("| grasp | torque limit (N m) | lifted | thrown |")
    print("|---|---:|---:|---:|")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.4))
    families: dict[str, list] = {}
    for row in force["rows"]:
        print(f"| {row['family']}, SAPIEN's tendons | {row['finger_force_limit_nm']:g} | {row['successes']}/{row['trials']} | {row['flung']} |")
        families.setdefault(row["family"], []).append((row["finger_force_limit_nm"], 100 * row["successes"] / row["trials"]))
    for family, points in families.items():
        points.sort()
        ax.plot([p[0] for p in points], [p[1] for p in points], "o-", label=f"{family}, SAPIEN's tendons")
    damped = {}
    for limit in (20.0, 0.1):
        file = results / f"tilted-pinch-damped-tendons-{limit:g}.json"
        if file.exists():
            row = json.loads(file.read_text())
            damped[limit] = 100 * row["successes"] / row["trials"]
            print(f"| tilted-pinch, damped tendons | {limit:g} | {row['successes']}/{row['trials']} | "
                  f"{sum(o['flung'] for o in row['by_object'].values())} |")
    if damped:
        ax_points = sorted(damped.items())
        ax.plot([p[0] for p in ax_points], [p[1] for p in ax_points], "s--", label="tilted-pinch, damped tendons")
    ax.axvline(20.0, color="tab:gray", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("drive torque limit (N m; ManiSkill's: 20)")
    ax.set_ylabel("lifted (%)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    show(fig, out_dir / "finger_force.png", dpi=120)

# %% [markdown]
# ## The demos: the pinch by toy complexity
#
# Chapter 2 reported the Panda's grasp success per attempt by the number of primitives; here is the hand's, on the
# same 250 course toys (the course pipeline with `--embodiment inspire_left`), collected at 0.1 N m with SAPIEN's
# tendons, as the kit first did it (`results/hand/course-demos-sapien-tendons.json`); the end of this chapter
# collects them again.

# %%
if __name__ == "__main__":
    def print_hand_demos(runs: dict[str, str]) -> None:
        """One row per collection of the hand's course demos (a results/hand/course-demos*.json file each)."""
        print("| tendons | attempts lifted | toys with no demo | demos (extra) | minutes | lifted per attempt, 1-5 primitives |")
        print("|---|---:|---:|---:|---:|---|")
        for name, file in runs.items():
            demos = json.loads((results / file).read_text())
            totals = demos["totals_main_pass"]
            rates = " / ".join(f"{100 * row['success_rate']:.0f}" for row in demos["success_per_attempt_by_n_primitives"].values())
            print(f"| {name} | {totals['successes']}/{totals['attempts']} ({100 * totals['successes'] / totals['attempts']:.0f} %) | "
                  f"{demos['toys_without_a_demo']} of 250 | {demos['episodes']} ({demos['extra_episodes']}) | "
                  f"{demos['seconds'] / 60:.0f} | {rates} % |")

    print_hand_demos({"SAPIEN's": "course-demos-sapien-tendons.json"})

# %% [markdown]
# A fifth of the attempts lift, and the toys of four and five primitives half as often as single primitives:
# the pinch takes a toy at its centre of mass, which for a branched toy is often between two parts, where there is
# nothing to pinch. Most failures are slips (the tips close on the object and it slides out as the hand lifts),
# not misses. The 500 demos therefore come from 149 toys, 176 of them extra demos of toys that lifted: a narrower
# training set than the Panda's 243 toys.
#
# ## The hand's policies, at course scale
#
# `lego-min pipeline --profile course --embodiment inspire_left --poolings detpool mean --episodes-per-object 4`:
# the Panda's course recipe unchanged (MAE 1,000 steps, the mini policy, 10 epochs) on the hand's 500 demos; the 48
# validation toys, and a ycb16 transversal of 4 placements per object (64 trials).
# `results/hand/course-sapien-tendons/`.

# %%
if __name__ == "__main__":
    from lego_min.policy.stats import wilson_interval

    def print_hand_policies(runs: dict[str, str]) -> None:
        """One row per course run (a folder under results/hand/) and pooling: both test sets and the NaN trials."""
        print("| run | pooling | validation toys | ycb16 | 95 % CI | trials whose state became NaN |")
        print("|---|---|---:|---:|---:|---:|")
        for name, folder in runs.items():
            for pooling in ("detpool", "mean"):
                val = json.loads((results / folder / "eval-val" / pooling / "eval_info.json").read_text())["per_episode"]
                test = json.loads((results / folder / "eval" / pooling / "eval_info.json").read_text())["per_episode"]
                wins = sum(e["success"] for e in test)
                lo, hi = wilson_interval(wins, len(test))
                print(f"| {name} | {pooling} | {sum(e['success'] for e in val)}/{len(val)} | {wins}/{len(test)} "
                      f"({100 * wins / len(test):.1f} %) | {100 * lo:.0f}-{100 * hi:.0f} | {sum(bool(e.get('diverged')) for e in test)} |")

    print_hand_policies({"SAPIEN's": "course-sapien-tendons"})
    print("the paper's real H1-2 (13 objects x 5 trials): 50.77 %; pi0-FAST 26.15 %, OpenVLA-OFT 18.46 %")

# %% [markdown]
# Far from the paper, and for reasons this chapter can name. The hand's demos lift a fifth of their attempts, so
# the policy learns from grasps that are themselves marginal, on 149 toys; the validation toys are grasped about as
# often as the demos' own attempts succeed (8 and 7 of 48), and DetPool and mean pooling cannot be told apart. On
# ycb16 the hand grasps 2 of 64, and in a quarter of the trials the simulation itself broke: the state turned NaN
# (the trial ends there as a failure, `eval_info.json`'s `diverged`), every time at step 48, the first replan after
# the closing. The paper's H1-2 policy learnt from 500 *teleoperated* demos, each a grasp a person chose and that
# worked; a scripted pinch is the part of this body the kit has not yet made good.
#
# ## Why the simulation broke: the tendons behind the mimic joints
#
# Five of the hand's drives move more than one joint: each finger's base joint is driven and its middle joint
# follows it, and the thumb's bend moves two more joints of the thumb; the URDF writes each follower as a *mimic*
# joint (six in all). SAPIEN builds each mimic pair as a PhysX fixed tendon, a spring between the two
# joints of stiffness $10^5$ and no damping. Followed step by step on a grasp pressed into the object, the coupled
# joints of the 3-8 g fingers rattle at PhysX's joint speed limit (100 rad/s) already during the descent, and once
# a finger is squeezed against the object the velocities grow to $10^9$ and then NaN within five steps.
# `benchmarks/hand_divergence.py` places the scripted pinch where a cloned policy lands (2-4 cm too low, 2 cm along
# the pinch line) on the 48 validation toys: with SAPIEN's tendons, and with tendons as stiff and as damped as the
# finger drives themselves ($10^3$ and $10^2$, `Embodiment.coupling_tendon`, built by `lego_min.sim.tendons`).

# %%
if __name__ == "__main__":
    runs = {"SAPIEN's tendons (1e5, undamped)": "divergence-sapien-tendons.json",
            "the body's tendons (1e3, damped 1e2)": "divergence.json"}
    loaded = {name: json.loads((results / file).read_text()) for name, file in runs.items() if (results / file).exists()}
    if len(loaded) == 2:
        shifts = list(next(iter(loaded.values()))["by_shift"])
        print("| grasp placed | " + " | ".join(f"{name}: lifted, NaN" for name in loaded) + " |")
        print("|---|" + "---:|" * len(loaded))
        for shift in shifts:
            cells = [f"{r['by_shift'][shift]['successes']}/{r['by_shift'][shift]['trials']}, {r['by_shift'][shift]['diverged']}"
                     for r in loaded.values()]
            print(f"| {shift} | " + " | ".join(cells) + " |")
    else:
        print(f"not measured yet: `python benchmarks/hand_divergence.py` writes {results / 'divergence.json'}")

# %% [markdown]
# With SAPIEN's tendons the scripted pinch never breaks where it was scripted to go, and breaks in up to a quarter of
# the trials where a policy lands; with the damped tendons it never breaks, and lifts as often or more. The same
# tendons were behind the throws of 8.5: with them damped, the tilted pinch lifts 108 of 108 primitives at
# ManiSkill's 20 N m (4 of 108 before), 103 at the kit's 0.1 N m (79 before). Neither
# more damping on the coupled joints, a cap on their speed, a slower depenetration, nor a weaker push of the base
# helped (`results/hand/divergence-*.json`); the fingers' drive torque at ManiSkill's 20 N m made it twice as bad.
# The hand's course demos and policies above were collected, trained and evaluated before this fix: with grasps that
# now hold nearly every primitive, collecting them again is the next measurement.
#
# ## The course demos again, with damped tendons
#
# The same command, the same 250 toys and seeds, the body's tendons (`results/hand/course-demos.json`):

# %%
if __name__ == "__main__":
    print_hand_demos({"SAPIEN's": "course-demos-sapien-tendons.json", "damped": "course-demos.json"})
    pinch = {cap: json.loads((results / f"tilted-pinch-toys-{cap}.json").read_text()) for cap in ("0.1", "0.25", "0.5", "20")}
    print("the collection's pinch on 40 course toys x 2 placements, by torque cap (N m): "
          + ", ".join(f"{cap}: {r['successes']}/{r['trials']}" for cap, r in pinch.items()))

# %% [markdown]
# The fix that made the primitives lift barely moves the toys: 155 toys give a demo instead of 149, and fewer
# attempts lift than before (18 % against 20 %). Per attempt is the wrong unit to read it in, though: the 155 toys
# that lift at all lift at 57 % of their attempts, and the 95 that never lift spend 12 attempts each, two thirds of
# all attempts. What decides is the toy, not the attempt, and not the force either: on 40 of these toys the
# collection's pinch lifts the same 39 of 80 at every torque cap from 0.1 N m to ManiSkill's 20
# (`benchmarks/hand_grasp_families.py --family tilted-pinch --toys ...`), the object held when the hand has closed
# in nine trials of ten and slipping out as it rises; a deeper squeeze lifts 43. One-primitive toys lift 26 of 34,
# toys of two to five primitives 13 of 46: a pinch placed at the centre of mass of a branched toy holds the edge of
# one part, and the toy turns out of it as it is lifted. The hand's demos now wait on a grasp that chooses *where*
# to pinch a toy (a part it can close around, as the Panda's antipodal sampler does), not on the physics.
#
# And the policies trained on these demos, the same recipe and evaluation as before:

# %%
if __name__ == "__main__":
    print_hand_policies({"SAPIEN's": "course-sapien-tendons", "damped": "course"})

# %% [markdown]
# With the same kind of demos, the closed loop changed: no trial breaks the simulation any more, DetPool grasps 14
# of 48 validation toys (8 before) and 13 of 64 ycb16 trials (2 before), and on the validation toys it is well above
# mean pooling (2 of 48), though on ycb16 the two are close (11 of 64; 5 trials grasped by DetPool alone, 3 by
# mean pooling alone). The NaN states had cost
# the old policies most of their grasps. The paper's real H1-2 reaches 51 %, and the kit's target is 40 %: where the
# rest is lost, the demos say first (a pinch that holds branched toys 13 times in 46).
#
# ## The whole grid, and the demonstrator on the same trials
#
# The transversal is a quarter of the grid. The same command without `--episodes-per-object 4` collects the demos
# again (the collection is not repeatable bit for bit), trains again and evaluates every ycb16 object at all 16
# placements: `lego-min pipeline --profile course --embodiment inspire_left --poolings detpool mean`,
# `results/hand/course-grid/`. Beside it, the demonstrator itself: `benchmarks/hand_scripted_ceiling.py` runs the
# collection's tilted pinch, placed from the object's true pose, once on each of the evaluation's trials (the same
# placements, yaws and reset seeds). A policy cloned from these demos has only ever seen this grasp lift an object.

# %%
if __name__ == "__main__":
    print_hand_policies({"damped, full grid": "course-grid"})

    def trials_by_placement(path) -> dict:
        """(object, placement) -> success, for an eval_info.json or a hand_scripted_ceiling.py file (one grid round)."""
        data = json.loads(path.read_text())
        rows = data.get("per_episode") or data["trials"]
        return {(r["object_id"], r["placement"]): bool(r.get("success", r.get("scripted_success"))) for r in rows}

    def print_demonstrator_beside_policies(sets: dict[str, tuple[str, str]]) -> None:
        """One row per test set and pooling: the scripted grasp and the policy on the very same trials."""
        print("| test set | pooling | trials | demonstrator lifts | policy lifts | both | policy alone |")
        print("|---|---|---:|---:|---:|---:|---:|")
        for label, (scripted_file, eval_folder) in sets.items():
            scripted = trials_by_placement(results / scripted_file)
            for pooling in ("detpool", "mean"):
                policy = trials_by_placement(results / "course-grid" / eval_folder / pooling / "eval_info.json")
                demo = sum(scripted[k] for k in policy)
                wins = sum(policy.values())
                both = sum(policy[k] and scripted[k] for k in policy)
                print(f"| {label} | {pooling} | {len(policy)} | {demo} | {wins} | {both} | {wins - both} |")

    print_demonstrator_beside_policies({"validation toys": ("scripted-val-toys.json", "eval-val"),
                                        "ycb16": ("scripted-ycb16.json", "eval")})
    scripted = json.loads((results / "scripted-ycb16.json").read_text())["per_object"]
    policies = {p: json.loads((results / "course-grid" / "eval" / p / "eval_info.json").read_text())["per_object"]
                for p in ("detpool", "mean")}
    print("| ycb16 object | demonstrator | DetPool | mean pooling |")
    print("|---|---:|---:|---:|")
    for name, row in scripted.items():
        print(f"| {name} | {row['scripted']}/{row['trials']} | {policies['detpool'][name]['n_success']}/16 "
              f"| {policies['mean'][name]['n_success']}/16 |")

# %% [markdown]
# On the whole grid DetPool grasps 55 of 256 ycb16 trials (21.5 %, 95 % CI 17-27) and mean pooling 37 (14.5 %,
# 11-19): DetPool ahead by 7.0 points on the same trials (paired 95 % CI +2.7 to +11.7; 32 trials grasped by
# DetPool alone, 14 by mean pooling alone), the paper's ordering. The level is another matter: the target of 40 %
# is missed by half. (The collection again gives 500 demos of 154 toys; retrained on it, DetPool grasps 8 of 48
# validation toys where the first run grasped 14: the noise of collecting and training once more.)
#
# The demonstrator beside it says where: **the scripted pinch itself lifts 82 of the 256 trials (32 %)**, every
# trial of the strawberry, the pear, the tennis ball and the foam brick, some of the potted meat can and the
# gelatin box, and not one of the other ten objects (the cans, the boxes, the bottle, the drill,
# the hammer, the clamp, the banana, the scissors), though it holds 242 of 256 when the hand has closed: they slip
# out as the hand rises. A policy cloned from its demos cannot be expected to pass 40 % when the grasp it learns
# from stops at 32. Two losses stack: the demonstrator's (68 % of the trials), and the cloning's (DetPool keeps 40
# of the demonstrator's 82 lifts, half of them). The policy is not only a worse copy, though: 15 of its 55 lifts
# are trials the script fails (the banana 9 times, the scissors 3), where it closes somewhere the script does not.
# On the validation toys the same reading: the script lifts 21 of 48, DetPool 8, all eight among the script's.
#
# Nor is the drives' force what the script lacks: on the validation objects (never ycb16, which only measures) it
# lifts 10 of 48 trials at each of the kit's 0.1 N m, the real hand's 0.5 N m and ManiSkill's 20 N m
# (`results/hand/scripted-val-objects*.json`), each object held when closed and lost in the lift. What the hand
# needs first is a demonstrator that lifts wide, long and heavy objects: a grasp of more than two fingertips,
# chosen per object from its shape. The two tried here (the palm wrap, the side cage) do not give it
# (`results/hand/README.md`).

# %% [markdown]
# ## What to take away
#
# - A body is a layout: which joints make the state and the action, which are held, which close the hand, which
#   links must touch the object. Written down once (`Embodiment`), it is read everywhere, and a second body costs
#   an entry, not a fork.
# - Physics settings that suit a 1 kg gripper can be absurd for a 5 g finger: check forces and joint speeds, not
#   just poses, when a simulated grasp behaves strangely; an undamped spring in a coupling can look like a weak
#   grip, a thrown object or a NaN, and a cap that hides it is not a fix.
# - Before tuning a cloned policy, run its demonstrator on the evaluation's own trials: the hand's scripted pinch
#   lifts 32 % of ycb16, so no recipe change of the policy reaches 40 %; the demos have to change first.
# - The robot side of a new body is a mapping (order, units, range) that fails silently when wrong: test it
#   against the robot's own message layout.

# %% [markdown]
# ## Questions
#
# Answer each in a few sentences after *Your answer:* (in a notebook, double-click this cell to edit it).
# The reference answers are in `solutions/`.
#
# **Q1.** The Panda's gripper command is sent as its sign (+1 or -1); the hand's six drives are sent as the policy
# regressed them. Why not binarise the hand too?
#
# *Your answer:*
#
#
# **Q2.** With SAPIEN's tendons, capping the drive torque at 0.1 N m made the pinch lift 79 of 108 primitives
# instead of 4; with damped tendons the cap costs 5 of 108. Why keep it, and how would you check that a simulator
# setting chosen because it lifts the most does not flatter the simulation?
#
# *Your answer:*
#
#
# **Q3.** In a quarter of the hand's ycb16 trials the simulated state became NaN; in the Panda's, never. Why does a
# policy's trial break where the demos' scripted grasps did not, and why was raising the coupled joints' damping not
# the fix?
#
# *Your answer:*
#
#
# **Q4.** The hand's scripted pinch lifts 32 % of the ycb16 trials and its DetPool policy 21.5 %, 15 of those on
# trials the script fails. Can a policy cloned from demos do better than its demonstrator, and what does that
# mean for where to work next?
#
# *Your answer:*
#
#
# **Going further.** Run `lego-min pipeline --profile smoke --embodiment inspire_left` (a minute) and serve its
# policy with `lego-min serve`; then change `HandGraspConfig` (the tilt, how far below the top it grasps) and
# measure the demos' lift rate with `python benchmarks/hand_grasp_families.py --family tilted-pinch`.
