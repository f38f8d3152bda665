"""Closed-loop zero-shot evaluation of a LEGO policy (the paper's simulation protocol, appendix "Evaluation").

Each object is placed at the 16 points of a 4x4 grid (x, y in {-0.075, -0.025, 0.025, 0.075} m around the
workspace centre), its yaw drawn from a seed. At every control step the two policy cameras are rendered, the
ground-truth target mask is taken, the frozen encoder pools the object features and the policy (through
`PolicyRunner`) sees the step. Every `execute_steps` steps the policy's newest K-step chunk replaces the
plan, which is then run open loop. A trial succeeds when the object is lifted above the success height
(0.3 m) before `max_steps` control steps.

The paper does not say how much of each chunk is executed; we default to 8 of K=16 (replan at half the
chunk), a common choice for action-chunking policies that keeps some reactivity.

Episodes run in worker processes (spawn); each finished episode is appended to `episodes.jsonl`, so an
interrupted run restarts where it stopped. Output (in `out`): `eval_info.json` (lerobot-eval style
`per_episode` and `aggregated`), `eval_table.md`, per-episode videos and a highlights video.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lego_min.policy import stats
from lego_min.sim.success import SUCCESS_RULE  # imports no simulator

EPISODES_FILE = "episodes.jsonl"
CONFIG_FILE = "eval_config.json"
INFO_FILE = "eval_info.json"
TABLE_FILE = "eval_table.md"
HIGHLIGHTS_FILE = "highlights.mp4"
FILMSTRIP_FILE = "filmstrip.png"
GRID_SIZE = 16  # the paper's 4x4 grid


@dataclass
class EvalConfig:
    """Closed-loop evaluation of one policy checkpoint."""

    checkpoint: Path
    """policy checkpoint folder written by `lego-min train` (config.json, model.safetensors, normalization.json)"""
    objects: tuple[str, ...] = ("ycb16",)
    """'ycb16' (the 16 YCB objects: the test set), 'val-toys' (48 toys never trained on: tune on these),
    'toys' (the training toys, an in-distribution check) or object ids"""
    episodes_per_object: int = 16
    """trials per object: the first n grid placements; more than 16 repeats the grid with new yaws"""
    execute_steps: int = 8
    """actions of each predicted K-step chunk run open loop before the policy's next chunk is used"""
    binarize_gripper: bool = True
    """send the gripper command as +1 (open) or -1 (closed), its sign: the demos only ever command these two,
    and a robot client does the same (chapter 7's safety layer). --no-binarize-gripper sends the regressed
    value as it is: a value between the two is a partly closed jaw, narrower while it descends"""
    max_steps: int = 200
    """time limit in control steps"""
    workers: int = 1
    """parallel worker processes (spawn); 1 runs in this process"""
    out: Path | None = None
    """output folder; default: <checkpoint>/eval_<objects>"""
    seed: int = 0
    """base seed: grid yaws and episode seeds derive from it and the object id"""
    encoder_checkpoint: Path | None = None
    """override the encoder checkpoint recorded in the policy checkpoint"""
    toys_path: Path | None = None
    """toys JSON for 'toys' / toy ids; default: the toys of the policy's training demos"""
    record_per_object: int = 1
    """episodes per object saved as a video (the first placements); 0 disables videos"""
    video_stride: int = 2
    """keep every n-th frame in the videos"""
    threads_per_worker: int = 1
    """torch threads in each worker"""
    image_size: int | None = None
    """camera resolution; default: the one the encoder was trained at"""


# ----------------------------------------------------------------------------------------------------------
# The protocol's small pieces (chapter 5 re-derives them as exercises).


def stable_seed(*parts) -> int:
    """A 31-bit seed from strings/ints, stable across processes and Python runs (unlike hash())."""
    return zlib.crc32(":".join(str(p) for p in parts).encode()) & 0x7FFFFFFF


