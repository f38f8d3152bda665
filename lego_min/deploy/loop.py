"""`lego-min deploy`: the robot-side loop. Observe, ask the policy server, pass the safety layer, command.

    lego-min serve --checkpoint CKPT &                # the policy, anywhere on the network
    lego-min deploy --robot sim --objects ycb16       # the chapter 5 trials, through the server
    lego-min deploy --robot droid --droid-cameras 24259877 24514023 13062452 --masks color:blue
    lego-min deploy --robot h12 --h12-cameras 0 2 --h12-calibration 0.35 0.2 -0.25 0.0   # a hand-body policy (7b)

Every control step: read the robot, send the policy cameras' images (and the target's mask) with the
policy's state (the Panda's 8 numbers), execute the answer's `action` after the safety layer, then wait for the
next tick of the control rate (the real robot always; the simulator only with --realtime, so it runs as fast as
it can otherwise).
The watchdog holds the robot when the answer is later than `limits.max_reply_s` or the observation older
than `limits.max_observation_age_s`. Ctrl-C holds the robot, finishes the log and stops.

Writes <out>/episodes/episode_<i>.h5 (per episode: rgb/<camera>, mask/<camera>, state, action, the demos'
observation layout), <out>/episodes.jsonl (one line per episode: success, steps, latency, safety events)
and <out>/deploy_info.json. A rerun with the same --out skips the episodes already done.
"""

from __future__ import annotations

import contextlib
import json
import signal
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from lego_min.errors import UserError
from lego_min.deploy.safety import SafetyEvent, SafetyLayer, SafetyLimits

REST_STEP_RAD = 0.04  # per control step on the way back to rest: 0.6 rad/s at 15 Hz, slow and predictable
REST_TOLERANCE_RAD = 0.01
INFO_FILE = "deploy_info.json"
EPISODES_FILE = "episodes.jsonl"
POLICY_FILE = "policy.json"  # which policy the episodes in this folder came from: a rerun must be served the same


@dataclass
class DeployConfig:
    """Options of `lego-min deploy`."""

    robot: Literal["sim", "droid", "h12"] = "sim"
    """'sim': the LegoPick scene of chapter 5; 'droid': a Franka through DROID's RobotEnv (on the robot's computer);
    'h12': a Unitree H1-2's left arm and Inspire hand through Unitree's SDK (chapter 7b; a policy of the hand body)"""
    server: str = "ws://127.0.0.1:8000"
    """the policy server (`lego-min serve`)"""
    connect_timeout: float = 5.0
    """seconds to keep trying to reach the server before giving up (longer if it is still loading its checkpoint)"""
    objects: tuple[str, ...] = ("ycb16",)
    """sim: the objects, as for `lego-min eval` ('ycb16', 'val-toys', ids)"""
    episodes_per_object: int = 16
    """sim: trials per object, the evaluation's grid placements"""
    episodes: int = 1
    """droid: episodes to run (the operator places the object and says whether each one succeeded)"""
    seed: int = 0
    """sim: the evaluation's base seed (same seed, same placements and episodes as `lego-min eval`)"""
    max_steps: int = 200
    """time limit in control steps"""
    execute_steps: int = 8
    """actions of each chunk run open loop (sent to the server with the reset)"""
    masks: str = "gt"
    """the target's mask: 'gt' (the simulator's), 'server' (send none: the server segments), 'color:<toy colour>'"""
    realtime: bool = False
    """sim: pace the loop at the control rate like a real robot (a real robot is always paced)"""
    control_hz: float | None = None
    """control rate; default the robot's (DROID 15 Hz, the simulator 20 Hz)"""
    droid_cameras: tuple[str, str, str] | None = None
    """droid: the serial numbers of the left, right and wrist cameras"""
    h12_cameras: tuple[str, str] | None = None
    """h12: the left and right cameras' video devices (OpenCV indices or paths; ZEDs as UVC cameras)"""
    h12_calibration: tuple[float, float, float, float] | None = None
    """h12: the table frame in the torso frame, x y z (m) yaw (rad) (lego_min.deploy.h12.table_from_hand_on_table)"""
    h12_channel: str = "arm_sdk"
    """h12: 'arm_sdk' (motion mode, the robot balances itself) or 'lowcmd' (debug mode, the robot hung)"""
    h12_network_interface: str | None = None
    """h12: the network interface on the robot's network (DDS), e.g. eth0"""
    toys_path: Path | None = None
    """sim: toys JSON for toy ids"""
    out: Path | None = None
    """output folder; default <LEGO_DATA or data>/deploy, like every other command's outputs"""
    limits: SafetyLimits = field(default_factory=SafetyLimits)


