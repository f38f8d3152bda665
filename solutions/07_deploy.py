# %% [markdown]
# # Chapter 7 — Deploying the policy: a policy server, a robot loop, and a safety layer
#
# The paper's headline real-robot result is a Franka Panda in the DROID set-up: two ZED cameras on the
# table, one on the wrist, a Robotiq 2F-85 gripper, joint-position control. Trained on 1,500 toy
# demonstrations, the LEGO policy grasped 64 real YCB objects 66.67 % of the time, ahead of OpenVLA-OFT
# finetuned on the same toys (9.47 %) and of zero-shot $\pi_0$-FAST (61.82 %), behind $\pi_0$-FAST finetuned on
# the toys (76.56 %) (paper, "Zero-shot grasping results on the real Franka robot"). For the real set-up the
# paper swaps one part of the pipeline: the target's mask no longer comes from the simulator but from a
# Faster R-CNN detector trained on 200 annotated toy images whose boxes prompt SAM 2 (appendix, "Creating
# Attention Masks").
#
# This chapter puts a chapter-5 checkpoint behind the interfaces a real robot needs, and proves the path end
# to end against the simulator standing in for the robot, over a real socket:
#
# * **a policy server** (`lego-min serve`) that speaks the wire format of openpi (Physical Intelligence's
#   serving code for $\pi_0$), so the real `openpi-client` package talks to it unchanged;
# * **a robot loop** (`lego-min deploy`) shaped like DROID's: observe, ask, check, command, keep time;
# * **a safety layer** between the two that is always on.
#
# What changes between the simulator and a robot, and where the code handles it:
#
# | in simulation | on a robot | here |
# |---|---|---|
# | the step waits for the policy | the arm keeps moving while the policy thinks | the watchdog holds the arm when an answer is late |
# | the mask is exact | a detector + SAM 2, or a colour threshold on the single-colour toys | `--masks`, `--segmenter` |
# | cameras where the scene put them | calibrated by hand; images cropped and resized to the policy's size | `droid_observation` |
# | the gripper opening in metres | DROID reports 0 (open) to 1 (closed) | `droid_observation`, `droid_command` |
# | a wrong command costs a reset | a wrong command can hit the table | joint limits, velocity clamp, workspace box |
#
# **Objectives.** By the end you can serve a checkpoint over a websocket in openpi's format, drive a robot (the
# simulator here, a DROID Franka in the same code) from it, and keep every command inside joint, velocity and
# workspace limits, holding the arm when an answer is late.
#
# **Prerequisites.** Chapter 5's checkpoint (or the smoke one the chapter trains), rigid transforms (chapter
# 2), a little networking (a socket, a request and its reply).
#
# **What you implement**
# 1. the wire format's numpy arrays, out (7.1) and back (7.2),
# 2. the server's history buffer, padded at the start like training windows (7.3),
# 3. the velocity clamp (7.4),
# 4. the Panda's forward kinematics from its Denavit-Hartenberg table (7.5),
# 5. the workspace check, on the command's TCP before anything moves (7.6),
# 6. the watchdog's decision (7.7).
#
# Then we serve a checkpoint, run episodes through the server, and read the measured table: served-sim
# deploy against `lego-min eval` on the same trials, and the latency per step.

# %%
from __future__ import annotations

from collections import deque

import numpy as np

# %% [markdown]
# ## 7.1 and 7.2 The wire format
#
# A robot computer and a GPU server rarely share a Python environment. openpi's answer is a tiny protocol:
# a websocket, one binary frame per message, each frame one **msgpack** map (msgpack is a compact binary
# JSON). msgpack has no numpy type, so an array travels as a map of four entries with byte keys:
# `{b"__ndarray__": True, b"data": the raw bytes, b"dtype": the dtype string, b"shape": the shape}`, where the
# dtype string is numpy's `dtype.str` (`"|u1"` for uint8 images, `"<f4"` for float32 states). A numpy scalar
# becomes `{b"__npgeneric__": True, b"data": its Python value, b"dtype": ...}`. Everything else passes
# unchanged. `msgpack.packb(message, default=pack_array)` calls `pack_array` on every object it cannot
# encode itself, and `msgpack.unpackb(frame, object_hook=unpack_array)` calls `unpack_array` on every map
# it decodes. Object arrays are refused: they would need pickle, which runs code from the network.


