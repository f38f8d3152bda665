"""`lego-min demonstrator`: the demos' own grasp choice and planner on exactly the trials of `lego-min eval`.

A cloned policy can at best do what its demonstrator does. This runs the demonstrator (a grasp choice of
`lego_min.sim.demos`, mplib's plan to the pre-grasp, the descent, close and lift) from the object's true pose on
the evaluation protocol's trials: the same objects, grid placements, yaws and reset seeds (`episode_plan`,
`evaluation_grid`), no cameras, success by the same rule (the env's: held above the success height). A trial
gets up to `executions` executions, each on a fresh reset of the same seed with the next candidates the planner
did not reject; `success_first` is the first one's outcome, the ceiling a one-shot policy is held to.

With `--pair eval_info.json` each trial is set beside a policy's: how many of the demonstrator's lifts the
policy keeps, and which it lifts on its own. Every trial is appended to trials.jsonl as it ends, so a rerun
resumes where a kill stopped it; a rerun under other settings is refused.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from lego_min.errors import UserError
from lego_min.policy.evaluation.protocol import VALIDATION_OBJECTS, episode_plan

TRIALS_FILE = "trials.jsonl"
CONFIG_FILE = "demonstrator_config.json"
INFO_FILE = "demonstrator_info.json"


@dataclass
class DemonstratorConfig:
    """The demonstrator on the evaluation's trials."""

    out: Path
    """output folder: trials.jsonl (one line a trial), demonstrator_info.json"""
    objects: tuple[str, ...] = ("ycb16",)
    """as `lego-min eval --objects`: ycb16 (the test set: measure once), val-toys, val-objects or ids"""
    episodes_per_object: int = 16
    """as `lego-min eval`: the first n grid placements of each object"""
    seed: int = 0
    """the evaluation's base seed (`lego-min eval`'s default: 0)"""
    grasp_choice: str = "best"
    """the demos' grasp choice (lego_min.sim.demos.GRASP_CHOICES): best, rule, canonical, tolerant, diverse"""
    executions: int = 1
    """executions per trial, each on a fresh reset of the same seed with the next unrejected candidates"""
    max_width: float | None = None
    """widest object gap a grasp accepts (m); default: GraspConfig.max_width, what the demos were collected with"""
    pair: Path | None = None
    """a policy's eval_info.json over the same trials: what it keeps of the demonstrator's lifts"""
    workers: int = 1
    """parallel worker processes (spawn); 1 runs in this process"""
    toys_path: Path | None = None
    """toys JSON for toy ids that are not validation toys"""
    max_candidates: int = field(default=6)
    """grasp candidates planned per execution (DemoConfig.max_candidates, the demos' setting)"""


def fingerprint(config: DemonstratorConfig, object_ids: list[str]) -> dict:
    """What the stored trials depend on: a resumed run must match it."""
    return {"objects": object_ids, "episodes_per_object": config.episodes_per_object, "seed": config.seed,
            "grasp_choice": config.grasp_choice, "executions": config.executions, "max_width": config.max_width,
            "max_candidates": config.max_candidates}


def demo_config(config: DemonstratorConfig):
    from lego_min.sim.demos import DemoConfig
    from lego_min.sim.grasps import GraspConfig

    grasp = GraspConfig() if config.max_width is None else GraspConfig(max_width=config.max_width)
    return DemoConfig(grasp_choice=config.grasp_choice, grasp=grasp, max_candidates=config.max_candidates)


_WORKER: dict = {}


def _init_worker(config: DemonstratorConfig) -> None:
    from lego_min.sim.demos import make_planning_env
    from lego_min.sim.planner import ArmPlanner

    _WORKER.clear()
    _WORKER["config"] = config
    _WORKER["env"] = make_planning_env()
    _WORKER["planner"] = ArmPlanner(_WORKER["env"], demo_config(config).planner)
    _WORKER["object"] = None


def _close_worker() -> None:
    if _WORKER.get("env") is not None:
        _WORKER["env"].close()
    _WORKER.clear()