def _client_masks(observation, spec: str, cameras, segmenter):
    if spec == "server":
        return None
    if spec == "gt":
        missing = [c for c in cameras if c not in observation.masks]
        if missing:
            raise UserError(f"--masks gt: this robot has no ground-truth mask for {missing}; use --masks server or color:<colour>")
        return {c: observation.masks[c] for c in cameras}
    return {c: segmenter(observation.images[c]) for c in cameras}


class _StopRequested:
    """Ctrl-C (SIGINT) or SIGTERM sets a flag; the loop finishes the step, holds the robot and stops cleanly."""

    def __init__(self):
        self.requested = False

    def __enter__(self):
        self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def _handle(self, signum, frame):
        self.requested = True

    def __exit__(self, *exc):
        for s, handler in self._old.items():
            signal.signal(s, handler)


def return_to_rest(robot, safety: SafetyLayer, control_hz: float, paced: bool = True, max_steps: int = 400) -> int:
    """Move the arm to the robot's `rest_action` -- where every demo started: the Panda's rest pose, gripper open --
    slowly, every command through the safety layer (openpi's DROID loop resets its robot between episodes too).
    Returns the steps it took; raises if the arm does not get there (something holds it: the operator must look)."""
    rest, n = np.asarray(robot.rest_action, dtype=float), robot.arm_dims
    safety.reset()
    for step in range(max_steps):
        state = robot.observe().state
        if np.abs(state[:n] - rest[:n]).max() < REST_TOLERANCE_RAD:
            return step
        toward = state[:n] + np.clip(rest[:n] - state[:n], -REST_STEP_RAD, REST_STEP_RAD)
        command, _ = safety.filter(np.concatenate([toward, rest[n:]]), state, step)
        robot.command(command)
        if paced:
            time.sleep(1.0 / control_hz)
    raise UserError(f"the arm did not reach the rest pose within {max_steps} steps (at {np.round(state[:n], 3)}): "
                    "check that nothing blocks it, then run again")


