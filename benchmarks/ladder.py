"""The ladder of chapter 5: where the success goes, one measured rung at a time, on the validation toys only.

    python benchmarks/ladder.py --run data/runs/course --name oracle-c16 --pooling oracle --history 16 --epochs 10
    python benchmarks/ladder.py --run data/runs/course --name detpool-c16 --pooling detpool --history 16 --epochs 10
    python benchmarks/ladder.py --run data/runs/course --name detpool-c16-noring-s0 --without ring --seed 0

The runs they read: `lego-min pipeline --profile course --root data/runs/course --grasp-choice diverse
--until features` (the diverse-grasp demos), `--root data/runs/course-best` (the course profile's best-grasp
demos) and `--root data/runs/course-dart --poolings detpool --reach-noise 0.05 --until features` (DART).

Each rung trains a policy from the run's feature cache (the `course` pipeline's, after `--until features`),
logs its L1 on the validation toys' demos, and evaluates it in closed loop on the 48 validation toys (one
staggered grid placement each). ycb16 is never touched here: it is the test set, measured once at the end
by the pipeline. Training and evaluation resume, so an interrupted rung continues where it stopped.

Writes results/ladder/<name>.json (small, committed): the command, the settings, training and validation
L1, closed-loop success with its interval, and how the failed trials ended.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def closing_summary(episodes: list[dict]) -> dict:
    """How trials ended and the median closing offset (lego_min.report.trial_endings), rounded for the file."""
    from lego_min.report import trial_endings

    ended = trial_endings(episodes)
    keys = ("lifted_then_lost", "closed_nothing_lifted", "never_closed", "close_offset_horizontal_median_cm",
            "close_offset_vertical_median_cm", "min_tcp_distance_median_cm")
    return {k: round(ended[k], 2) if isinstance(ended[k], float) else ended[k] for k in keys}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="one rung of the ladder, on the validation toys")
    parser.add_argument("--run", type=Path, required=True, help="a pipeline run folder that has finished its features step")
    parser.add_argument("--name", required=True, help="rung name: results/ladder/<name>.json")
    parser.add_argument("--pooling", default="detpool", help="detpool, mean, cls, attn or oracle (the true object state)")
    parser.add_argument("--history", type=int, default=16, help="C: steps of history the policy sees (paper: 16)")
    parser.add_argument("--chunk", type=int, default=16, help="K: future actions predicted at once (paper: 16; its ablation: 4, 8)")
    parser.add_argument("--epochs", type=float, default=10.0)
    parser.add_argument("--preset", default="mini")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--lr", type=float, default=5e-4)
    parser.add_argument("--dropout", type=float, default=0.0)
    parser.add_argument("--history-noise", type=float, default=0.0, help="std of noise on past states (TrainConfig.history_noise)")
    parser.add_argument("--state-noise", type=float, default=0.0,
                        help="std in radians of noise on every state's joints (TrainConfig.state_noise; arm4r: 0.005)")
    parser.add_argument("--episodes-every", type=int, default=1,
                        help="train on every n-th demo (2: one demo per toy, half the data; the epochs stay the same)")
    parser.add_argument("--oracle-octaves", type=int, default=6, help="octaves of the oracle's encoding (pooling oracle)")
    parser.add_argument("--action-mode", default="absolute",
                        help="absolute joint targets (paper), delta, or tcp: hand poses + inverse kinematics (lego_min.experiments.tcp_actions)")
    parser.add_argument("--seed", type=int, default=0, help="initialisation and batch order (TrainConfig.seed)")
    parser.add_argument("--execute-steps", type=int, default=8)
    parser.add_argument("--raw-gripper", action="store_true",
                        help="send the regressed gripper command as it is (the rungs measured before binarising was the default)")
    parser.add_argument("--max-steps", type=int, default=160)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--note", default="", help="what this rung tests, for the results file")
    parser.add_argument("--features", type=Path, default=None,
                        help="train on this feature cache instead of the run's (the rung is still written under --run)")
    parser.add_argument("--val-features", type=Path, default=None,
                        help="with --features: the validation demos' cache made with the same encoder (the validation L1)")
    parser.add_argument("--demos", type=Path, default=None,
                        help="with --pooling oracle: train on this rendered demo dataset's states and actions (no feature cache, "
                             "no encoder needed); the rung is written under --run")
    parser.add_argument("--dagger", type=Path, action="append", default=[],
                        help="also train on this DAgger dataset (lego_min.experiments.dagger; repeat for rounds): with --demos "
                             "(the oracle) its states, with --features its feature cache of the same name, DAGGER/features/<name> "
                             "(lego-min render, then lego-min features with the same encoder)")
    parser.add_argument("--without", default=None,
                        help="train only on the run's toys with no primitive of this kind (the primitive study's cells, "
                             "lego_min.studies.training.select_episodes); with --n-demos, a subset of their demos")
    parser.add_argument("--n-demos", type=int, default=None,
                        help="train on this many demos, round-robin over the toys in the studies' fixed toy order")
    parser.add_argument("--val-toys-episodes", type=int, default=1,
                        help="trials per validation toy (2: the 96 trials a rung needs before it is called a gain)")
    parser.add_argument("--demonstrator", type=Path, default=None,
                        help="a folder with <choice>-val-toys/ and <choice>-val-objects/ of `lego-min demonstrator` on "
                             "these trials, e.g. data/demonstrator/rule: what the rung keeps of its demonstrator's lifts")
    parser.add_argument("--val-objects-episodes", type=int, default=8,
                        help="trials per validation object (--objects val-objects, scripts/prepare_val_objects.py); 0 skips")
    args = parser.parse_args(argv)
    if args.execute_steps > args.chunk:
        raise SystemExit(f"--execute-steps {args.execute_steps} exceeds --chunk {args.chunk}: a policy executes at most "
                         "the actions it predicts")

    sys.path.insert(0, str(REPO))
    from lego_min.pipeline import ORACLE, Run
    import lego_min.experiments  # noqa: F401  (registers the rejected hand-pose action modes, --action-mode tcp)
    from lego_min.policy import PolicyConfig, TrainConfig, train
    from lego_min.policy.evaluation import VALIDATION_EVERYDAY, VALIDATION_OBJECTS, EvalConfig, evaluate

    run = Run(args.run.name, args.run.resolve())
    source = None
    if args.demos is not None:
        if args.pooling != ORACLE:
            raise SystemExit("--demos trains the oracle only (the cameras' features need a feature cache: --features)")
        from lego_min.experiments.dagger import TrajectoryStates
        from lego_min.policy.oracle import OracleFeatures
        from lego_min.sim.recording import read_json

        # the oracle reads only states and actions: straight from the recorded env states, no rendering needed
        source = OracleFeatures(TrajectoryStates(args.demos.resolve()), octaves=args.oracle_octaves)
        cache, val_cache = None, None
        n_frames = sum(r["length"] for r in read_json(args.demos.resolve() / "index.json"))
        if args.dagger:  # demos + DAgger rounds: windows of a DAgger episode start at its first expert step
            extra = [OracleFeatures(TrajectoryStates(d.resolve()), octaves=args.oracle_octaves) for d in args.dagger]
            source, n_frames = _with_dagger(source, n_frames, extra, args.dagger)
    elif args.features is not None:  # a cache made outside the pipeline (e.g. other demos, the run's encoder)
        from lego_min.policy.data import open_feature_cache

        cache, val_cache = args.features.resolve(), args.val_features.resolve() if args.val_features else None
        source = open_feature_cache(cache)
        n_frames = _frames_of_cache(cache, source)
        if args.dagger:  # demos + DAgger rounds, encoded by the same encoder: DAgger windows start at the first expert step
            extra = [open_feature_cache(d.resolve() / "features" / cache.name) for d in args.dagger]
            for d, extra_cache in zip(args.dagger, extra):
                if extra_cache.missing_episodes():
                    raise SystemExit(f"{extra_cache.path} lacks episodes of {d}: run `lego-min features` on it to the end")
            source, n_frames = _with_dagger(source, n_frames, extra, args.dagger)
    elif args.dagger:
        raise SystemExit("--dagger needs --demos (the oracle) or --features (a camera policy's cache)")
    else:
        features = run.outputs("features")
        if "val_caches" not in features:
            raise SystemExit(f"{run.root} has no validation feature caches: run the pipeline with a profile that "
                             "collects validation demos (course) up to --until features")
        cache_of = lambda caches: caches[args.pooling] if args.pooling in caches else next(iter(caches.values()))  # noqa: E731
        cache, val_cache = Path(cache_of(features["caches"])), Path(cache_of(features["val_caches"]))
        n_frames = run.outputs("demos")["n_frames"]
    folder = run.root / "ladder" / args.name
    episodes_file = None
    if args.without is not None or args.n_demos is not None:
        if args.features is not None or args.demos is not None or args.dagger or args.episodes_every != 1:
            raise SystemExit("--without / --n-demos choose episodes of the run's own demos and feature cache: "
                             "drop --features, --demos, --dagger and --episodes-every")
        episodes_file, n_frames = _study_subset(run, args.without, args.n_demos, folder)
    steps = max(1, math.ceil(args.epochs * n_frames / args.episodes_every / args.batch_size))
    t0 = time.perf_counter()
    checkpoint = folder / "policy" / "checkpoints" / "last"
    finished = (checkpoint / "config.json").exists() and json.loads((checkpoint / "config.json").read_text()).get("step") == steps
    if not finished:
        # resume from the newest saved step; a run killed before its first save starts over
        saved = any((p / "model.safetensors").exists() for p in (folder / "policy" / "checkpoints").glob("[0-9]*"))
        checkpoint = train(
            TrainConfig(
                features=cache, out=folder / "policy", preset=args.preset, oracle=args.pooling == ORACLE,
                policy=PolicyConfig(history=args.history, chunk=args.chunk, dropout=args.dropout), steps=steps,
                action_mode=args.action_mode, seed=args.seed,
                batch_size=args.batch_size, lr=args.lr, history_noise=args.history_noise, state_noise=args.state_noise, episodes_every=args.episodes_every, oracle_octaves=args.oracle_octaves, num_threads=args.threads, val_features=val_cache,
                eval_every=max(1, steps // 20), save_every=2000, resume=saved, overwrite=not saved,
                progress=False, episodes=episodes_file,
            ),
            source=source,
        )
    train_s = time.perf_counter() - t0
    log = [row for row in _read_log(folder / "policy" / "log.csv")]
    info = evaluate(
        EvalConfig(checkpoint=checkpoint, objects=(VALIDATION_OBJECTS,), episodes_per_object=args.val_toys_episodes,
                   execute_steps=args.execute_steps, max_steps=args.max_steps, workers=args.workers,
                   threads_per_worker=max(1, args.threads // args.workers),
                   out=folder / ("eval-val" if args.val_toys_episodes == 1 else f"eval-val-x{args.val_toys_episodes}"),
                   record_per_object=0, binarize_gripper=not args.raw_gripper)
    )
    agg = info["aggregated"]
    objects_info = None
    if args.val_objects_episodes:
        objects_info = evaluate(
            EvalConfig(checkpoint=checkpoint, objects=(VALIDATION_EVERYDAY,), episodes_per_object=args.val_objects_episodes,
                       execute_steps=args.execute_steps, max_steps=args.max_steps, workers=args.workers,
                       threads_per_worker=max(1, args.threads // args.workers), out=folder / "eval-val-objects",
                       record_per_object=0, binarize_gripper=not args.raw_gripper)
        )
    result = {
        "rung": args.name,
        "finished_at": time.strftime("%Y-%m-%d %H:%M:%S"),
        "note": args.note,
        "command": "python benchmarks/ladder.py " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])),
        "settings": {"pooling": args.pooling, "history": args.history, "chunk": args.chunk, "epochs": args.epochs, "steps": steps,
                     "preset": args.preset, "batch_size": args.batch_size, "lr": args.lr, "dropout": args.dropout,
                     "history_noise": args.history_noise, "state_noise": args.state_noise, "oracle_octaves": args.oracle_octaves if args.pooling == ORACLE else None,
                     "execute_steps": args.execute_steps, "max_steps": args.max_steps, "n_train_frames": n_frames,
                     "binarize_gripper": not args.raw_gripper, "episodes_every": args.episodes_every,
                     "action_mode": args.action_mode, "seed": args.seed, "without": args.without,
                     "n_demos": args.n_demos,
                     "dagger": [str(d) for d in args.dagger]},
        "train_l1_final": _last(log, "loss"),
        "val_l1_final": _last(log, "val_loss"),
        "val_l1_best": min((float(r["val_loss"]) for r in log if r.get("val_loss")), default=None),
        "val_toys": {"pc_success": agg["pc_success"], "ci_low": agg["ci_low"], "ci_high": agg["ci_high"],
                     "n_trials": len(info["per_episode"]), "n_success": sum(e["success"] for e in info["per_episode"])},
        "val_objects": None if objects_info is None else {
            "pc_success": objects_info["aggregated"]["pc_success"], "ci_low": objects_info["aggregated"]["ci_low"],
            "ci_high": objects_info["aggregated"]["ci_high"], "n_trials": len(objects_info["per_episode"]),
            "n_success": sum(e["success"] for e in objects_info["per_episode"]),
            "per_trial_success": {f'{e["object_id"]}#{e["episode_ix"]}': e["success"] for e in objects_info["per_episode"]}},
        "how_trials_ended": closing_summary(info["per_episode"]),
        "success_rule": info["protocol"]["success"],
        "seconds": {"train_and_setup": round(train_s, 1), "eval": round(agg.get("eval_s") or 0.0, 1)},
        "per_trial_success": {f'{e["object_id"]}#{e["episode_ix"]}' if args.val_toys_episodes > 1 else e["object_id"]:
                              e["success"] for e in info["per_episode"]},
        "demonstrator": None if args.demonstrator is None else _kept(args.demonstrator, info, objects_info),
    }
    out = REPO / "results" / "ladder" / f"{args.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps({k: result[k] for k in ("rung", "train_l1_final", "val_l1_final", "val_toys", "how_trials_ended")}, indent=1))
    if objects_info is not None:
        print(json.dumps({k: v for k, v in result["val_objects"].items() if k != "per_trial_success"}))
    return 0


def _kept(demonstrator: Path, info: dict, objects_info: dict | None) -> dict:
    """What the rung keeps of its demonstrator's lifts on the same trials (lego_min.policy.evaluation.demonstrator)."""
    from lego_min.policy.evaluation.demonstrator import INFO_FILE, successes, summarize

    out = {}
    for name, evaluation in (("val_toys", info), ("val_objects", objects_info)):
        path = Path(f"{demonstrator}-{name.replace('_', '-')}") / INFO_FILE
        if evaluation is None or not path.exists():
            continue
        trials = json.loads(path.read_text())["trials"]
        policy = successes(evaluation["per_episode"])
        if {(t["object_id"], int(t["episode_ix"])) for t in trials} != set(policy):
            raise SystemExit(f"{path} is not over this rung's {name} trials: run `lego-min demonstrator` with the same "
                             "--objects and --episodes-per-object")
        out[name] = {"file": str(path), **summarize(trials, policy)["summary"]}
    return out