def chunk_schedule(t: int, execute_steps: int) -> tuple[int, int]:
    """At control step t: (index of the chunk in use, index of the action inside it).

    A new chunk is taken at t = 0, execute_steps, 2 * execute_steps, ... and run open loop in between.
    """
    if execute_steps < 1:
        raise ValueError(f"execute_steps must be >= 1, got {execute_steps}")
    return t // execute_steps, t % execute_steps


# The order in which an object visits the 4x4 grid (cells numbered row by row): every block of four is a
# transversal (each row and each column once), so fewer than 16 episodes per object still spread over the
# workspace. All 16 episodes give the paper's protocol, every cell once.
GRID_ORDER = (0, 5, 10, 15, 2, 7, 8, 13, 1, 6, 11, 12, 3, 4, 9, 14)


def episode_plan(object_ids: list[str], episodes_per_object: int, seed: int, stagger: bool = False) -> list[dict]:
    """Every trial to run: episode_ix, object_id, placement (grid index), grid_round, grid_seed, seed.

    Each object walks the grid in GRID_ORDER from its first cell. With `stagger`, object i starts where
    object i-1 stopped, so many objects with a trial or two each still cover the grid evenly (the
    validation toys' protocol: toy k, trial 0 sits at cell GRID_ORDER[k % 16]).
    """
    if episodes_per_object < 1:
        raise ValueError(f"episodes_per_object must be >= 1, got {episodes_per_object}")
    plan = []
    for i, object_id in enumerate(object_ids):
        start = i * episodes_per_object if stagger else 0
        for j in range(episodes_per_object):
            grid_round = j // GRID_SIZE
            plan.append(
                {
                    "episode_ix": i * episodes_per_object + j,
                    "object_id": object_id,
                    "trial": j,
                    "placement": GRID_ORDER[(start + j) % GRID_SIZE],
                    "grid_round": grid_round,
                    "grid_seed": stable_seed(seed, object_id, "grid", grid_round),
                    "seed": stable_seed(seed, object_id, "episode", j),
                }
            )
    return plan


# ----------------------------------------------------------------------------------------------------------
# Objects and the policy.


VALIDATION_OBJECTS = "val-toys"  # lego_min.toys.validation_toy_set(), one staggered grid placement per toy


def _default_toys_path() -> Path:
    from lego_min.paths import data_dir

    return data_dir() / "toys" / "toys.json"


def resolve_objects(names: tuple[str, ...] | list[str], toys_path: Path | None = None) -> list[str]:
    """Expand 'ycb16' / 'val-toys' / 'toys' and check explicit ids; returns object ids (toys as 'toy:<toy_id>')."""
    from lego_min.sim.objects import ycb16_ids
    from lego_min.toys import validation_toy_set

    ycb = list(ycb16_ids())
    ids: list[str] = []
    toys = None
    for name in names:
        if name == "ycb16":
            ids += ycb
        elif name == VALIDATION_OBJECTS:
            ids += [f"toy:{t.toy_id}" for t in validation_toy_set()]
        elif name == "toys":
            toys = toys if toys is not None else _load_toys(toys_path)
            ids += [f"toy:{t.toy_id}" for t in toys]
        elif name in ycb:
            ids.append(name)
        else:
            toys = toys if toys is not None else _load_toys(toys_path, missing_ok=True)
            toy_id = name.removeprefix("toy:")
            if any(t.toy_id == toy_id for t in [*toys, *validation_toy_set()]):
                ids.append(f"toy:{toy_id}")
            else:
                raise ValueError(
                    f"unknown object {name!r}: use 'ycb16', 'val-toys', 'toys', a ycb16 id ({', '.join(ycb[:3])}, ...) "
                    f"or a toy id from {toys_path or _default_toys_path()}"
                )
    if not ids:
        raise ValueError("no objects to evaluate: pass --objects ycb16, toys or object ids")
    return list(dict.fromkeys(ids))  # keep order, drop repeats


