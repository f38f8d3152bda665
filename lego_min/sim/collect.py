"""Collecting demonstrations of many toys (`lego-min collect`): shards, worker processes, resume, top-up.

Toys are split across `--shard i/n` and then across spawned worker processes, each with its own env and
planner (`lego_min.sim.demos` makes one toy's demos). Each finished episode is written crash-safely to its own
file (`recording.write_episode`), so a killed run loses at most the episode in flight and a restart skips the
episodes already on disk; a toy's stats file marks it finished. At the end the files are merged into
ManiSkill's trajectories.h5/.json and stats.json.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from lego_min.errors import UserError
from lego_min.sim import recording
from lego_min.sim.cameras import POLICY_CAMERAS
from lego_min.sim.demos import GRASP_CHOICES, DemoConfig, collect_toy_demos, make_planning_env
from lego_min.sim.grasps import GraspConfig
from lego_min.sim.planner import ArmPlanner, PlannerConfig


@dataclass
class CollectConfig:
    """A collection run (also the `lego-min collect` options)."""

    out: Path
    toys: str = "paper"  # "paper" (the 250), an integer N (first N of the paper set), or a toys .json
    demos_per_toy: int = 4
    workers: int = 1
    shard: str = "0/1"  # "i/n": this job collects toys i, i+n, i+2n, ...
    render: bool = False  # render observations_<size>.h5 after planning
    image_size: int = 128
    cameras: tuple[str, ...] = POLICY_CAMERAS
    seed: int = 0
    max_attempts_per_demo: int = 6
    min_demos: int = 0  # if the toys give fewer demos (some cannot be grasped), collect extra demos of the others
    # "diverse" (the paper's varied grasps), "best" (one grasp per object state), "canonical" (the best after
    # fixing the closing axis by the object's footprint, lego_min.sim.grasps.canonical_order) or "tolerant" (the
    # grasp that forgives the most sideways error, lego_min.sim.grasps.tolerant_order)
    grasp_choice: str = "diverse"
    reach_noise: float = 0.0  # DART: std (rad) of the smooth joint offset executed during the reach; labels stay the plan's
    # largest angle between a grasp's approach and straight down (degrees); 5: top-down grasps only
    approach_cone_deg: float = GraspConfig.approach_cone_deg
    descent_steps: int = DemoConfig.descent_steps  # the descent to the grasp takes at least this many steps (0: the planner's)
    grasp_settle_steps: int | None = None  # steps at the grasp, gripper open, before closing (None: DemoConfig.settle_steps)
    # the body: "panda" (planned antipodal grasps) or "inspire_left" (the H1-2's hand, scripted hand grasps of
    # lego_min.sim.hand_demos; the grasp options above are the Panda's)
    embodiment: str = "panda"
    progress: bool = True


def parse_shard(shard: str) -> tuple[int, int]:
    try:
        index, count = (int(x) for x in str(shard).split("/"))
    except ValueError:
        raise UserError(f"--shard must look like i/n (e.g. 0/4), got {shard!r}") from None
    if count < 1 or not 0 <= index < count:
        raise UserError(f"--shard {shard!r}: need n >= 1 and 0 <= i < n")
    return index, count


def resolve_toys(toys: str) -> list:
    """'paper' -> the paper's 250 toys; 'val' -> the 48 validation toys; 'N' -> the first N of the paper set;
    a path -> lego_min.toys.load_toys."""
    from lego_min.toys import load_toys, paper_toy_set, validation_toy_set

    text = str(toys)
    if text == "paper":
        return paper_toy_set()
    if text == "val":
        return validation_toy_set()
    if text.isdigit():
        everything = paper_toy_set()
        if not 1 <= int(text) <= len(everything):
            raise UserError(f"--toys {text}: choose 1..{len(everything)} toys of the paper set, or pass a toys .json")
        return everything[: int(text)]
    path = Path(text).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"--toys {text!r}: not 'paper', 'val', a number, or an existing toys .json (see `lego-min toys`)")
    return load_toys(path)


@dataclass(frozen=True)
class DemoJob:
    """Demos of one toy for a worker to make: `n_demos` demos from demo index `first_demo_index`, written as
    episodes `first_episode_id`, ...; `stats_name` names its stats file (stats/<stats_name>.json)."""

    toy_index: int
    toy: dict  # Toy.to_dict()
    first_episode_id: int
    first_demo_index: int
    n_demos: int
    stats_name: str


@dataclass
class WorkerBatch:
    """Everything one worker process needs: its jobs and the collection's settings."""

    out: str
    jobs: list[DemoJob]
    demo_config: dict | None  # DemoConfig as a dict (None: the defaults)
    skip: list[int]  # episode ids already on disk
    seed: int
    max_attempts: int
    queue: object = None  # progress messages ("episode" | "toy", toy_id), or None
    embodiment: str = "panda"


