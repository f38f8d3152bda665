"""Many episodes: the plan, worker processes that each keep a runner and one env, the resume fingerprint
and `evaluate`, which appends every finished episode to episodes.jsonl so an interrupted run restarts where
it stopped."""

from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from lego_min.errors import UserError
from lego_min.policy.checkpoint import weights_digest
from lego_min.policy.evaluation.artefacts import (
    INFO_FILE,
    TABLE_FILE,
    build_info,
    config_dict,
    markdown_table,
    write_highlights,
    write_video,
)
from lego_min.policy.evaluation.depth_grasp import DEPTH_GRASP
from lego_min.policy.evaluation.objects import may_name_training_toys, object_spec, resolve_objects, training_toys
from lego_min.policy.evaluation.protocol import VALIDATION_OBJECTS, EvalConfig, episode_plan
from lego_min.policy.evaluation.rollout import placement_dict, run_episode

EPISODES_FILE = "episodes.jsonl"
CONFIG_FILE = "eval_config.json"

# Workers: each keeps its runner and the env of the object it is on.


@dataclass(frozen=True)
class WorkerConfig:
    """What a worker needs, sent to each worker process once: the evaluation's settings and its resolved paths."""

    eval: EvalConfig
    checkpoint: str | None  # resolved: the policy the trials run (None: the depth-grasp baseline)
    out: str  # the evaluation folder (videos go under it)
    toys_path: str | None = None  # the toys file when the objects include toys


_WORKER: dict = {}


def _init_worker(config: WorkerConfig) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", str(config.eval.threads_per_worker))
    import torch

    from lego_min.rendering import configure_vulkan
    from lego_min.vision.masks import mask_source_from_name

    configure_vulkan()
    torch.set_num_threads(int(config.eval.threads_per_worker))
    _WORKER.clear()
    _WORKER["config"] = config
    if config.eval.policy == DEPTH_GRASP:
        _WORKER["runner"], _WORKER["planner"] = None, None  # the planner is made with the worker's env
    else:
        from lego_min.policy.runner import load_policy_runner

        encoder = str(config.eval.encoder_checkpoint) if config.eval.encoder_checkpoint else None
        _WORKER["runner"] = load_policy_runner(config.checkpoint, encoder)
    _WORKER["masks"] = mask_source_from_name(config.eval.mask_source)
    _WORKER["env"], _WORKER["env_object"] = None, None


def _scene_of_worker() -> tuple[int, tuple[str, ...], str, dict]:
    """(image size, cameras, body, env kwargs) of the worker's env: the policy's own (its encoder's resolution,
    its cameras, the body it was trained on), or for the depth-grasp baseline the policies' cameras with depth."""
    from lego_min.policy.evaluation.depth_grasp import OBS_MODE
    from lego_min.policy.runner import runner_embodiment
    from lego_min.sim.cameras import POLICY_CAMERAS

    config: WorkerConfig = _WORKER["config"]
    runner = _WORKER["runner"]
    if runner is None:
        return int(config.eval.image_size or 128), tuple(POLICY_CAMERAS), "panda", {"obs_mode": OBS_MODE}
    image_size = config.eval.image_size or runner.config.get("features", {}).get("image_size") or 128
    return int(image_size), tuple(runner.cameras), runner_embodiment(runner).name, {}


def _env_for(object_id: str):
    """The worker's one env, switched to `object_id` (LegoPick rebuilds its scene on an 'object' option)."""
    from lego_min.sim.env import SceneConfig, make_env

    config: WorkerConfig = _WORKER["config"]
    spec = object_spec(object_id, config.toys_path)
    if _WORKER["env"] is None:
        image_size, cameras, body, kwargs = _scene_of_worker()
        light = float(config.eval.lighting)
        base = SceneConfig()
        scene = SceneConfig(image_size=image_size, cameras=cameras, ambient_light=base.ambient_light * light,
                            directional_light=base.directional_light * light, distractors=int(config.eval.distractors),
                            distractor_seed=0)
        # the time limit is ours: max_steps, not the registered default
        _WORKER["env"] = make_env(spec, scene, max_episode_steps=config.eval.max_steps + 1, embodiment=body, **kwargs)
        if _WORKER["runner"] is None:  # the depth-grasp baseline acts in a twin without cameras
            from lego_min.policy.evaluation.depth_grasp import acting_twin

            _WORKER["twin"] = acting_twin(spec, scene, config.eval.max_steps)
    elif _WORKER["env_object"] != object_id:
        _WORKER["env"].reset(options={"object": spec})
        if _WORKER.get("twin") is not None:
            _WORKER["twin"].reset(options={"object": spec})
    _WORKER["env_object"] = object_id
    return _WORKER["env"]