# %%
def pack_array(obj):
    """numpy arrays and scalars -> openpi's msgpack maps; anything else unchanged."""
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"arrays of dtype {obj.dtype} cannot be sent")
    ### BEGIN SOLUTION Exercise 7.1: encode numpy arrays and scalars as openpi's msgpack maps
    ## Hint: an array travels as its raw bytes plus what rebuilds it: dtype and shape; a numpy scalar as its value
    ## Hint: and dtype.
    ## Code hint: arrays: {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    ## Code hint: scalars (np.generic): {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str,
                b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj
    ### END SOLUTION


def unpack_array(obj: dict):
    """openpi's msgpack maps -> numpy arrays and scalars; any other map unchanged."""
    ### BEGIN SOLUTION Exercise 7.2: decode openpi's msgpack maps back to numpy
    ## Hint: the inverse of 7.1: rebuild the array from bytes, dtype and shape; leave other values alone.
    ## Code hint: np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=tuple(obj[b"shape"]))
    ## Code hint: a scalar: np.dtype(obj[b"dtype"]).type(obj[b"data"])
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=tuple(obj[b"shape"]))
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj
    ### END SOLUTION


# %%
if __name__ == "__main__":
    import msgpack
    from openpi_client import msgpack_numpy  # openpi's own implementation, from PyPI

    observation = {"observation/image/left": np.zeros((128, 128, 3), np.uint8),
                   "observation/joint_position": np.linspace(-1, 1, 7).astype(np.float32), "prompt": "pick the toy"}
    frame = msgpack.packb(observation, default=pack_array)
    back = msgpack_numpy.unpackb(frame)  # what an openpi server would read from our frame
    print(f"one observation: {len(frame)} bytes; openpi decodes it to {sorted(back)}")
    print("joints survive the trip:", np.array_equal(back["observation/joint_position"], observation["observation/joint_position"]))
    ours = msgpack.unpackb(msgpack_numpy.packb(observation), object_hook=unpack_array)  # and the other way round
    print("openpi's frame decoded by ours:", ours["observation/image/left"].shape, ours["observation/image/left"].dtype)

# %% [markdown]
# ## 7.3 The server keeps the history
#
# The policy reads $C$ steps of (features, state). Who keeps them? If every client had to, every robot
# programme would re-implement the padding rule of chapter 4 and get it subtly wrong. So the server keeps
# the history of the episode, and the robot sends one observation per control step. At the start of an
# episode there are fewer than $C$ steps: the history is padded by repeating the *first* one, exactly as the
# training windows were (chapter 4.1), so the policy never sees an input it was not trained on.


# %%
class History:
    """The last C items of an episode; `window()` pads the front with the first item until C have come."""

    def __init__(self, length: int):
        if length < 1:
            raise ValueError(f"a history holds at least one step, got {length}")
        self.length = length
        self.items: deque = deque(maxlen=length)

    def reset(self) -> None:
        self.items.clear()

    def append(self, item) -> None:
        self.items.append(item)

    def window(self) -> list:
        """Exactly `length` items, oldest first."""
        if not self.items:
            raise ValueError("the history is empty: append the episode's first observation before asking for a window")
        ### BEGIN SOLUTION Exercise 7.3: the history window, padded at the start with the first item
        ## Hint: the policy was trained on C consecutive steps; before C steps exist, repeat the first one in front.
        ## Code hint: while fewer than `length` items have come, repeat self.items[0] in front of them
        pad = self.length - len(self.items)
        return [self.items[0]] * pad + list(self.items)
        ### END SOLUTION