def run_deployed_episode(robot, client, safety: SafetyLayer, config: DeployConfig, cameras, segmenter=None,
                         stop: _StopRequested | None = None) -> tuple[dict, dict]:
    """One episode through the server. Returns (the episode's record, its observations for the h5 file, or None
    when the server could not even start the episode).

    When the server goes away or fails mid-episode, the robot is held where it is and the episode ends as
    interrupted (`"interrupted": true` with the reason): it is kept out of the success rate and runs again on
    the next `lego-min deploy` with the same --out."""
    from lego_min.deploy.client import ConnectionLost, LateReply, ServerError

    limits = config.limits
    period = 1.0 / (config.control_hz or robot.control_hz)
    paced = config.robot != "sim" or config.realtime
    safety.reset()
    try:
        client.reset(execute_steps=config.execute_steps)
    except (ConnectionLost, ServerError) as error:
        robot.command(safety.hold(robot.observe().state))
        event = SafetyEvent(0, "server", f"{error}; holding")
        return {"success": False, "steps": 0, "interrupted": True, "interruption": str(error), "latency_ms": {},
                "safety_events": [event.to_dict()]}, None
    events: list[SafetyEvent] = []
    frames = {"rgb": {c: [] for c in cameras}, "mask": {c: [] for c in cameras}, "state": [], "action": []}
    latencies, ended, step = [], None, 0
    next_tick = time.monotonic()
    for step in range(config.max_steps):
        observation = robot.observe()
        state = observation.state
        masks = _client_masks(observation, config.masks, cameras, segmenter)
        if time.monotonic() - observation.timestamp > limits.max_observation_age_s:
            command = safety.hold(state)
            events.append(SafetyEvent(step, "watchdog", f"observation {time.monotonic() - observation.timestamp:.3f} s old; holding"))
        else:
            t0 = time.monotonic()
            try:
                reply = client.infer({c: observation.images[c] for c in cameras}, state, masks,
                                     timeout=limits.max_reply_s if paced else None)
                latencies.append(1000 * (time.monotonic() - t0))
                command, fired = safety.filter(reply["action"], state, step)
                events += fired
            except LateReply as late:
                command = safety.hold(state)
                events.append(SafetyEvent(step, "watchdog", f"{late}; holding"))
            except (ConnectionLost, ServerError) as error:  # no more answers will come: hold and end the episode
                robot.command(safety.hold(state))
                events.append(SafetyEvent(step, "server", f"{error}; holding"))
                ended = {"success": False, "steps": step, "interrupted": True, "interruption": str(error)}
                break
        robot.command(command)
        for c in cameras:
            frames["rgb"][c].append(observation.images[c])
            frames["mask"][c].append(masks[c] if masks else np.zeros(observation.images[c].shape[:2], bool))
        frames["state"].append(state)
        frames["action"].append(command)
        ended = robot.done()
        if ended is not None:
            break
        if stop is not None and stop.requested:
            robot.command(safety.hold(robot.observe().state))
            events.append(SafetyEvent(step, "stop", "interrupted (Ctrl-C or SIGTERM): the robot holds where it is"))
            ended = {"success": False, "steps": step + 1, "interrupted": True}
            break
        if paced:
            next_tick += period
            time.sleep(max(0.0, next_tick - time.monotonic()))
    if ended is None:
        ended = {"success": False, "steps": step + 1}
    record = {**ended, "latency_ms": _percentiles(latencies), "safety_events": [e.to_dict() for e in events]}
    if not frames["state"]:
        return record, None
    data = {"rgb": {c: np.stack(v) for c, v in frames["rgb"].items()}, "mask": {c: np.stack(v) for c, v in frames["mask"].items()},
            "state": np.stack(frames["state"]).astype(np.float32), "action": np.stack(frames["action"]).astype(np.float32)}
    return record, data


def _percentiles(values: list[float]) -> dict:
    if not values:
        return {}
    v = np.asarray(values)
    return {"median": round(float(np.median(v)), 2), "p99": round(float(np.percentile(v, 99)), 2), "n": len(v)}


def _read_done(path: Path) -> dict[int, dict]:
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:  # a line cut by a kill: that episode runs again
                continue
            if record.get("interrupted"):  # stopped by Ctrl-C or a lost server: never scored, it runs again
                done.pop(record["episode_ix"], None)
                continue
            done[record["episode_ix"]] = record
    return done


def output_folder(config: DeployConfig) -> Path:
    from lego_min.paths import data_dir

    return Path(config.out).expanduser() if config.out is not None else data_dir() / "deploy"