def _worker(batch: WorkerBatch) -> list[dict]:
    """One worker process: its own env and planner, and its jobs one after the other."""
    out = batch.out
    queue = batch.queue if batch.queue is not None else _POOL_PROGRESS  # a pool worker reports through its initializer's queue
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from lego_min.toys import Toy

    config = DemoConfig(**batch.demo_config) if batch.demo_config else DemoConfig()
    env = make_planning_env(batch.embodiment)
    env.reset(seed=0)
    hand = batch.embodiment != "panda"
    planner = None if hand else ArmPlanner(env, config.planner)
    all_stats = []
    for job in batch.jobs:
        toy = Toy.from_dict(job.toy)

        written = []

        def store(episode, _queue=queue, _written=written):
            recording.write_episode(out, episode)
            _written.append(episode.episode_id)
            if _queue is not None:
                _queue.put(("episode", episode.toy_id))

        cpu0 = time.process_time()
        if hand:
            from lego_min.sim.hand_demos import HandGraspConfig, collect_hand_toy_demos

            stats = collect_hand_toy_demos(env, toy, job.toy_index, job.n_demos, job.first_episode_id, HandGraspConfig(),
                                           set(batch.skip), batch.seed, batch.max_attempts, on_episode=store,
                                           first_demo_index=job.first_demo_index)
        else:
            stats = collect_toy_demos(env, planner, toy, job.toy_index, job.n_demos, job.first_episode_id, config,
                                      set(batch.skip), batch.seed, batch.max_attempts, on_episode=store,
                                      first_demo_index=job.first_demo_index)
        stats_dict = asdict(stats)
        stats_dict["cpu_seconds"] = time.process_time() - cpu0  # this toy's cost without start-up or contention
        stats_path = Path(out) / "stats" / f"{job.stats_name}.json"
        # the episodes this toy has on disk: one deleted later (a corrupt file) makes the toy unfinished again
        earlier = recording.read_json(stats_path).get("episodes", []) if stats_path.exists() else []
        stats_dict["episodes"] = sorted(set(earlier) | set(written))
        stats_path.parent.mkdir(parents=True, exist_ok=True)
        recording.atomic_write_text(stats_path, json.dumps(stats_dict))
        all_stats.append(stats_dict)
        if queue is not None:
            queue.put(("toy", toy.toy_id))
    env.close()
    return all_stats