# %%
if __name__ == "__main__":
    h = History(4)
    for t in range(6):
        h.append(t)
        print(f"after step {t}: the policy reads steps {h.window()}")

# %% [markdown]
# ## 7.4 The velocity clamp
#
# The policy's chunks are predicted independently: where one chunk hands over to the next, the joint
# target can jump (we measured up to 0.19 rad on the course checkpoint, where a demo never moves more than
# 0.08 rad per step). A position-controlled arm told to jump moves as fast as its controller lets it. The
# clamp limits every joint's change from the *previous command* to `max_step` per control step: at 15 Hz,
# 0.15 rad is 2.25 rad/s, under the Panda's 2.6 rad/s. It returns which joints it moved, for the log.


# %%
def clamp_step(command: np.ndarray, previous: np.ndarray, max_step: float) -> tuple[np.ndarray, list[int]]:
    """(the command with each joint at most max_step from previous, the indices of the joints it changed)."""
    command, previous = np.asarray(command, float), np.asarray(previous, float)
    ### BEGIN SOLUTION Exercise 7.4: clip each joint to previous +- max_step; report the joints that moved
    ## Hint: no joint may move more than max_step from where it is now; clip, and say which joints were clipped.
    ## Code hint: np.clip(command, previous - max_step, previous + max_step); compare with the command to find the moved ones
    clamped = np.clip(command, previous - max_step, previous + max_step)
    return clamped, [int(j) for j in np.flatnonzero(np.abs(clamped - command) > 1e-12)]
    ### END SOLUTION


# %% [markdown]
# ## 7.5 Forward kinematics: where would this command put the hand?
#
# A workspace check must run *before* the command is sent, on the robot's computer, which has neither the
# simulator nor a motion planner. The Panda's geometry is published as a table of modified
# Denavit-Hartenberg parameters (Craig's convention): link $i$ is the transform
# $$T_i = R_x(\alpha_i)\,T_x(a_i)\,R_z(\theta_i)\,T_z(d_i) =
# \begin{pmatrix} c\theta & -s\theta & 0 & a \\ s\theta\, c\alpha & c\theta\, c\alpha & -s\alpha & -d\, s\alpha \\
# s\theta\, s\alpha & c\theta\, s\alpha & c\alpha & d\, c\alpha \\ 0 & 0 & 0 & 1 \end{pmatrix}$$
# with $\theta_i$ the joint angle. Chain the seven joints, then the flange ($d = 0.107$ m) and the TCP between
# the fingertips (10.34 cm further, the hand turned by $-\pi/4$), and the last column is the TCP's position
# in the robot's base frame.

# %%
PANDA_DH = ((0.0, 0.333, 0.0), (0.0, 0.0, -np.pi / 2), (0.0, 0.316, np.pi / 2), (0.0825, 0.0, np.pi / 2),
            (-0.0825, 0.384, -np.pi / 2), (0.0, 0.0, np.pi / 2), (0.088, 0.0, np.pi / 2))  # (a, d, alpha) per joint