def deploy(config: DeployConfig) -> dict:
    """Run (or resume) the episodes; writes and returns deploy_info.json's dict."""
    from lego_min.deploy.client import PolicyClient

    if config.max_steps < 1 or config.execute_steps < 1 or config.episodes_per_object < 1 or config.episodes < 1:
        raise UserError("--max-steps, --execute-steps, --episodes-per-object and --episodes must all be at least 1")
    if config.robot == "droid" and config.droid_cameras is None:
        raise UserError("--robot droid needs --droid-cameras LEFT RIGHT WRIST (the ZED serial numbers)")
    if config.robot == "h12" and (config.h12_cameras is None or config.h12_calibration is None):
        raise UserError("--robot h12 needs --h12-cameras LEFT RIGHT (video devices) and --h12-calibration X Y Z YAW "
                        "(the table frame in the torso frame: lego_min.deploy.h12.table_from_hand_on_table)")
    if config.masks not in ("gt", "server") and not config.masks.startswith("color:"):
        raise UserError(f"--masks {config.masks!r}: use gt, server or color:<toy colour>")
    segmenter = None
    if config.masks.startswith("color:"):
        from lego_min.vision.masks import mask_source_from_name

        segmenter = mask_source_from_name(config.masks)  # an unknown colour fails here, before anything starts
    if config.connect_timeout < 0:
        raise UserError(f"--connect-timeout must be >= 0 seconds, got {config.connect_timeout}")
    out = output_folder(config)
    plan = _plan(config)
    # connect before the stop handler: Ctrl-C or SIGTERM while waiting for a server just ends the command
    client = PolicyClient(config.server, connect_timeout=config.connect_timeout)
    meta = client.metadata
    if config.masks == "server" and meta.get("masks") != "server":
        client.close()
        raise UserError("--masks server: this server takes masks from the client; start it with --segmenter "
                         "color:<colour> or deploy with --masks gt / color:<colour>")
    from lego_min.locks import FolderLock

    # every check before the first byte is written (a refused deploy leaves nothing behind), and one deploy per
    # --out for the whole run: two loops appending to one episodes file would mix their trials
    with contextlib.ExitStack() as held:
        try:
            _check_body(config, meta)
            record = _run_record(config, meta)
            _check_same_run(out, record)
            held.enter_context(FolderLock(out, "lego-min deploy"))
            _check_same_run(out, record)  # again under the lock: a run that finished meanwhile may have written one
            (out / "episodes").mkdir(exist_ok=True)
            _check_writable(out / "episodes")
            (out / POLICY_FILE).write_text(json.dumps(record, indent=2))
        except Exception:
            client.close()
            raise
        with _StopRequested() as stop:  # from here on, Ctrl-C stops cleanly instead of raising mid-step
            robot = _make_robot(config, meta)
            try:
                info = _run_plan(config, plan, client, robot, meta, stop, out, segmenter)
            finally:
                robot.close()
                client.close()
        (out / INFO_FILE).write_text(json.dumps(info, indent=2))
    if info.get("server_lost"):
        raise UserError(f"{info['server_lost']}. The robot was held and the episode is recorded as interrupted in "
                        f"{out / EPISODES_FILE}; start the server again and rerun with the same --out to continue")
    return info


def _check_body(config: DeployConfig, meta: dict) -> None:
    """A robot runs only a policy of its own body: the server says which (a Panda's when it does not say)."""
    body = meta.get("embodiment", "panda")
    wanted = "inspire_left" if config.robot == "h12" else "panda"
    if body != wanted:
        raise UserError(f"the server serves a policy of the {body} body; --robot {config.robot} runs {wanted} policies: "
                        f"serve a checkpoint trained on {wanted} demos")
    if meta.get("needs_simulator_cameras") and config.robot != "sim":
        raise UserError(f"the server's policy anchors its actions on the simulator's two tabletop cameras (hand poses "
                        f"relative to the target's triangulated masks); --robot {config.robot} has cameras of its own, "
                        "whose calibration the deploy path does not pass yet: deploy it with --robot sim, or serve a "
                        "policy with joint targets (e.g. checkpoints/course-detpool-paper, the paper's)")


# the settings that change a trial's outcome: a folder's episodes are resumed only under the same ones (more objects
# or trials per object only add trials, and stay allowed)
OUTCOME_SETTINGS = ("robot", "seed", "max_steps", "execute_steps", "masks", "control_hz")


def _run_record(config: DeployConfig, meta: dict) -> dict:
    """Which policy ran a folder's episodes and under which settings (policy.json)."""
    settings = {name: getattr(config, name) for name in OUTCOME_SETTINGS}
    settings["limits"] = asdict(config.limits)
    return {"checkpoint": meta.get("checkpoint"), "weights": meta.get("weights"), "settings": settings}