def collect_demos(config: CollectConfig, demo_config: DemoConfig | None = None) -> Path:
    """Collect (or resume) a demo dataset; returns the dataset folder. See the module docstring."""
    out = Path(config.out).expanduser()
    shard_index, shard_count = parse_shard(config.shard)
    if config.demos_per_toy < 1 or config.workers < 1:
        raise UserError("--demos-per-toy and --workers must be >= 1")
    if config.min_demos and shard_count > 1:
        raise UserError("--min-demos counts the demos of the whole collection: use it with a single shard (--shard 0/1)")
    if config.grasp_choice not in GRASP_CHOICES:
        raise UserError(f"--grasp-choice {config.grasp_choice!r}: choose one of {GRASP_CHOICES}")
    if config.reach_noise < 0:
        raise UserError(f"--reach-noise must be >= 0 (rad), got {config.reach_noise}")
    if not 0 < config.approach_cone_deg <= 90:
        raise UserError(f"--approach-cone-deg must lie in (0, 90] degrees from straight down, got {config.approach_cone_deg}")
    if config.descent_steps < 0 or (config.grasp_settle_steps is not None and config.grasp_settle_steps < 0):
        raise UserError(f"--descent-steps and --grasp-settle-steps must be >= 0, got {config.descent_steps} and "
                        f"{config.grasp_settle_steps}")
    chosen = (config.grasp_choice, config.reach_noise, config.approach_cone_deg, config.descent_steps, config.grasp_settle_steps)
    defaults = (DemoConfig.grasp_choice, DemoConfig.reach_noise, GraspConfig.approach_cone_deg, DemoConfig.descent_steps,
                DemoConfig.grasp_settle_steps)
    from lego_min.sim.embodiment import embodiment

    embodiment(config.embodiment)  # an unknown body fails here, naming the known ones
    if config.embodiment != "panda" and chosen != defaults:
        raise UserError(f"--grasp-choice, --reach-noise, --approach-cone-deg, --descent-steps and --grasp-settle-steps "
                        f"shape the Panda's planned grasps; --embodiment {config.embodiment} uses scripted hand grasps")
    if demo_config is None and chosen != defaults:
        demo_config = DemoConfig(grasp_choice=config.grasp_choice, reach_noise=config.reach_noise,
                                 descent_steps=config.descent_steps, grasp_settle_steps=config.grasp_settle_steps,
                                 grasp=GraspConfig(approach_cone_deg=config.approach_cone_deg))
    toys = resolve_toys(config.toys)
    from lego_min.locks import FolderLock

    # a second collection of the same shard into this folder is refused, naming this one (other shards may run)
    with FolderLock(out, f"lego-min collect {shard_index}of{shard_count}" if shard_count > 1 else "lego-min collect"):
        return _collect_locked(out, config, demo_config, toys, shard_index, shard_count)


def _collect_locked(out: Path, config: CollectConfig, demo_config, toys: list, shard_index: int, shard_count: int) -> Path:
    _check_run_matches(out, config, toys)
    (out / "stats").mkdir(parents=True, exist_ok=True)  # after every check: a refused collection leaves none
    mine = [(i, t.to_dict()) for i, t in enumerate(toys) if i % shard_count == shard_index]
    done = recording.completed_episode_ids(out)
    finished = _finished_jobs(out / "stats", done)
    todo = [DemoJob(i, t, i * config.demos_per_toy, 0, config.demos_per_toy, t["toy_id"]) for i, t in mine
            if t["toy_id"] not in finished and any(i * config.demos_per_toy + d not in done for d in range(config.demos_per_toy))]
    wanted = len(mine) * config.demos_per_toy
    already = sum(1 for i, _ in mine for d in range(config.demos_per_toy) if i * config.demos_per_toy + d in done)
    demo_dict = asdict(demo_config) if demo_config is not None else None
    if demo_dict is not None:  # nested dataclasses travel as dicts; rebuild them in the worker
        demo_dict["grasp"] = GraspConfig(**demo_dict["grasp"])
        demo_dict["planner"] = PlannerConfig(**demo_dict["planner"])
    t0 = time.perf_counter()
    if todo:
        _run_workers(out, todo, config, demo_dict, done, wanted, already)
    if config.min_demos:
        _top_up(out, toys, config, demo_dict)
    seconds = time.perf_counter() - t0
    summarize(out, toys, mine, config, seconds)
    if config.render:
        from lego_min.sim.replay import render_observations

        render_observations(out, image_size=config.image_size, cameras=config.cameras, workers=config.workers,
                            progress=config.progress)
    return out


def _finished_jobs(stats_dir: Path, done: set[int]) -> set[str]:
    """A toy (or extra demo) is finished when its stats file exists (written after its last attempt), even if it
    fell short, unless an episode it wrote is gone (deleted as corrupt): then it collects that episode again."""
    finished = set()
    for path in sorted(stats_dir.glob("*.json")):
        wrote = recording.read_json(path).get("episodes")  # None: a file of an older version, which did not say
        gone = [e for e in wrote or [] if e not in done]
        if gone:
            print(f"collect: {path.stem}'s episode(s) {gone} are no longer on disk: collecting them again")
        else:
            finished.add(path.stem)
    return finished