def dh_link(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """The 4x4 transform of one link in the modified (Craig) Denavit-Hartenberg convention."""
    ### BEGIN SOLUTION Exercise 7.5: one link's modified DH transform
    ## Hint: one modified-DH link is a rotation and a translation about x (alpha, a), then about z (theta, d).
    ## Code hint: write the matrix above with ca, sa, ct, st = cos(alpha), sin(alpha), cos(theta), sin(theta)
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([[ct, -st, 0.0, a], [st * ca, ct * ca, -sa, -d * sa], [st * sa, ct * sa, ca, d * ca], [0.0, 0.0, 0.0, 1.0]])
    ### END SOLUTION


def tcp_position(joints) -> np.ndarray:
    """The Panda's TCP (3,) in its base frame, metres, for 7 joint angles."""
    pose = np.eye(4)
    for (a, d, alpha), theta in zip(PANDA_DH, np.asarray(joints, float)):
        pose = pose @ dh_link(a, d, alpha, theta)
    pose = pose @ dh_link(0.0, 0.107, 0.0, 0.0) @ dh_link(0.0, 0.1034, 0.0, -np.pi / 4)
    return pose[:3, 3]


# %% [markdown]
# ## 7.6 The workspace box
#
# The box is where the TCP may go: above the table, inside the reach the demos used. A command whose TCP
# leaves it is not sent; the robot holds its previous command. The check returns *why*, in words, because
# the log is the first thing one reads after a robot stopped. It uses the library's forward kinematics
# (`lego_min.sim.panda.panda_tcp_position`, the reference for 7.5), so it works before 7.5 does.


# %%
def workspace_violation(joints, low, high) -> str | None:
    """None if the command's TCP lies inside [low, high] (base frame, m); else which axis it leaves, in words."""
    from lego_min.sim.panda import panda_tcp_position

    ### BEGIN SOLUTION Exercise 7.6: the TCP of the command, checked against the box, axis by axis
    ## Hint: forward kinematics gives where the command would put the hand; refuse it if any axis leaves the box.
    ## Code hint: tcp = panda_tcp_position(joints); for each axis i in "xyz" compare tcp[i] with low[i] and high[i]
    ## Code hint: say e.g. "z 0.031 m is below 0.05 m" for the first axis that fails
    tcp = panda_tcp_position(joints)
    for i, axis in enumerate("xyz"):
        if tcp[i] < low[i]:
            return f"{axis} {tcp[i]:.3f} m is below {low[i]} m"
        if tcp[i] > high[i]:
            return f"{axis} {tcp[i]:.3f} m is above {high[i]} m"
    return None
    ### END SOLUTION


# %%
if __name__ == "__main__":
    from lego_min.sim.panda import panda_tcp_position

    rest = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4])  # LegoPick's start pose
    print("the TCP at the rest pose:", np.round(tcp_position(rest), 4), "m; the library:", np.round(panda_tcp_position(rest), 4))
    lowered = rest + np.array([0, 0.6, 0, 0, 0, 0.2, 0])
    print("a command that lowers the hand:", workspace_violation(lowered, (0.15, -0.45, 0.0), (0.85, 0.45, 0.75)))

# %% [markdown]
# ## 7.7 The watchdog
#
# In simulation the world waits for the policy; a real arm does not. If the server's answer comes late, the
# command it carries was computed for a world that has moved on; if the observation itself is old (a camera
# stalled), the policy is steering blind. In both cases the safe action is to hold the arm where it is for
# this step. The loop measures both ages every step; the watchdog decides.


# %%
def watchdog_reason(observation_age_s: float, reply_s: float | None, max_observation_age_s: float,
                    max_reply_s: float) -> str | None:
    """None to execute the policy's command; else why the robot must hold this step. reply_s is None when
    no answer has come at all."""
    ### BEGIN SOLUTION Exercise 7.7: hold when the observation is stale or the answer late or missing
    ## Hint: a stale observation is not even sent; a late or missing answer means holding still.
    ## Code hint: check the observation first (a stale observation is not even sent), then the reply
    if observation_age_s > max_observation_age_s:
        return f"observation {observation_age_s:.3f} s old (limit {max_observation_age_s} s)"
    if reply_s is None:
        return "no answer from the server"
    if reply_s > max_reply_s:
        return f"answer after {reply_s:.3f} s (limit {max_reply_s} s)"
    return None
    ### END SOLUTION