def _check_same_run(out: Path, record: dict) -> None:
    """A folder's episodes come from one policy under one set of settings: refuse to resume them otherwise.
    Reads only; the record is written by the caller once every check has passed."""
    path = out / POLICY_FILE
    if path.exists():
        recorded = json.loads(path.read_text())
        if recorded.get("weights") != record["weights"]:
            raise UserError(f"{out} holds episodes of another policy ({recorded.get('checkpoint')}, weights "
                            f"{str(recorded.get('weights'))[:12]}) than the server's ({record['checkpoint']}, weights "
                            f"{str(record['weights'])[:12]}): pass another --out, or serve that policy again")
        before = recorded.get("settings")
        if before is not None:  # a folder written before the settings were recorded resumes as it did
            changed = [k for k in record["settings"] if json.dumps(before.get(k)) != json.dumps(record["settings"][k])]
            if changed:
                was = ", ".join(f"{k} {before.get(k)!r} (now {record['settings'][k]!r})" for k in changed)
                raise UserError(f"{out} holds episodes run with other settings: {was}. Rerun with the same settings "
                                "to continue them, or pass another --out")
    elif any((out / "episodes").glob("*.h5")) or (out / EPISODES_FILE).exists():
        raise UserError(f"{out} holds episodes but no {POLICY_FILE} saying which policy ran them: pass another --out")


def _check_writable(folder: Path) -> None:
    """Before the robot moves: an episode that cannot be written would be lost after it ran."""
    import tempfile

    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-check-"):
            pass
    except OSError as error:
        raise UserError(f"cannot write episodes into {folder} ({error.strerror or error}): pass an --out you can write") from None


def _run_plan(config: DeployConfig, plan: list[dict], client, robot, meta: dict, stop: _StopRequested, out: Path,
              segmenter=None) -> dict:
    from lego_min.sim.replay import write_observation_file

    cameras = tuple(meta["cameras"])
    episodes_path = out / EPISODES_FILE
    done = _read_done(episodes_path)
    safety = robot.safety if config.robot == "h12" else SafetyLayer(config.limits)
    server_lost = None
    t0 = time.perf_counter()
    with episodes_path.open("a") as sink:
        for task in plan:
            if task["episode_ix"] in done:
                continue
            if stop.requested:
                break
            if config.robot == "sim":
                from lego_min.sim.env import evaluation_grid

                robot.start(task["object_id"], evaluation_grid(task["grid_seed"])[task["placement"]], task["seed"],
                            config.toys_path)
            else:  # the real arm: back to where the demos started, then the operator places the object
                return_to_rest(robot, safety, config.control_hz or robot.control_hz)
                input(f"episode {task['episode_ix']}: place the object, then press Enter ")
            print(f"  episode {task['episode_ix']:4d} started", flush=True)
            record, data = run_deployed_episode(robot, client, safety, config, cameras, segmenter, stop)
            if config.robot != "sim" and not record.get("interrupted"):
                record["success"] = input("did it grasp and lift the object? [y/N] ").strip().lower() == "y"
            if data is not None:
                write_observation_file(out / "episodes" / f"episode_{task['episode_ix']:04d}.h5", task["episode_ix"], data)
            record = {**task, **record}
            sink.write(json.dumps(record) + "\n")
            sink.flush()
            done[task["episode_ix"]] = record
            if "interruption" in record:  # the server went away: the next episode cannot start either
                server_lost = f"episode {task['episode_ix']} stopped at step {record['steps']}: {record['interruption']}"
                break
            fired = sorted({e["limit"] for e in record["safety_events"]})
            print(f"  episode {task['episode_ix']:4d} {task.get('object_id', 'robot'):<24} "
                  f"{'success' if record['success'] else 'fail   '} in {record['steps']:3d} steps, "
                  f"latency {record['latency_ms'].get('median', float('nan')):.1f} ms"
                  + (f", safety: {', '.join(fired)}" if fired else ""), flush=True)
            if stop.requested:
                print("stopped: the robot holds; rerun with the same --out to continue", flush=True)
                break
    episodes = [done[t["episode_ix"]] for t in plan if t["episode_ix"] in done]
    info = _info(episodes, config, meta, time.perf_counter() - t0)
    if server_lost:
        info["server_lost"] = server_lost
    return info


