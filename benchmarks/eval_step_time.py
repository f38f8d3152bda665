"""Where an evaluation's time goes, and whether two evaluations of one checkpoint gave the same trials.

Reads two `lego-min eval` output folders (their `episodes.jsonl`: each trial's outcome and its time split into the
env's physics and rendering, the encoder and the policy) and writes the time per control step of each part, the
time per trial, and whether every trial ended the same (success, steps, closing step and offset):

    python benchmarks/eval_step_time.py --before DIR_A --after DIR_B --out results/speed/eval-predict-per-chunk.json

Issue 21 used it for "predict only when a new chunk starts" (commit aaa2a7f): DIR_A from a worktree of main with
that commit's change to `lego_min/policy/evaluation/rollout.py` reverted, DIR_B from main, the same command in both
(`lego-min eval --checkpoint checkpoints/course-detpool --objects val-toys --episodes-per-object 1 --max-steps 160
--workers 2 --record-per-object 0 --out DIR`), one after the other on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

PARTS = ("env_s", "encoder_s", "policy_s", "time_s")
SAME = ("success", "steps", "close_step", "close_offset_m")


def read_trials(folder: Path) -> dict:
    path = folder / "episodes.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path} not found: pass the output folder of a finished `lego-min eval`")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {row["episode_ix"]: row for row in rows}


def per_step(trials: dict) -> dict:
    steps = sum(row["steps"] for row in trials.values())
    out = {f"{part[:-2]}_ms_per_step": round(1000 * sum(row[part] for row in trials.values()) / steps, 2) for part in PARTS}
    out.update(trials=len(trials), steps=steps, successes=sum(bool(row["success"]) for row in trials.values()),
               seconds_per_trial=round(sum(row["time_s"] for row in trials.values()) / len(trials), 2))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, required=True)
    parser.add_argument("--after", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--note", default="", help="what differs between the two runs (kept in the output)")
    args = parser.parse_args(argv)
    before, after = read_trials(args.before), read_trials(args.after)
    if set(before) != set(after):
        raise SystemExit("the two evaluations ran different trials: compare runs of the same command")
    differing = [ix for ix in before if any(before[ix].get(key) != after[ix].get(key) for key in SAME)]
    result = {"note": args.note, "before": per_step(before), "after": per_step(after),
              "same_trials": not differing, "differing_trials": differing}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