def _run_task(task: dict) -> dict:
    from lego_min.sim.env import evaluation_grid

    config: WorkerConfig = _WORKER["config"]
    env = _env_for(task["object_id"])
    placement = evaluation_grid(task["grid_seed"])[task["placement"]]
    if _WORKER["runner"] is None:
        return _run_depth_grasp_task(task, env, placement)
    from lego_min.policy.runner import runner_embodiment

    record = task.get("trial", task["placement"]) < config.eval.record_per_object  # the object's first trials
    if hasattr(_WORKER["runner"].encoder, "bind"):  # the oracle reads the true object from the env
        _WORKER["runner"].encoder.bind(env)
    t0 = time.perf_counter()
    result = run_episode(
        env, _WORKER["runner"], placement, task["seed"], config.eval.execute_steps, config.eval.max_steps, record,
        config.eval.video_stride, config.eval.binarize_gripper and runner_embodiment(_WORKER["runner"]).binary_closing,
        mask_source=_WORKER.get("masks"),
    )
    frames = result.pop("frames", None)
    episode = {**task, **result, "placement_pose": placement_dict(placement), "time_s": time.perf_counter() - t0}
    if frames:
        episode["video"] = write_video(Path(config.out) / "videos", task, result["success"], frames)
    return episode


def _run_depth_grasp_task(task: dict, env, placement) -> dict:
    """One trial of the depth-grasp baseline (lego_min.policy.evaluation.depth_grasp) in the worker's env."""
    from lego_min.policy.evaluation.depth_grasp import demo_config, run_depth_grasp_episode
    from lego_min.sim.planner import ArmPlanner

    config: WorkerConfig = _WORKER["config"]
    demo = demo_config(config.eval.depth_grasp_choice, config.eval.max_steps)
    twin = _WORKER["twin"]
    if _WORKER["planner"] is None:
        _WORKER["planner"] = ArmPlanner(twin, demo.planner)
    t0 = time.perf_counter()
    result = run_depth_grasp_episode(env, twin, _WORKER["planner"], placement, task["seed"], demo, _WORKER.get("masks"))
    return {**task, **result, "placement_pose": placement_dict(placement), "time_s": time.perf_counter() - t0}


def fingerprint(cfg: EvalConfig, object_ids: list[str]) -> dict:
    """What the stored episodes depend on: a resumed run must match it."""
    if cfg.policy == DEPTH_GRASP:
        what = {"policy": DEPTH_GRASP, "grasp_choice": cfg.depth_grasp_choice}
    else:
        what = {
            "checkpoint": str(Path(cfg.checkpoint).resolve()),
            # the path alone would let a retrained policy in the same folder resume the old one's episodes
            "weights": weights_digest(Path(cfg.checkpoint)),
            "encoder_checkpoint": str(Path(cfg.encoder_checkpoint).resolve()) if cfg.encoder_checkpoint else None,
        }
    return {
        **what,
        "objects": object_ids,
        "execute_steps": cfg.execute_steps,
        "binarize_gripper": cfg.binarize_gripper,
        "max_steps": cfg.max_steps,
        "seed": cfg.seed,
        "image_size": cfg.image_size,
        "mask_source": cfg.mask_source,
        "lighting": cfg.lighting,
        "distractors": cfg.distractors,
    }


def read_finished_trials(path: Path) -> dict[tuple[str, int], dict]:
    """(object_id, episode_ix) -> record of a JSON-lines file of finished trials; a line cut by a kill is skipped
    (that trial runs again). Evaluations and `lego-min demonstrator` resume from it."""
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
    if cfg.policy == DEPTH_GRASP:
        return _evaluate_depth_grasp(cfg)
    if cfg.checkpoint is None:
        raise UserError("pass --checkpoint (a policy folder written by `lego-min train`), or --policy depth-grasp "
                        "for the baseline without learning")
    checkpoint = Path(cfg.checkpoint)
    if not (checkpoint / "config.json").exists():
        if (checkpoint / "checkpoints" / "last" / "config.json").exists():
            raise FileNotFoundError(f"{checkpoint} is a training output folder; pass its checkpoint: {checkpoint / 'checkpoints' / 'last'}")
        raise FileNotFoundError(f"{checkpoint} is not a policy checkpoint (no config.json): run `lego-min train` first")
    _check_settings(cfg)
    return _locked(cfg, checkpoint, Path(cfg.out) if cfg.out else default_out(cfg))


def _evaluate_depth_grasp(cfg: EvalConfig) -> dict:
    from lego_min.policy.evaluation.depth_grasp import demo_config

    if cfg.checkpoint is not None or cfg.encoder_checkpoint is not None:
        raise UserError("--policy depth-grasp runs no checkpoint: drop --checkpoint / --encoder-checkpoint, or drop "
                        "--policy depth-grasp to evaluate that policy")
    if cfg.out is None:
        raise UserError("--policy depth-grasp has no checkpoint folder to write into: pass --out (e.g. "
                        "data/evals/depth-grasp-ycb16)")
    demo_config(cfg.depth_grasp_choice, cfg.max_steps)  # an unknown grasp choice fails here, before any worker
    _check_settings(cfg)
    return _locked(cfg, None, Path(cfg.out))