def _plan(config: DeployConfig) -> list[dict]:
    if config.robot != "sim":
        return [{"episode_ix": i, "object_id": "robot"} for i in range(config.episodes)]
    from lego_min.policy.evaluation import VALIDATION_OBJECTS, episode_plan, resolve_objects

    object_ids = resolve_objects(config.objects, config.toys_path)
    return episode_plan(object_ids, config.episodes_per_object, config.seed, stagger=VALIDATION_OBJECTS in config.objects)


def _make_robot(config: DeployConfig, meta: dict):
    from lego_min.deploy.robot import DroidCameras, DroidRobot, SimRobot

    if config.robot == "sim":
        # the policy cameras only: the wrist camera would cost a third more rendering and the policy never reads it
        return SimRobot(int(meta["image_size"]), tuple(meta["cameras"]), config.max_steps)
    if config.robot == "h12":
        from lego_min.deploy.h12 import H12Calibration, H12Cameras, H12Robot

        return H12Robot(H12Cameras(*config.h12_cameras), H12Calibration(*config.h12_calibration), int(meta["image_size"]),
                        config.h12_channel, config.h12_network_interface)
    return DroidRobot(DroidCameras(*config.droid_cameras), int(meta["image_size"]))


def _info(episodes: list[dict], config: DeployConfig, meta: dict, seconds: float) -> dict:
    from lego_min.policy.stats import wilson_interval

    interrupted = [e for e in episodes if e.get("interrupted")]
    episodes = [e for e in episodes if not e.get("interrupted")]  # an interrupted trial is never scored
    n, wins = len(episodes), sum(bool(e["success"]) for e in episodes)
    low, high = wilson_interval(wins, n) if n else (0.0, 0.0)
    medians = [e["latency_ms"]["median"] for e in episodes if e.get("latency_ms")]
    p99s = [e["latency_ms"]["p99"] for e in episodes if e.get("latency_ms")]
    limits_fired: dict[str, int] = {}
    for e in episodes:
        for event in e["safety_events"]:
            limits_fired[event["limit"]] = limits_fired.get(event["limit"], 0) + 1
    return {
        "robot": config.robot, "server": config.server, "checkpoint": meta.get("checkpoint"),
        "aggregated": {"n_episodes": n, "n_success": wins, "pc_success": 100.0 * wins / n if n else 0.0,
                       "ci_low": 100 * low, "ci_high": 100 * high, "n_interrupted": len(interrupted)},
        "latency_ms": {"median_of_episode_medians": float(np.median(medians)) if medians else None,
                       "max_episode_p99": float(np.max(p99s)) if p99s else None,
                       "budget_15hz": round(1000 / 15, 1)},
        "safety_events": limits_fired,
        "per_episode": [{k: e[k] for k in ("episode_ix", "object_id", "placement", "seed", "success", "steps") if k in e}
                        for e in episodes],
        "interrupted": [{k: e[k] for k in ("episode_ix", "object_id", "steps", "interruption") if k in e} for e in interrupted],
        "config": json.loads(json.dumps(asdict(config), default=str)),
        "seconds": round(seconds, 1),
    }


def run_deploy(argv: list[str], prog: str) -> int:
    import tyro

    from lego_min.rendering import configure_vulkan

    config = tyro.cli(DeployConfig, args=argv, prog=prog)
    configure_vulkan()
    info = deploy(config)
    agg = info["aggregated"]
    print(f"{agg['n_success']}/{agg['n_episodes']} succeeded ({agg['pc_success']:.1f} %); "
          f"latency median {info['latency_ms']['median_of_episode_medians']} ms; wrote {output_folder(config) / INFO_FILE}")
    return 0