def training_toys(checkpoint: Path) -> list:
    """The toys a policy was trained on, read from its demo dataset (found through the feature cache)."""
    from lego_min.policy.checkpoint import read_config
    from lego_min.toys import Toy

    cache = read_config(checkpoint).get("features", {}).get("cache")
    trajectories = Path(cache).parent.parent / "trajectories.json" if cache else None
    if trajectories is None or not trajectories.exists():
        return []
    toys = {}
    for episode in json.loads(trajectories.read_text()).get("episodes", []):
        toy = episode.get("env_kwargs", {}).get("obj", {}).get("toy")
        if toy and toy["toy_id"] not in toys:
            toys[toy["toy_id"]] = Toy.from_dict(toy)
    return list(toys.values())


def _load_toys(toys_path: Path | None, missing_ok: bool = False):
    from lego_min.toys import load_toys

    path = Path(toys_path) if toys_path else _default_toys_path()
    if not path.exists():
        if missing_ok:
            return []
        raise FileNotFoundError(f"no toys file at {path}: run `lego-min toys` first or pass --toys-path")
    return load_toys(path)


def object_spec(object_id: str, toys_path: Path | None = None):
    """The sim's ObjectSpec for an id from `resolve_objects`."""
    from lego_min.sim.objects import ObjectSpec

    if object_id.startswith("toy:"):
        from lego_min.toys import VALIDATION_PREFIX, validation_toy_set

        toy_id = object_id.removeprefix("toy:")
        toys = validation_toy_set() if toy_id.startswith(VALIDATION_PREFIX + "_") else _load_toys(toys_path)
        toy = next((t for t in toys if t.toy_id == toy_id), None)
        if toy is None:
            raise ValueError(f"toy {toy_id!r} is not in {toys_path or _default_toys_path()}")
        return ObjectSpec.toy(toy)
    return ObjectSpec.ycb(object_id)


def load_runner(checkpoint: Path, encoder_checkpoint: Path | None = None):
    """PolicyRunner for a checkpoint, with the frozen encoder recorded in its config.json (or the override)."""
    from lego_min.policy.checkpoint import read_config
    from lego_min.policy.runner import PolicyRunner, load_frozen_encoder

    encoder = None
    if encoder_checkpoint is not None:
        features = dict(read_config(checkpoint).get("features", {}))
        features["encoder_checkpoint"] = str(encoder_checkpoint)
        encoder = load_frozen_encoder(features)
    return PolicyRunner(checkpoint, encoder=encoder)


# ----------------------------------------------------------------------------------------------------------
# One episode.


def _to_bool(value) -> bool:
    return bool(np.asarray(value.cpu() if hasattr(value, "cpu") else value).reshape(-1)[0])


def _to_float(value) -> float:
    return float(np.asarray(value.cpu() if hasattr(value, "cpu") else value, dtype=float).reshape(-1)[0])


def _placement_dict(placement) -> dict:
    if dataclasses.is_dataclass(placement):
        return {k: float(v) if np.isscalar(v) else v for k, v in dataclasses.asdict(placement).items()}
    return {"value": repr(placement)}


def executed_action(action: np.ndarray, binarize_gripper: bool) -> np.ndarray:
    """The action sent to the env: the policy's, with the gripper command snapped to its sign if asked."""
    if not binarize_gripper:
        return action
    action = np.array(action, dtype=np.float32)
    action[-1] = 1.0 if action[-1] > 0 else -1.0
    return action