def _check_settings(cfg: EvalConfig) -> None:
    if cfg.execute_steps < 1 or cfg.max_steps < 1 or cfg.workers < 1:
        raise UserError("execute_steps, max_steps and workers must all be >= 1")
    if not cfg.lighting > 0 or cfg.distractors < 0:
        raise UserError(f"--lighting must be > 0 and --distractors >= 0, got {cfg.lighting} and {cfg.distractors}")
    from lego_min.vision.masks import mask_source_from_name

    mask_source_from_name(cfg.mask_source)  # an unknown mask source fails here, before any worker starts


def _locked(cfg: EvalConfig, checkpoint: Path | None, out: Path) -> dict:
    from lego_min.locks import FolderLock

    # one evaluation per folder: two appending to one episodes.jsonl would run every trial twice and mix the copies
    with FolderLock(out, "lego-min eval"):  # refused before its first trial, the folder it made goes too
        return _evaluate_into(cfg, checkpoint, out)


def _evaluate_into(cfg: EvalConfig, checkpoint: Path | None, out: Path) -> dict:
    toys_path = cfg.toys_path
    if toys_path is None and checkpoint is not None and may_name_training_toys(cfg.objects):
        toys = training_toys(checkpoint)  # 'toys' means the ones this policy was trained on
        if toys:
            from lego_min.toys import save_toys

            toys_path = save_toys(toys, out / "toys.json")
    object_ids = resolve_objects(cfg.objects, toys_path)
    stamp = fingerprint(cfg, object_ids)
    config_path = out / CONFIG_FILE
    if config_path.exists():
        stored = json.loads(config_path.read_text())["fingerprint"]
        # evaluations older than an option ran with what is now its default (the raw gripper command before that)
        stored = {"binarize_gripper": False, "mask_source": "gt", "lighting": 1.0, "distractors": 0, **stored}
        changed = sorted(k for k in stamp if k in stored and stored[k] != stamp[k])  # (older files lack "weights")
        if changed:
            raise UserError(
                f"{out} holds an evaluation with a different {', '.join(changed)}: pass another --out or delete it"
            )

    plan = episode_plan(object_ids, cfg.episodes_per_object, cfg.seed, stagger=VALIDATION_OBJECTS in cfg.objects)
    episodes_path = out / EPISODES_FILE
    done = read_finished_trials(episodes_path)
    todo = [task for task in plan if (task["object_id"], task["episode_ix"]) not in done]
    if done:
        print(f"resuming {out}: {len(plan) - len(todo)} of {len(plan)} episodes already done")
    worker_config = WorkerConfig(cfg, None if checkpoint is None else str(checkpoint), str(out),
                                 str(toys_path) if toys_path else None)
    t0 = time.perf_counter()
    record = json.dumps({"fingerprint": stamp, "config": config_dict(cfg)}, indent=2)
    if not todo:
        config_path.write_text(record)
    if todo:
        with contextlib.ExitStack() as files:
            sink = None
            for episode in _run_all(todo, worker_config, min(cfg.workers, len(todo))):
                if sink is None:  # the settings and the episodes file come with the first finished trial: an
                    # evaluation refused before it (a mask source that fails in the workers) leaves nothing to refuse
                    # its corrected rerun
                    config_path.write_text(record)
                    sink = files.enter_context(episodes_path.open("a"))
                    if episodes_path.stat().st_size and not episodes_path.read_bytes().endswith(b"\n"):
                        sink.write("\n")  # close a line cut by an interruption, so the next record starts clean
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
    from lego_min.policy.actions import checkpoint_embodiment
    from lego_min.sim.embodiment import PANDA

    body = PANDA if checkpoint is None else checkpoint_embodiment(json.loads((checkpoint / "config.json").read_text()))
    info = build_info(episodes, cfg, stamp, eval_s, len(todo), body)
    info["video_paths"] = [e["video"] for e in episodes if e.get("video")]
    highlights = write_highlights(out, episodes)
    if highlights:
        info["highlights_video"] = highlights
    (out / INFO_FILE).write_text(json.dumps(info, indent=2))
    (out / TABLE_FILE).write_text(markdown_table(info))
    return info


def _run_all(todo: list[dict], worker_config: WorkerConfig, workers: int):
    """Yield finished episodes, in this process (workers == 1) or from a pool (lego_min.workers)."""
    from lego_min.workers import run_tasks

    saved = dict(_WORKER)  # an evaluation inside a worker of another (the ladder's) keeps the outer one's state

    def close_here() -> None:
        for name in ("env", "twin"):
            if _WORKER.get(name) is not None:
                _WORKER[name].close()
        _WORKER.clear()
        _WORKER.update(saved)

    yield from run_tasks(_run_task, todo, _init_worker, worker_config, workers, close_worker=close_here)