# %% [markdown]
# ## Serving a checkpoint
#
# `lego_min.deploy` is the reference implementation of all of the above (the library's `wire`, `safety`,
# `kinematics`), plus what ties it together: `PolicyServer` (websockets' asyncio server; `/healthz` for
# health checks; a metadata map on connect that names the cameras, the image size, $C$, $K$ and the units;
# an error as a text frame that names the field, after which the connection stays open), `PolicyClient`,
# `SimRobot` and `DroidRobot`, and the loop. From a shell it is two commands:
#
#     lego-min serve --checkpoint data/runs/course/policies/detpool/checkpoints/last --port 8000
#     lego-min deploy --robot sim --server ws://127.0.0.1:8000 --objects val-toys --episodes-per-object 1
#
# Here we start the server in this process, on a free port, with the largest finished pipeline run's DetPool
# checkpoint (chapter 5's), and talk to it the way a robot would.

# %%
if __name__ == "__main__":
    import asyncio
    import json
    import threading
    import time
    from pathlib import Path

    from lego_min import pipeline
    from lego_min.deploy.server import PolicyServer, warm_up
    from lego_min.paths import REPO_ROOT, quick_mode
    from lego_min.policy.runner import load_policy_runner
    from lego_min.rendering import configure_vulkan

    configure_vulkan()
    run = pipeline.finished_or_new_run(("course", "quick", "smoke"))
    checkpoint = Path(run.outputs("train")["checkpoints"]["detpool"])
    runner = load_policy_runner(checkpoint)
    warm_up(runner)
    server = PolicyServer(runner, checkpoint, execute_steps=8)
    loop = asyncio.new_event_loop()
    ready, stop = asyncio.Event(), asyncio.Event()
    threading.Thread(target=lambda: loop.run_until_complete(server.serve("127.0.0.1", 0, ready, stop)), daemon=True).start()
    while not ready.is_set():
        time.sleep(0.05)
    url = f"ws://127.0.0.1:{server.port}"
    print(f"serving the {run.name!r} run's DetPool checkpoint on {url}")

# %% [markdown]
# The metadata is all a client needs to build observations without our code; `openpi-client` reads it with
# `get_server_metadata()`. Then one observation, sent with openpi's own client, and one bad one: the server
# names the field and keeps the connection.