def _study_subset(run, without: str | None, n_demos: int | None, folder: Path) -> tuple[Path, int]:
    """(a JSON file of the episodes a study cell with these settings trains on, their frames): the same subset
    `lego-min study` would take from this run (lego_min.studies.training.select_episodes)."""
    from lego_min.studies.training import Cell, Collection, select_episodes

    collection = Collection(run.root)
    episodes = select_episodes(collection.demos.records, collection.toys,
                               Cell("ladder", without=without, n_demos=n_demos))
    records = {int(r["episode_id"]): r for r in collection.demos.records}
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "episodes.json"
    path.write_text(json.dumps(episodes))
    print(f"training on {len(episodes)} demos of {len({records[e]['toy_id'] for e in episodes})} toys", flush=True)
    return path, sum(int(records[e]["length"]) for e in episodes)


def _frames_of_cache(cache: Path, source) -> int:
    """Training frames of a feature cache: its episodes' lengths from the demo dataset's index.json (two folders
    up), without loading the features; loaded only for a cache made outside a dataset folder."""
    index = cache.parent.parent / "index.json"
    if index.exists():
        lengths = {str(r["episode_id"]): r["length"] for r in json.loads(index.read_text())}
        if all(str(e) in lengths for e in source.episode_ids):
            return sum(lengths[str(e)] for e in source.episode_ids)
    return sum(len(source.load_episode(e)["state"]) for e in source.episode_ids)


def _with_dagger(source, n_frames: int, extra: list, dagger_dirs: list[Path]):
    """(the demos' source joined with the DAgger rounds' sources, the training windows counted): a DAgger
    episode contributes the steps from its first expert step on."""
    from lego_min.experiments.dagger import DaggerSource, labelled_from
    from lego_min.sim.recording import read_json

    labels = [labelled_from(d.resolve()) for d in dagger_dirs]
    for d, label in zip(dagger_dirs, labels):  # the episodes' lengths are in the index: nothing is loaded twice
        n_frames += sum(r["length"] - label[str(r["episode_id"])] for r in read_json(d.resolve() / "index.json"))
    return DaggerSource([source, *extra], [{}, *labels]), n_frames


def _read_log(path: Path) -> list[dict]:
    import csv

    if not path.exists():
        return []
    with path.open() as handle:
        return list(csv.DictReader(handle))


def _last(rows: list[dict], key: str) -> float | None:
    values = [float(r[key]) for r in rows if r.get(key) not in ("", None)]
    return values[-1] if values else None


if __name__ == "__main__":
    raise SystemExit(main())