def _run_trial(task: dict) -> dict:
    """One trial: up to `executions` executions of the demonstrator, each from a fresh reset of the trial's seed."""
    import numpy as np

    from lego_min.policy.evaluation.objects import object_spec
    from lego_min.policy.evaluation.rollout import placement_dict
    from lego_min.sim.demos import ordered_candidates, object_pose_matrix, object_world_mesh, plan_and_execute
    from lego_min.sim.env import evaluation_grid

    config: DemonstratorConfig = _WORKER["config"]
    env, planner = _WORKER["env"], _WORKER["planner"]
    demo = demo_config(config)
    if _WORKER["object"] != task["object_id"]:
        env.reset(options={"object": object_spec(task["object_id"], config.toys_path)})
        _WORKER["object"] = task["object_id"]
    placement = evaluation_grid(task["grid_seed"])[task["placement"]]
    t0 = time.perf_counter()
    env.reset(seed=task["seed"], options={"placement": placement})
    mesh, com = object_world_mesh(env)
    rng = np.random.default_rng(task["seed"])
    candidates = ordered_candidates(config.grasp_choice, mesh, com, demo.grasp, rng, task["seed"], [],
                                    object_pose_matrix(env))
    outcomes: list[str] = []
    first = None
    while candidates and len(outcomes) < config.executions:
        if outcomes:  # a failed execution leaves the scene moved: the same reset again
            env.reset(seed=task["seed"], options={"placement": placement})
        result = plan_and_execute(env, planner, candidates, demo, rng)
        outcomes.append(result.reason)
        if result.grasp is None:  # nothing planned among these candidates: none further will be executed
            break
        if first is None:  # the first executed grasp: what the trial records
            first = result
        if result.success:
            break
        used = next(i for i, g in enumerate(candidates) if g is result.grasp)
        candidates = candidates[used + 1:]
    if not candidates and not outcomes:
        outcomes.append("no_grasp")
    grasp = first.grasp if first is not None else None
    return {
        **{k: task[k] for k in ("episode_ix", "object_id", "trial", "placement", "seed", "grid_seed")},
        "success_first": outcomes[:1] == ["ok"],
        "success": "ok" in outcomes,
        "outcomes": outcomes,
        "placement_pose": placement_dict(placement),
        "grasp_center": None if grasp is None else [round(float(v), 4) for v in grasp.center],
        "com": [round(float(v), 4) for v in com],
        "time_s": round(time.perf_counter() - t0, 2),
    }


def successes(per_episode: list[dict]) -> dict[tuple[str, int], bool]:
    """(object_id, episode_ix) -> success, from an eval_info.json's per_episode: the key trials are paired on."""
    return {(e["object_id"], int(e["episode_ix"])): bool(e["success"]) for e in per_episode}


def read_policy(path: Path, plan: list[dict]) -> tuple[dict[tuple[str, int], bool], str]:
    """A policy's per-trial success from its eval_info.json, checked to cover exactly these trials, and its name
    (the checkpoint its evaluation ran)."""
    try:
        info = json.loads(Path(path).read_text())
        policy = successes(info["per_episode"])
        name = str((info.get("config") or {}).get("checkpoint") or path)
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as error:
        raise UserError(f"--pair {path}: not a readable eval_info.json ({error}); pass the eval_info.json "
                        "`lego-min eval` wrote") from None
    missing = [(t["object_id"], t["episode_ix"]) for t in plan if (t["object_id"], t["episode_ix"]) not in policy]
    if missing:
        raise UserError(f"--pair {path} lacks {len(missing)} of these {len(plan)} trials (first: {missing[0]}): pass "
                        "the --objects, --episodes-per-object and --seed of its evaluation")
    return policy, name


def summarize(trials: list[dict], policy: dict[tuple[str, int], bool] | None) -> dict:
    """Totals and the per-object table; with a policy, what it keeps of the demonstrator's lifts and adds to them."""
    per_object: dict[str, dict] = {}
    for t in trials:
        row = per_object.setdefault(t["object_id"], {"trials": 0, "demonstrator_first": 0, "demonstrator": 0})
        row["trials"] += 1
        row["demonstrator_first"] += t["success_first"]
        row["demonstrator"] += t["success"]
        if policy is not None:
            lifted = policy[(t["object_id"], t["episode_ix"])]
            row["policy"] = row.get("policy", 0) + lifted
            row["kept"] = row.get("kept", 0) + (lifted and t["success_first"])
    summary = {key: sum(row[key] for row in per_object.values()) for key in ("trials", "demonstrator_first", "demonstrator")}
    summary["no_candidate"] = sum(t["outcomes"] in (["no_grasp"], []) for t in trials)
    reasons: dict[str, int] = {}
    for t in trials:
        if not t["success_first"]:
            reason = t["outcomes"][0] if t["outcomes"] else "no_grasp"
            reasons[reason] = reasons.get(reason, 0) + 1
    summary["first_failures"] = dict(sorted(reasons.items()))
    if policy is not None:
        summary["policy"] = sum(row["policy"] for row in per_object.values())
        summary["kept"] = sum(row["kept"] for row in per_object.values())
        summary["policy_only"] = summary["policy"] - summary["kept"]
        summary["kept_share"] = round(summary["kept"] / summary["demonstrator_first"], 3) if summary["demonstrator_first"] else None
    return {"summary": summary, "per_object": per_object}