# %%
if __name__ == "__main__":
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    from lego_min.deploy import wire

    openpi = WebsocketClientPolicy("127.0.0.1", server.port)
    meta = openpi.get_server_metadata()
    print({k: meta[k] for k in ("cameras", "image_size", "history", "chunk", "execute_steps", "state", "action")})
    size = meta["image_size"]
    obs = {wire.IMAGE_KEY.format(camera=c): np.full((size, size, 3), 120, np.uint8) for c in meta["cameras"]}
    obs.update({wire.MASK_KEY.format(camera=c): np.pad(np.ones((size // 4, size // 4), bool), 3 * size // 8) for c in meta["cameras"]})
    obs[wire.JOINTS_KEY] = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4], np.float32)
    obs[wire.GRIPPER_KEY] = np.array([0.08], np.float32)
    reply = openpi.infer(obs)
    print(f"openpi-client got a chunk {reply['actions'].shape}, the action for step {reply['step']}, "
          f"in {reply['server_timing']['infer_ms']:.1f} ms of inference")
    try:
        openpi.infer({**obs, wire.JOINTS_KEY: np.zeros(6, np.float32)})
    except RuntimeError as error:
        print("a bad observation is answered with:", error)
    openpi._ws.close()

# %% [markdown]
# ## Episodes through the server, with the safety layer
#
# `SimRobot` is the chapter 5 scene behind the robot interface; `run_deployed_episode` is the loop of
# `lego-min deploy`: observe, send, pass the safety layer, command, and log every limit that fired. We run a
# few validation toys (never ycb16 here: it is the test set) and compare each trial with `lego-min eval`'s
# trial on the same seed and placement, run in this process.

# %%
if __name__ == "__main__":
    from lego_min.deploy.client import PolicyClient
    from lego_min.deploy.loop import DeployConfig, run_deployed_episode
    from lego_min.deploy.robot import SimRobot
    from lego_min.deploy.safety import SafetyLayer
    from lego_min.policy.evaluation import episode_plan, resolve_objects, run_episode
    from lego_min.sim.env import evaluation_grid

    n_trials, max_steps = (2, 30) if quick_mode() else (4, 160)
    plan = episode_plan(resolve_objects(["val-toys"]), 1, seed=0, stagger=True)[:n_trials]
    robot = SimRobot(size, tuple(meta["cameras"]), max_steps)
    config = DeployConfig(max_steps=max_steps, execute_steps=8)
    with PolicyClient(url) as client:
        for task in plan:
            placement = evaluation_grid(task["grid_seed"])[task["placement"]]
            robot.start(task["object_id"], placement, task["seed"])
            record, _ = run_deployed_episode(robot, client, SafetyLayer(config.limits), config, tuple(meta["cameras"]))
            robot.start(task["object_id"], placement, task["seed"])  # the same trial, the evaluation's way
            evaluated = run_episode(robot.env, runner, placement, task["seed"], 8, max_steps)
            fired = sorted({e["limit"] for e in record["safety_events"]}) or "none"
            print(f"{task['object_id']}: served {'success' if record['success'] else 'fail'} in {record['steps']} steps "
                  f"(latency median {record['latency_ms']['median']} ms, safety limits fired: {fired}); "
                  f"eval {'success' if evaluated['success'] else 'fail'} in {evaluated['steps']} steps")
    robot.close()
    loop.call_soon_threadsafe(stop.set)

# %% [markdown]
# ## The safety layer at work
#
# Each limit, on a command that violates it. The robot's log says which limit fired and what it changed.

# %%
if __name__ == "__main__":
    from lego_min.deploy.safety import SafetyLimits

    rest = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4])
    measured = np.r_[rest, 0.08]
    for name, command in (("a jump of 0.4 rad", np.r_[rest + np.r_[0.4, 0, 0, 0, 0, 0, 0], 1.0]),
                          ("q4 past its limit", np.r_[rest[:3], 0.1, rest[4:], 1.0]),
                          ("a NaN from the network", np.r_[rest[:6], np.nan, 1.0]),
                          ("the hand into a raised table", np.r_[rest + np.r_[0, 0.14, 0, 0, 0, 0.1, 0], -0.3])):
        layer = SafetyLayer(SafetyLimits(workspace_min=(0.15, -0.45, 0.12)))
        layer.filter(np.r_[rest, 1.0], measured, 0)
        sent, events = layer.filter(command, measured, 1)
        print(f"{name}: " + "; ".join(f"{e.limit}: {e.detail}" for e in events) + f" -> gripper {sent[7]:+.0f}")

# %% [markdown]
# ## What we measured
#
# `benchmarks/bench_serve.py` runs `lego-min serve` and `lego-min deploy --robot sim` as two processes over a
# localhost websocket, on the course run's DetPool checkpoint and the 48 validation toys, and compares every
# trial with the course run's own `lego-min eval` of them (`results/deploy/`). On this 2-core machine a step
# costs about 20 ms round trip (two 128 px cameras; most of it the encoder), a third of DROID's 66.7 ms. The
# served trials end as the evaluation's in 47 of 48; the one that differs (val_016) also differs between two
# runs of `lego-min eval` itself, because which worker ran which trial changes the physics engine's history.
# The velocity clamp fired in 33 trials (where one chunk hands over to the next) and the workspace box in a
# few (the hand pressed towards the table), without changing an outcome. An earlier measurement, against an
# evaluation that still sent the raw gripper command, agreed on 45 of 48: all three differences were the
# binary gripper's doing, which is why chapter 5's evaluation now sends the sign too.

# %%
if __name__ == "__main__":
    for path in sorted((REPO_ROOT / "results" / "deploy").glob("*.json")):
        result = json.loads(path.read_text())
        lat = result["latency"]
        print(f"{path.stem}: round trip per step median {lat['round_trip_ms']['median']} ms, p99 {lat['round_trip_ms']['p99']} ms "
              f"(server inference {lat['server_infer_ms_median']} ms; the 15 Hz budget is {lat['budget_ms_15hz']} ms), "
              f"{lat['cameras']} at {lat['image_size']} px")
        if "agreement" in result:
            a = result["agreement"]
            print(f"  served-sim deploy {a['deploy_success']}/{a['n_trials']} vs eval {a['eval_success']}/{a['n_trials']}; "
                  f"same outcome on {a['same_success']} of {a['n_trials']} trials, same outcome and length on "
                  f"{a['same_success_and_steps']}; safety limits fired: {a['safety_limits_fired'] or 'none'}")
    soak_file = REPO_ROOT / "results" / "deploy" / "soak" / "serve_soak.json"
    if soak_file.exists():  # two robots' clients against one server, 1,000 requests each (benchmarks/serve_soak.py)
        soak = json.loads(soak_file.read_text())
        print(f"soak: {soak['clients']} clients x {soak['requests_per_client']} requests, {soak['answered']} answered, "
              f"{soak['busy_refusals']} busy refusals, {soak['other_failures']} other failures; round trip p50 "
              f"{soak['round_trip_ms']['p50']} ms, p99 {soak['round_trip_ms']['p99']} ms; server memory "
              f"{soak['server_rss_mb']['start']} -> {soak['server_rss_mb']['end']} MB")


# %% [markdown]
# ## What to take away
#
# * The policy server owns what is the policy's business (the history, the mask source when the robot has
#   none, the open-loop schedule); the robot side owns time and safety. That split is what lets one server
#   drive a simulator today and a Franka tomorrow.
# * A wire format anyone can speak (msgpack maps, numpy arrays as bytes) costs a few lines and buys every
#   client that already exists: openpi's runs unchanged.
# * Safety is not a property of the policy. Limits are checked on every command, before it is sent, and
#   every time one fires the log says so. In the simulator the defaults rarely fire; where they do, the
#   served trial can end differently from the evaluation's, and the table above says how often.
# * The numbers a real robot would change: latency (a GPU server across a network instead of localhost),
#   masks (a detector instead of the simulator), and the camera images themselves (real ZEDs, calibrated by
#   hand). The paper's 66.67 % on a real Franka came with all three.

# %% [markdown]
# ## Questions
#
# Answer each in a few sentences after *Your answer:* (in a notebook, double-click this cell to edit it).
# The reference answers are in `solutions/`.
#
# **Q1.** Why does the server keep the history window, and what must the robot do so that it stays correct?
#
# ### BEGIN ANSWER
# The C-step history is part of the model's input contract, like its normalisation: it belongs with the model, and
# the robot client stays tiny (openpi's design). It is only correct if it holds consecutive control steps, so the
# robot must send an observation every control step, also when it still executes the previous chunk, and reset the
# episode at its start.
# ### END ANSWER
#
# **Q2.** The policy was trained on smooth demos. Why clamp its commands' velocity on the robot side anyway?
#
# ### BEGIN ANSWER
# Trained behaviour says nothing about inputs the policy never saw: a new object, a reflection, a missing mask can
# produce any output, and a fresh chunk can jump away from the previous one. The clamp, the joint limits and the
# workspace box hold whatever the model answers, and they are simple enough to check by hand.
# ### END ANSWER
#
# **Q3.** A reply arrives 300 ms late. Why hold still rather than execute it?
#
# ### BEGIN ANSWER
# It was computed for the observation the robot had when it asked, and the world and the arm have moved since.
# Executing a stale plan is acting on wrong information; holding for a step costs a little time and nothing else.
# The watchdog (7.7) does exactly that.
# ### END ANSWER
#
# **Going further.** Serve a policy on one machine and run `lego-min deploy --robot sim` on another; tighten the
# velocity clamp (`SafetyLimits.max_step_rad`) until it changes outcomes; replace the colour segmenter by a
# detector and SAM 2 (the paper's set-up) behind the same `--segmenter` interface.