def run_episode(
    env, runner, placement, seed: int, execute_steps: int, max_steps: int, record: bool = False, video_stride: int = 2,
    binarize_gripper: bool = False,
) -> dict:
    """Run one closed-loop trial; returns success, steps, sum_reward, a time split and (if record) video frames.

    The runner sees every step (its C-step history must be consecutive, as in training); the chunk it
    returns is used only at the replanning steps of `chunk_schedule`.
    """
    from lego_min.sim.observe import observe  # the package attribute `observe` can be the submodule

    cameras = runner.cameras
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=seed, options={"placement": placement})
    runner.reset()
    timing = {"env_s": time.perf_counter() - t0, "encoder_s": 0.0, "policy_s": 0.0}
    frames: list[np.ndarray] = []
    chunk = None
    success, sum_reward, max_reward, steps = False, 0.0, -math.inf, 0
    trace = _GraspTrace(env)
    for t in range(max_steps):
        t0 = time.perf_counter()
        observation = observe(env, obs)  # the images rendered by the last reset/step
        rgb = {cam: observation.rgb[cam] for cam in cameras}
        mask = {cam: observation.mask[cam] for cam in cameras}
        features = runner.encode(rgb, mask)
        t1 = time.perf_counter()
        prediction = runner.act_features(features, observation.state)
        _, action_ix = chunk_schedule(t, execute_steps)
        if action_ix == 0:
            chunk = np.asarray(prediction)
            if execute_steps > len(chunk):
                raise ValueError(f"execute_steps={execute_steps} is longer than the policy's chunk K={len(chunk)}")
        t2 = time.perf_counter()
        action = executed_action(chunk[action_ix], binarize_gripper)
        obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
        t3 = time.perf_counter()
        timing["encoder_s"] += t1 - t0
        timing["policy_s"] += t2 - t1
        timing["env_s"] += t3 - t2  # physics and the rendering of the next observation
        steps = t + 1
        trace.after_step(action, steps)
        if reward is not None:
            sum_reward += _to_float(reward)
            max_reward = max(max_reward, _to_float(reward))
        if record and t % max(1, video_stride) == 0:
            frames.append(np.concatenate([rgb[cam] for cam in cameras], axis=1))
        success = _to_bool(info["success"])
        if success or _to_bool(truncated):
            break
    result = {"success": success, "steps": steps, "sum_reward": sum_reward,
              "max_reward": max_reward if steps else None, **trace.summary(), **timing}
    if record:
        result["frames"] = frames
    return result


class _GraspTrace:
    """Where a trial went wrong: how close the gripper came, where it was when the policy first commanded it
    closed (the object's centre of mass relative to the TCP, in the world frame), and how high the object rose.

    Reads the TCP and the target's centre of mass from LegoPick-v1 (a mesh's origin can lie far from its
    centre of mass: 2.5 cm on average for ycb16, 10.5 cm for the drill); an env without them yields no
    diagnostics.
    """

    def __init__(self, env):
        base = env.unwrapped
        self._tcp = getattr(getattr(base, "agent", None), "tcp", None)
        self._object_com = getattr(base, "_object_com", None)
        self.enabled = self._tcp is not None and self._object_com is not None
        self.start_z = self._positions()[1][2] if self.enabled else None
        self.min_distance, self.max_lift, self.close_offset, self.close_step = math.inf, 0.0, None, None

    def _positions(self) -> tuple[np.ndarray, np.ndarray]:
        from lego_min.sim.observe import _numpy  # first env of a batched tensor, as numpy

        return _numpy(self._tcp.pose.p).astype(np.float64), _numpy(self._object_com()).astype(np.float64)

    def after_step(self, action: np.ndarray, step: int) -> None:
        """Record the poses after control step `step` (1-based), which executed `action`."""
        if not self.enabled:
            return
        tcp, obj = self._positions()
        self.min_distance = min(self.min_distance, float(np.linalg.norm(obj - tcp)))
        self.max_lift = max(self.max_lift, float(obj[2] - self.start_z))
        if self.close_offset is None and float(action[-1]) < 0:  # gripper command: +1 open, -1 closed
            self.close_offset, self.close_step = (obj - tcp).round(4).tolist(), step

    def summary(self) -> dict:
        if not self.enabled:
            return {}
        return {"min_tcp_distance_m": round(self.min_distance, 4), "max_lift_m": round(self.max_lift, 4),
                "close_step": self.close_step, "close_offset_m": self.close_offset}


# ----------------------------------------------------------------------------------------------------------
# Workers: each keeps its runner and the env of the object it is on.