def _check_run_matches(out: Path, config: CollectConfig, toys: list) -> None:
    """A resumed run must use the same toys and demos per toy, or episode ids would mean other things."""
    run_file = out / "run.json"
    current = dict(toys=[t.toy_id for t in toys], demos_per_toy=config.demos_per_toy, seed=config.seed)
    if config.grasp_choice != DemoConfig.grasp_choice:  # recorded only when not the default (older runs match)
        current["grasp_choice"] = config.grasp_choice
    if config.reach_noise:
        current["reach_noise"] = config.reach_noise
    if config.approach_cone_deg != GraspConfig.approach_cone_deg:
        current["approach_cone_deg"] = config.approach_cone_deg
    if config.descent_steps != DemoConfig.descent_steps:
        current["descent_steps"] = config.descent_steps
    if config.grasp_settle_steps is not None:
        current["grasp_settle_steps"] = config.grasp_settle_steps
    if config.embodiment != "panda":
        current["embodiment"] = config.embodiment
    if run_file.exists():
        previous = recording.read_json(run_file)
        if previous != current:
            raise UserError(
                f"{out} holds a collection with other settings ({run_file}: demos_per_toy="
                f"{previous.get('demos_per_toy')}, {len(previous.get('toys', []))} toys, seed {previous.get('seed')}). "
                "Use another --out folder, or the same --toys/--demos-per-toy/--seed to resume."
            )
    else:
        recording.atomic_write_text(run_file, json.dumps(current))