def run_demonstrator(config: DemonstratorConfig) -> dict:
    """Run (or resume) the demonstrator on the evaluation's trials; writes and returns demonstrator_info.json."""
    from lego_min.locks import FolderLock
    from lego_min.policy.evaluation.objects import resolve_objects
    from lego_min.policy.evaluation.run import read_finished_trials
    from lego_min.sim.demos import GRASP_CHOICES
    from lego_min.workers import run_tasks

    if config.grasp_choice not in GRASP_CHOICES:
        raise UserError(f"--grasp-choice {config.grasp_choice!r}: choose one of {GRASP_CHOICES}")
    if config.executions < 1 or config.episodes_per_object < 1 or config.workers < 1 or config.max_candidates < 1:
        raise UserError("--executions, --episodes-per-object, --workers and --max-candidates must all be >= 1")
    object_ids = resolve_objects(config.objects, config.toys_path)
    plan = episode_plan(object_ids, config.episodes_per_object, config.seed, stagger=VALIDATION_OBJECTS in config.objects)
    policy, policy_name = read_policy(config.pair, plan) if config.pair is not None else (None, None)  # before anything is written
    out = Path(config.out)
    stamp = fingerprint(config, object_ids)
    config_path = out / CONFIG_FILE
    if config_path.exists():
        stored = json.loads(config_path.read_text())["fingerprint"]
        changed = sorted(k for k in stamp if stored.get(k) != stamp[k])
        if changed:
            raise UserError(f"{out} holds demonstrator trials with a different {', '.join(changed)}: pass another --out")
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out, "demonstrator"):
        config_path.write_text(json.dumps({"fingerprint": stamp}, indent=2))
        trials_path = out / TRIALS_FILE
        done = read_finished_trials(trials_path)
        todo = [t for t in plan if (t["object_id"], t["episode_ix"]) not in done]
        if done:
            print(f"resuming {out}: {len(plan) - len(todo)} of {len(plan)} trials already done")
        t0 = time.perf_counter()
        with trials_path.open("a") as sink:
            if trials_path.stat().st_size and not trials_path.read_bytes().endswith(b"\n"):
                sink.write("\n")  # close a line cut by a kill
            for trial in run_tasks(_run_trial, todo, _init_worker, config, min(config.workers, max(1, len(todo))),
                                   close_worker=_close_worker):
                sink.write(json.dumps(trial) + "\n")
                sink.flush()
                done[(trial["object_id"], trial["episode_ix"])] = trial
                print(f"  {trial['object_id']:<28} placement {trial['placement']:2d}: "
                      f"{'lifted' if trial['success_first'] else 'failed'} ({', '.join(trial['outcomes'])}) "
                      f"[{len(done)}/{len(plan)}]", flush=True)
        wanted = [(t["object_id"], t["episode_ix"]) for t in plan]
        trials = [done[k] for k in wanted]
        info = {
            "what": "the demos' grasp choice and planner from the object's true pose on the evaluation protocol's trials",
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(config).items()},
            "fingerprint": stamp,
            "paired_with": str(config.pair) if config.pair else None,
            "policy": policy_name,
            "seconds": round(time.perf_counter() - t0, 1),
            **summarize(trials, policy),
            "trials": [{**t, **({"policy_success": policy[(t["object_id"], t["episode_ix"])]} if policy else {})}
                       for t in trials],
        }
        (out / INFO_FILE).write_text(json.dumps(info, indent=2) + "\n")
    return info


def format_summary(info: dict) -> str:
    s = info["summary"]
    line = (f"demonstrator ({info['config']['grasp_choice']}): {s['demonstrator_first']}/{s['trials']} lifted on the first "
            f"execution, {s['demonstrator']}/{s['trials']} within {info['config']['executions']}; first failures "
            f"{s['first_failures']}")
    if "kept" in s:
        line += (f"\npolicy: {s['policy']}/{s['trials']}; keeps {s['kept']} of the demonstrator's {s['demonstrator_first']} "
                 f"lifts ({100 * (s['kept_share'] or 0):.0f} %), lifts {s['policy_only']} the demonstrator fails")
    return line


def run(argv: list[str], prog: str) -> int:
    import tyro

    config = tyro.cli(DemonstratorConfig, args=argv, prog=prog)
    info = run_demonstrator(config)
    print(format_summary(info))
    print(f"wrote {Path(config.out) / INFO_FILE}")
    return 0