_WORKER: dict = {}


def _init_worker(config: dict) -> None:
    from lego_min.locks import die_with_parent

    if "parent_pid" in config:
        die_with_parent(config["parent_pid"])  # a killed evaluation takes its workers with it
    os.environ.setdefault("OMP_NUM_THREADS", str(config["threads_per_worker"]))
    import torch

    from lego_min.rendering import configure_vulkan

    configure_vulkan()
    torch.set_num_threads(int(config["threads_per_worker"]))
    _WORKER.clear()
    _WORKER["config"] = config
    _WORKER["runner"] = load_runner(Path(config["checkpoint"]), config["encoder_checkpoint"])
    _WORKER["env"], _WORKER["env_object"] = None, None


def _env_for(object_id: str):
    """The worker's one env, switched to `object_id` (LegoPick rebuilds its scene on an 'object' option)."""
    from lego_min.sim.env import SceneConfig, make_env

    config = _WORKER["config"]
    spec = object_spec(object_id, config["toys_path"])
    if _WORKER["env"] is None:
        runner = _WORKER["runner"]
        image_size = config["image_size"] or runner.config.get("features", {}).get("image_size") or 128
        scene = SceneConfig(image_size=int(image_size), cameras=tuple(runner.cameras))
        # the time limit is ours: max_steps, not the registered default
        _WORKER["env"] = make_env(spec, scene, max_episode_steps=config["max_steps"] + 1)
    elif _WORKER["env_object"] != object_id:
        _WORKER["env"].reset(options={"object": spec})
    _WORKER["env_object"] = object_id
    return _WORKER["env"]


def _run_task(task: dict) -> dict:
    from lego_min.sim.env import evaluation_grid

    config = _WORKER["config"]
    env = _env_for(task["object_id"])
    placement = evaluation_grid(task["grid_seed"])[task["placement"]]
    record = task.get("trial", task["placement"]) < config["record_per_object"]  # the object's first trials
    if hasattr(_WORKER["runner"].encoder, "bind"):  # the oracle reads the true object from the env
        _WORKER["runner"].encoder.bind(env)
    t0 = time.perf_counter()
    result = run_episode(
        env, _WORKER["runner"], placement, task["seed"], config["execute_steps"], config["max_steps"], record,
        config["video_stride"], config["binarize_gripper"],
    )
    frames = result.pop("frames", None)
    episode = {**task, **result, "placement_pose": _placement_dict(placement), "time_s": time.perf_counter() - t0}
    if frames:
        episode["video"] = _write_video(Path(config["out"]) / "videos", task, result["success"], frames)
    return episode


def _write_video(folder: Path, task: dict, success: bool, frames: list[np.ndarray]) -> str:
    import imageio.v2 as imageio

    folder.mkdir(parents=True, exist_ok=True)
    name = f"ep{task['episode_ix']:04d}_{task['object_id'].replace(':', '_')}_p{task['placement']:02d}_{'success' if success else 'fail'}.mp4"
    imageio.mimwrite(folder / name, frames, fps=10, macro_block_size=1)
    return str(Path("videos") / name)


# ----------------------------------------------------------------------------------------------------------
# The whole evaluation.


def _file_digest(path: Path) -> str | None:
    """sha256 of a file's bytes (a checkpoint's weights), or None when it does not exist."""
    import hashlib

    if not path.is_file():
        return None
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fingerprint(cfg: EvalConfig, object_ids: list[str]) -> dict:
    """What the stored episodes depend on: a resumed run must match it."""
    return {
        "checkpoint": str(Path(cfg.checkpoint).resolve()),
        # the path alone would let a retrained policy in the same folder resume the old one's episodes
        "weights": _file_digest(Path(cfg.checkpoint) / "model.safetensors"),
        "encoder_checkpoint": str(Path(cfg.encoder_checkpoint).resolve()) if cfg.encoder_checkpoint else None,
        "objects": object_ids,
        "execute_steps": cfg.execute_steps,
        "binarize_gripper": cfg.binarize_gripper,
        "max_steps": cfg.max_steps,
        "seed": cfg.seed,
        "image_size": cfg.image_size,
    }