def extra_demo_jobs(toys: list, demos_per_toy: int, done: set[int], rounds: int = 2) -> list[DemoJob]:
    """The extra demos that can make up a shortfall, in the order they are tried: one more demo of each toy whose
    demos all succeeded, in toy order, then a second round. Extra j is episode len(toys) * demos_per_toy + j, so
    its id, toy and seeds are fixed once the main pass is done, and a resumed top-up continues where it stopped."""
    graspable = [(i, t) for i, t in enumerate(toys) if all(i * demos_per_toy + d in done for d in range(demos_per_toy))]
    base = len(toys) * demos_per_toy
    jobs = []
    for j in range(rounds * len(graspable)):
        i, toy = graspable[j % len(graspable)]
        jobs.append(DemoJob(i, toy.to_dict(), base + j, demos_per_toy + j // len(graspable), 1, f"extra/ep_{base + j:06d}"))
    return jobs


def _top_up(out: Path, toys: list, config: CollectConfig, demo_dict) -> None:
    """Collect extra demos until the collection holds config.min_demos (or every extra has been tried)."""
    while True:
        done = recording.completed_episode_ids(out)
        missing = config.min_demos - len(done)
        if missing <= 0:
            return
        tried = _finished_jobs(out / "stats" / "extra", done)
        jobs = [job for job in extra_demo_jobs(toys, config.demos_per_toy, done) if Path(job.stats_name).name not in tried]
        if not jobs:
            print(f"collect: {len(done)} demos, short of --min-demos {config.min_demos}: every extra demo was tried")
            return
        if config.progress:
            print(f"collect: {len(done)} demos; collecting extra demos of graspable toys towards {config.min_demos}")
        _run_workers(out, jobs[:missing], config, demo_dict, done, len(done) + missing, len(done))


def _split(jobs: list, n: int) -> list[list]:
    return [jobs[i::n] for i in range(n) if jobs[i::n]]


_POOL_PROGRESS = None  # a pool worker's progress queue (set by _init_pool_worker)


def _init_pool_worker(parent_pid: int, queue) -> None:
    global _POOL_PROGRESS
    from lego_min.locks import die_with_parent

    die_with_parent(parent_pid)
    _POOL_PROGRESS = queue


def _run_workers(out, todo, config, demo_dict, done, wanted, already) -> None:
    from tqdm.auto import tqdm

    bar = tqdm(total=wanted, initial=already, desc="demos", unit="demo", disable=not config.progress)
    if config.workers == 1:
        class _BarQueue:
            def put(self, item):
                if item[0] == "episode":
                    bar.update(1)
        _worker(WorkerBatch(str(out), todo, demo_dict, sorted(done), config.seed, config.max_attempts_per_demo, _BarQueue(),
                            config.embodiment))
        bar.close()
        return
    context = mp.get_context("spawn")  # a fresh interpreter per worker: SAPIEN/PhysX state is not fork-safe
    # A plain queue handed to each worker as it starts (no Manager: a manager is one more process, and one that
    # outlives a killed collection); workers die with this process, so a kill leaves nothing writing into the folder.
    queue = context.Queue()
    chunks = _split(todo, config.workers)
    with context.Pool(len(chunks), initializer=_init_pool_worker, initargs=(os.getpid(), queue)) as pool:
        pending = pool.map_async(_worker, [WorkerBatch(str(out), c, demo_dict, sorted(done), config.seed,
                                                       config.max_attempts_per_demo, embodiment=config.embodiment)
                                           for c in chunks])
        while not pending.ready() or not queue.empty():
            try:
                kind, _ = queue.get(timeout=0.5)
            except Exception:
                continue
            if kind == "episode":
                bar.update(1)
        pending.get()  # re-raise a worker's exception here
    bar.close()


def summarize(out: Path, toys: list, mine: list, config: CollectConfig, seconds: float) -> dict:
    """Merge episodes into the ManiSkill files, write stats.json and print per-toy and per-size stats."""
    from lego_min.sim.env import ENV_ID, MAX_EPISODE_STEPS

    body = {"embodiment": config.embodiment} if config.embodiment != "panda" else {}
    index = recording.finalize(out, env_info=dict(env_id=ENV_ID, max_episode_steps=MAX_EPISODE_STEPS,
                                                  env_kwargs=dict(control_mode="pd_joint_pos", obs_mode="none", **body)))
    per_toy = {}
    for toy in toys:
        path = out / "stats" / f"{toy.toy_id}.json"
        if path.exists():
            per_toy[toy.toy_id] = recording.read_json(path)
    by_size: dict[int, dict] = {}
    totals = dict(attempts=0, successes=0, failures={})
    for s in per_toy.values():
        row = by_size.setdefault(s["n_primitives"], dict(toys=0, attempts=0, successes=0))
        row["toys"] += 1
        row["attempts"] += s["attempts"]
        row["successes"] += s["successes"]
        totals["attempts"] += s["attempts"]
        totals["successes"] += s["successes"]
        for reason, count in s["failures"].items():
            totals["failures"][reason] = totals["failures"].get(reason, 0) + count
    for row in by_size.values():
        row["success_rate"] = row["successes"] / max(row["attempts"], 1)
    stats = dict(
        episodes=len(index), wanted=max(len(toys) * config.demos_per_toy, config.min_demos), this_run_seconds=seconds,
        extra_episodes=sum(1 for r in index if r["episode_id"] >= len(toys) * config.demos_per_toy),
        totals=totals, by_n_primitives={str(k): by_size[k] for k in sorted(by_size)}, per_toy=per_toy,
        missing=[t.toy_id for t in toys if sum(1 for r in index if r["toy_id"] == t.toy_id) < config.demos_per_toy],
    )
    recording.atomic_write_text(out / "stats.json", json.dumps(stats, indent=1))
    if config.progress:
        print(format_stats(stats))
    return stats


def format_stats(stats: dict) -> str:
    lines = [f"{stats['episodes']} / {stats['wanted']} demos on disk"]
    tot = stats["totals"]
    lines.append(f"attempts {tot['attempts']}, successes {tot['successes']}, candidate failures {tot['failures']}")
    lines.append("n_primitives  toys  attempts  successes  success/attempt")
    for k, row in stats["by_n_primitives"].items():
        lines.append(f"{k:>12}  {row['toys']:>4}  {row['attempts']:>8}  {row['successes']:>9}  {row['success_rate']:>15.2f}")
    if stats["missing"]:
        lines.append(f"toys short of demos (gave up after max attempts): {stats['missing'][:10]}{' ...' if len(stats['missing']) > 10 else ''}")
    return "\n".join(lines)
