"""DAgger rounds on chapter 5's ladder (issue 20, §3): collect labels where the policy goes, retrain, re-measure.

    python benchmarks/dagger.py --run data/runs/course --base oracle-tiny-course --name oracle-tiny-dagger \\
        --rounds 2 --rollouts 250 --takeovers 2 -- --pooling oracle --preset tiny --epochs 10 --val-objects-episodes 4

    python benchmarks/dagger.py --run data/runs/course --base detpool-c16-base --name detpool-c16-dagger \\
        --rounds 1 --rollouts 96 --encoder data/runs/course-slow/encoder -- --pooling detpool --epochs 10 \\
        --val-objects-episodes 4 --features data/runs/course/demos/features/detpool-350603c9a554dc97 \\
        --val-features data/runs/course/val-demos/features/detpool-350603c9a554dc97

    python benchmarks/dagger.py --run data/runs/course --base oracle-tiny-course --name oracle-tiny-dagger-near \
        --expert near --rounds 1 --rollouts 250 -- --pooling oracle --preset tiny --epochs 10 --val-objects-episodes 4

    python benchmarks/dagger.py --run data/runs/course --base oracle-tiny-course --name oracle-tiny-dagger-closehere \
        --expert near --close-here --first-round 2 --prior oracle-tiny-dagger-near --rounds 2 --rollouts 250 -- \
        --pooling oracle --preset tiny --epochs 10 --val-objects-episodes 4 --history 16

Round r runs the policy of round r-1 (round 0: the ladder rung `--base`, already trained under --run) on the
demos' toys at new placements, lets the planner take over at a few of the states it reached
(lego_min.experiments.dagger), and trains a new policy from scratch on the demos plus every round's DAgger data
so far (the aggregate, as DAgger prescribes), with the ladder's settings after `--`. Each round is a ladder rung
(`benchmarks/ladder.py`: results/ladder/<name>-r<r>.json, both validation sets) plus the round's collection
statistics (results/ladder/<name>-r<r>.dagger.json). A camera policy's round is rendered and encoded with the
encoder of its features (`--encoder`, the same as the demos' cache: `lego-min render`, `lego-min features`)
before training. Everything resumes: rerun the same command.
Paired comparisons: `python benchmarks/ladder_compare.py results/ladder/<base>.json results/ladder/<name>-r1.json`.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(0, str(REPO))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ours, ladder_args = (argv[: argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    parser = argparse.ArgumentParser(description="DAgger rounds with the planner as the expert (ladder rungs)")
    parser.add_argument("--run", type=Path, required=True, help="the pipeline run folder of --base")
    parser.add_argument("--demos", type=Path, default=None, help="the demos the base rung trained on (default: RUN/demos)")
    parser.add_argument("--base", required=True, help="the ladder rung of round 0 (RUN/ladder/BASE/policy/checkpoints/last)")
    parser.add_argument("--name", required=True, help="rounds are the rungs NAME-r1, NAME-r2, ...")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--rollouts", type=int, default=250, help="policy rollouts per round (one per toy, cycling)")
    parser.add_argument("--takeovers", type=int, default=2, help="expert takeovers per rollout")
    parser.add_argument("--expert", default="demo", choices=("demo", "near"),
                        help="how the planner takes over: as a demo (best grasp, 8 cm pre-grasp) or from where the hand is "
                             "(the nearest good grasp, no backing off; DaggerConfig.expert)")
    parser.add_argument("--approach-only", action="store_true",
                        help="take over only at steps drawn from the approach, never at the step before the policy closed "
                             "(DaggerConfig.takeover_at_close=False)")
    parser.add_argument("--close-here", action="store_true",
                        help="at the step before the policy closed, label 'close here' where closing there lifts, the "
                             "planner's grasp otherwise (DaggerConfig.close_here)")
    parser.add_argument("--first-round", type=int, default=1,
                        help="start at this round: rounds before it are NAME-r1.. already trained, or --prior's")
    parser.add_argument("--prior", default=None,
                        help="with --first-round R: the rounds 1..R-1 are those of this other DAgger name (its data and its "
                             "round R-1 policy), so one round can be redone with other settings")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--encoder", type=Path, default=None,
                        help="a camera policy's encoder (the one its --features cache was made with): each round is encoded with it")
    args = parser.parse_args(ours)
    pooling = ladder_args[ladder_args.index("--pooling") + 1] if "--pooling" in ladder_args else "detpool"
    oracle = pooling == "oracle"
    if not oracle and (args.encoder is None or "--features" not in ladder_args):
        raise SystemExit(f"a {pooling} policy's rounds are encoded like its demos: pass --encoder ENCODER and, after `--`, "
                         "--features DEMO_CACHE (made with that encoder)")

    import ladder
    from lego_min.experiments.dagger import DaggerConfig, collect_dagger

    run = args.run.resolve()
    demos = (args.demos or run / "demos").resolve()
    checkpoint = run / "ladder" / args.base / "policy" / "checkpoints" / "last"
    prior = args.prior or args.name
    rounds_data = [run / "dagger" / prior / f"round{r}" for r in range(1, args.first_round)]
    if args.first_round > 1:
        checkpoint = run / "ladder" / f"{prior}-r{args.first_round - 1}" / "policy" / "checkpoints" / "last"
    for path in [*rounds_data, checkpoint]:
        if not path.exists():
            raise SystemExit(f"{path} does not exist: run the earlier rounds first (or check --prior / --first-round)")
    for r in range(args.first_round, args.rounds + 1):
        t0 = time.perf_counter()
        data = collect_dagger(DaggerConfig(checkpoint=checkpoint, demos=demos, out=run / "dagger" / args.name / f"round{r}",
                                           rollouts=args.rollouts, takeovers=args.takeovers, seed=r, workers=args.workers,
                                           expert=args.expert, takeover_at_close=not args.approach_only,
                                           close_here=args.close_here))
        rounds_data.append(data)
        if not oracle:  # the camera policy trains on features: render the round's episodes and encode them
            from lego_min.sim.replay import render_observations
            from lego_min.vision.features import build_feature_cache

            cache = Path(ladder_args[ladder_args.index("--features") + 1])
            spec = json.loads((cache / "meta.json").read_text())["spec"]
            render_observations(data, image_size=spec["image_size"], cameras=spec["cameras"], workers=args.workers, progress=False)
            built = build_feature_cache(data, args.encoder, pooling, cameras=spec["cameras"], image_size=spec["image_size"],
                                        patch_threshold=spec["patch_threshold"], progress=False)
            if built.path.name != cache.name:
                raise SystemExit(f"{args.encoder} encodes to {built.path.name}, the demos' cache is {cache.name}: "
                                 "pass the encoder the demos' features were made with")
        stats = json.loads((data / "stats.json").read_text())
        command = "python benchmarks/dagger.py " + " ".join(shlex.quote(a) for a in argv)
        out = REPO / "results" / "ladder" / f"{args.name}-r{r}.dagger.json"
        seconds, rollout_seconds = time.perf_counter() - t0, stats.pop("seconds_this_run")
        recorded = json.loads(out.read_text()) if out.exists() else {}
        if recorded.get("command") == command and recorded.get("round") == r:  # a resumed round: its earlier runs' time counts
            seconds += recorded.get("collect_seconds", 0.0)
            rollout_seconds += recorded.get("rollout_seconds", recorded.get("seconds_this_run", 0.0))
        stats.update(round=r, policy=str(checkpoint), rollout_seconds=round(rollout_seconds, 1),
                     collect_seconds=round(seconds, 1), command=command)
        out.write_text(json.dumps(stats, indent=1))
        print(json.dumps(stats))
        rung = f"{args.name}-r{r}"
        ladder.main([*ladder_args, "--run", str(run), *(["--demos", str(demos)] if oracle else []), "--name", rung,
                     *[a for d in rounds_data for a in ("--dagger", str(d))],
                     "--note", f"issue 20 §3: DAgger round {r} of {args.base} ({args.rollouts} rollouts x {args.takeovers} takeovers per round, "
                               f"expert {args.expert!r}{', approach-only takeovers' if args.approach_only else ''}"
                               f"{', close here where that lifts' if args.close_here else ''}"
                               f"{f', rounds 1-{args.first_round - 1} from {prior}' if args.first_round > 1 else ''}, "
                               f"trained on the demos and rounds 1-{r})"])
        checkpoint = run / "ladder" / rung / "policy" / "checkpoints" / "last"
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