def _read_done(path: Path) -> dict[tuple[str, int], dict]:
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if not line.strip():
                continue
            try:
                episode = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by an interruption: that episode runs again
            done[(episode["object_id"], int(episode["episode_ix"]))] = episode
    return done


def default_out(cfg: EvalConfig) -> Path:
    return Path(cfg.checkpoint) / ("eval_" + "_".join(o.replace(":", "_") for o in cfg.objects)[:60])


def evaluate(cfg: EvalConfig) -> dict:
    """Run (or resume) the evaluation; writes and returns the eval_info dict."""
    checkpoint = Path(cfg.checkpoint)
    if not (checkpoint / "config.json").exists():
        if (checkpoint / "checkpoints" / "last" / "config.json").exists():
            raise FileNotFoundError(f"{checkpoint} is a training output folder; pass its checkpoint: {checkpoint / 'checkpoints' / 'last'}")
        raise FileNotFoundError(f"{checkpoint} is not a policy checkpoint (no config.json): run `lego-min train` first")
    if cfg.execute_steps < 1 or cfg.max_steps < 1 or cfg.workers < 1:
        raise ValueError("execute_steps, max_steps and workers must all be >= 1")
    out = Path(cfg.out) if cfg.out else default_out(cfg)
    out.mkdir(parents=True, exist_ok=True)
    toys_path = cfg.toys_path
    if toys_path is None and any(name == "toys" or not name[:3].isdigit() for name in cfg.objects if name not in ("ycb16", VALIDATION_OBJECTS)):
        toys = training_toys(checkpoint)  # 'toys' means the ones this policy was trained on
        if toys:
            from lego_min.toys import save_toys

            toys_path = save_toys(toys, out / "toys.json")
    object_ids = resolve_objects(cfg.objects, toys_path)
    fingerprint = _fingerprint(cfg, object_ids)
    config_path = out / CONFIG_FILE
    if config_path.exists():
        stored = json.loads(config_path.read_text())["fingerprint"]
        stored = {"binarize_gripper": False, **stored}  # evaluations older than the option sent the raw command
        changed = sorted(k for k in fingerprint if k in stored and stored[k] != fingerprint[k])  # (older files lack "weights")
        if changed:
            raise ValueError(
                f"{out} holds an evaluation with a different {', '.join(changed)}: pass another --out or delete it"
            )
    config_path.write_text(json.dumps({"fingerprint": fingerprint, "config": _jsonable(cfg)}, indent=2))

    plan = episode_plan(object_ids, cfg.episodes_per_object, cfg.seed, stagger=VALIDATION_OBJECTS in cfg.objects)
    episodes_path = out / EPISODES_FILE
    done = _read_done(episodes_path)
    todo = [task for task in plan if (task["object_id"], task["episode_ix"]) not in done]
    if done:
        print(f"resuming {out}: {len(plan) - len(todo)} of {len(plan)} episodes already done")
    worker_config = {
        "checkpoint": str(checkpoint),
        "encoder_checkpoint": str(cfg.encoder_checkpoint) if cfg.encoder_checkpoint else None,
        "toys_path": str(toys_path) if toys_path else None,
        "execute_steps": cfg.execute_steps,
        "binarize_gripper": cfg.binarize_gripper,
        "max_steps": cfg.max_steps,
        "record_per_object": cfg.record_per_object,
        "video_stride": cfg.video_stride,
        "threads_per_worker": cfg.threads_per_worker,
        "image_size": cfg.image_size,
        "out": str(out),
    }
    t0 = time.perf_counter()
    if todo:
        with episodes_path.open("a") as sink:
            if episodes_path.stat().st_size and not episodes_path.read_bytes().endswith(b"\n"):
                sink.write("\n")  # close a line cut by an interruption, so the next record starts clean
            for episode in _run_all(todo, worker_config, min(cfg.workers, len(todo))):
                sink.write(json.dumps(episode) + "\n")
                sink.flush()
                done[(episode["object_id"], episode["episode_ix"])] = episode
                print(
                    f"  episode {episode['episode_ix']:4d} {episode['object_id']:<24} placement {episode['placement']:2d}: "
                    f"{'success' if episode['success'] else 'fail   '} in {episode['steps']:3d} steps "
                    f"({episode['time_s']:.1f} s)  [{len(done)}/{len(plan)}]",
                    flush=True,
                )
    eval_s = time.perf_counter() - t0
    wanted = {(t["object_id"], t["episode_ix"]) for t in plan}
    episodes = sorted((e for k, e in done.items() if k in wanted), key=lambda e: e["episode_ix"])
    info = build_info(episodes, cfg, fingerprint, eval_s, len(todo))
    info["video_paths"] = [e["video"] for e in episodes if e.get("video")]
    highlights = write_highlights(out, episodes)
    if highlights:
        info["highlights_video"] = highlights
    (out / INFO_FILE).write_text(json.dumps(info, indent=2))
    (out / TABLE_FILE).write_text(markdown_table(info))
    return info


def _run_all(todo: list[dict], worker_config: dict, workers: int):
    """Yield finished episodes, in this process (workers == 1) or from a spawn pool."""
    if workers <= 1:
        saved = dict(_WORKER)
        _init_worker(worker_config)
        try:
            for task in todo:
                yield _run_task(task)
        finally:
            if _WORKER.get("env") is not None:
                _WORKER["env"].close()
            _WORKER.clear()
            _WORKER.update(saved)
        return
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # fork would copy SAPIEN's render state and torch threads
    with ctx.Pool(workers, initializer=_init_worker, initargs=({**worker_config, "parent_pid": os.getpid()},)) as pool:
        yield from pool.imap_unordered(_run_task, todo, chunksize=1)


# Per-episode diagnostics beside lerobot-eval's fields (see _GraspTrace)
DIAGNOSTIC_FIELDS = ("min_tcp_distance_m", "max_lift_m", "close_step", "close_offset_m")


def build_info(episodes: list[dict], cfg: EvalConfig, fingerprint: dict, eval_s: float, n_run: int) -> dict:
    """eval_info.json: lerobot-eval's per_episode / aggregated, plus per_object, config and seeds."""
    per_episode = [
        {
            "episode_ix": e["episode_ix"],
            "object_id": e["object_id"],
            "placement": e["placement"],
            "placement_pose": e.get("placement_pose"),
            "sum_reward": e.get("sum_reward"),
            "max_reward": e.get("max_reward"),
            "success": bool(e["success"]),
            "seed": e["seed"],
            "grid_seed": e["grid_seed"],
            "steps": e["steps"],
            "time_s": e.get("time_s"),
            **{k: e[k] for k in DIAGNOSTIC_FIELDS if k in e},
        }
        for e in episodes
    ]
    aggregated = stats.aggregate(per_episode, seed=cfg.seed) if per_episode else {"pc_success": None}
    total_steps = sum(e["steps"] for e in episodes)
    split = {k: sum(e.get(k, 0.0) for e in episodes) for k in ("env_s", "encoder_s", "policy_s")}
    aggregated.update(
        {
            "eval_s": eval_s,
            "eval_ep_s": eval_s / n_run if n_run else None,
            "step_ms": {k.removesuffix("_s"): 1000 * v / max(1, total_steps) for k, v in split.items()},
        }
    )
    return {
        "per_episode": per_episode,
        "aggregated": aggregated,
        "per_object": stats.per_object_summary(per_episode) if per_episode else {},
        "config": _jsonable(cfg),
        "fingerprint": fingerprint,
        "protocol": {
            "grid": "4x4, x and y in {-0.075, -0.025, 0.025, 0.075} m, yaw from grid_seed",
            "success": SUCCESS_RULE + ", before max_steps",
            "placements": "validation toys: toy k's first trial at cell GRID_ORDER[k % 16] (staggered)"
            if VALIDATION_OBJECTS in cfg.objects else "each object walks the grid in GRID_ORDER from cell 0",
            "close_offset": "object's centre of mass minus the TCP (world frame, m) at the first closing command",
            "execute_steps": cfg.execute_steps,
            "gripper_command": "binarised to its sign (+1 open, -1 closed)" if cfg.binarize_gripper else "as the policy regressed it",
            "max_steps": cfg.max_steps,
            "per_object_ci": "Wilson score, 95%",
            "mean_ci": aggregated.get("ci_method"),
            "mean_ci_alternatives": [aggregated.get("ci_bootstrap_method"), "stratified normal approximation"],
        },
        "seeds": {"base": cfg.seed, "episodes": [e["seed"] for e in per_episode]},
    }


def _jsonable(cfg: EvalConfig) -> dict:
    return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()}


def markdown_table(info: dict) -> str:
    """Per-object success with Wilson intervals, and the mean over objects with its interval."""
    lines = ["| object | success | 95% CI (Wilson) | trials |", "|---|---:|---:|---:|"]
    for object_id, row in info["per_object"].items():
        lines.append(
            f"| {object_id} | {row['pc_success']:.1f}% | {row['ci_low']:.1f} - {row['ci_high']:.1f} | {row['n_episodes']} |"
        )
    agg = info["aggregated"]
    if agg.get("pc_success") is not None:
        lines.append(
            f"| **mean over objects** | **{agg['pc_success']:.1f}%** | {agg['ci_low']:.1f} - {agg['ci_high']:.1f} (Wilson, all trials) "
            f"| {agg['n_episodes']} |"
        )
    return "\n".join(lines) + "\n"


def write_highlights(out: Path, episodes: list[dict], per_outcome: int = 2, strip_frames: int = 6) -> str | None:
    """highlights.mp4: up to `per_outcome` successful then failed episode videos, one after the other;
    filmstrip.png: the same episodes as rows of `strip_frames` frames (markdown shows images, not videos)."""
    import imageio.v2 as imageio

    chosen = [e for e in episodes if e.get("video") and e["success"]][:per_outcome]
    chosen += [e for e in episodes if e.get("video") and not e["success"]][:per_outcome]
    frames, rows = [], []
    for episode in chosen:
        path = out / episode["video"]
        if not path.exists():
            continue
        clip = list(imageio.mimread(path, memtest=False))
        frames += clip + [np.zeros_like(clip[0])] * 3  # a short black gap between episodes
        picks = np.linspace(0, len(clip) - 1, strip_frames).round().astype(int)
        row = np.concatenate([clip[i] for i in picks], axis=1)
        row[:4, :, :] = (0, 200, 0) if episode["success"] else (200, 0, 0)  # green bar: success, red: failure
        rows.append(row)
    if not frames:
        return None
    imageio.mimwrite(out / HIGHLIGHTS_FILE, frames, fps=10, macro_block_size=1)
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    imageio.imwrite(out / FILMSTRIP_FILE, np.concatenate(rows, axis=0))
    return HIGHLIGHTS_FILE


# ----------------------------------------------------------------------------------------------------------


def run_eval_cli(argv: list[str], prog: str) -> int:
    """`lego-min eval`: parse EvalConfig, evaluate, print the table."""
    import tyro

    from lego_min.rendering import configure_vulkan

    configure_vulkan()
    cfg = tyro.cli(EvalConfig, args=argv, prog=prog)
    info = evaluate(cfg)
    out = Path(cfg.out) if cfg.out else default_out(cfg)
    print(markdown_table(info))
    print(f"wrote {out / INFO_FILE}, {out / TABLE_FILE}" + (f", {out / HIGHLIGHTS_FILE}" if info.get("highlights_video") else ""))
    return 0
