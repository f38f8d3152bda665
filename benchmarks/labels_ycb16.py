"""Issue 39's test-set table: each policy on ycb16 (256 trials) beside its demonstrator on the same trials, DetPool
against mean pooling paired, and how much two training seeds share (results/labels/README.md §5).

    python benchmarks/labels_ycb16.py --out results/labels/ycb16.json \
        --policy shipped=checkpoints/course-detpool/eval_info.json:data/demonstrator/best-ycb16 \
        --policy detpool-anchored-s0=data/runs/course-rule/ladder/detpool-rule-maskanchor-s0/eval-ycb16:data/demonstrator/rule-ycb16 \
        ... --pair detpool-anchored-s0,mean-anchored-s0 --seeds detpool-anchored-s0,detpool-anchored-s1

A policy is NAME=EVAL:DEMONSTRATOR, EVAL an eval_info.json or the folder holding it, DEMONSTRATOR a `lego-min
demonstrator` folder over the same trials or its demonstrator_info.json (a committed one: results/labels/). Measured
once, for the final choice: ycb16 is the test set. The same table serves a validation set (any objects: the
trials are paired by object and index).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing


def read_eval(path: Path) -> dict:
    path = path / "eval_info.json" if path.is_dir() else path
    return json.loads(path.read_text())


def main(argv: list[str] | None = None) -> None:
    from lego_min.policy.evaluation.demonstrator import INFO_FILE, successes, summarize
    from lego_min.policy.stats import paired_difference, wilson_interval
    from lego_min.report import ENDINGS, ending_counts

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", action="append", required=True, help="NAME=EVAL:DEMONSTRATOR")
    parser.add_argument("--pair", action="append", default=[], help="A,B: A minus B on the same trials")
    parser.add_argument("--seeds", action="append", default=[], help="A,B: two seeds of one recipe, their shared successes")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    policies, rows = {}, []
    for spec in args.policy:
        name, _, paths = spec.partition("=")
        evaluation, _, demonstrator = paths.partition(":")
        episodes = read_eval(Path(evaluation))["per_episode"]
        policies[name] = episodes
        demonstrator_file = Path(demonstrator) / INFO_FILE if Path(demonstrator).is_dir() else Path(demonstrator)
        trials = json.loads(demonstrator_file.read_text())["trials"]
        summary = {k: v for k, v in summarize(trials, successes(episodes))["summary"].items() if k != "first_failures"}
        low, high = wilson_interval(summary["policy"], summary["trials"])
        rows.append({"name": name, "eval": evaluation, "demonstrator": demonstrator, **summary,
                     "pc_success": round(100 * summary["policy"] / summary["trials"], 1),
                     "ci": [round(100 * low, 1), round(100 * high, 1)],
                     # how each trial ended, the policy's and its demonstrator's (lego_min.report.ending)
                     "endings": ending_counts(episodes), "demonstrator_endings": ending_counts(trials)})
    pairs = []
    for spec in args.pair:
        a, b = spec.split(",")
        d = paired_difference(policies[a], policies[b])
        pairs.append({"a": a, "b": b, **{k: round(v, 1) if isinstance(v, float) else v for k, v in d.items()}})
    lotteries = []
    for spec in args.seeds:
        a, b = spec.split(",")
        sa = {(e["object_id"], e["episode_ix"]) for e in policies[a] if e["success"]}
        sb = {(e["object_id"], e["episode_ix"]) for e in policies[b] if e["success"]}
        lotteries.append({"a": a, "b": b, "a_successes": len(sa), "b_successes": len(sb), "shared": len(sa & sb),
                          "shared_of_smaller": round(len(sa & sb) / max(1, min(len(sa), len(sb))), 3)})
    command = "python benchmarks/labels_ycb16.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": command, "rows": rows, "pairs": pairs, "seeds": lotteries}, indent=1) + "\n")
    print("| policy | success | 95 % CI | demonstrator lifts (1 execution) | kept | share kept | policy alone |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['name']} | {r['policy']}/{r['trials']} ({r['pc_success']} %) | {r['ci'][0]}-{r['ci'][1]} | "
              f"{r['demonstrator_first']} | {r['kept']} | {100 * (r['kept_share'] or 0):.0f} % | {r['policy_only']} |")
    print("\n| trials ended | " + " | ".join(ENDINGS) + " |\n|---|" + "---:|" * len(ENDINGS))
    for r in rows:
        print(f"| {r['name']} | " + " | ".join(str(r["endings"][k]) for k in ENDINGS) + " |")
    for path, r in {Path(spec.partition("=")[2].partition(":")[2]).name: r
                    for spec, r in zip(args.policy, rows)}.items():  # each demonstrator once, at its first execution
        print(f"| demonstrator {path} | " + " | ".join(str(r["demonstrator_endings"][k]) for k in ENDINGS) + " |")
    for p in pairs:
        print(f"{p['a']} - {p['b']}: {p['diff']:+.1f} points (95 % CI {p['ci_low']:+.1f} to {p['ci_high']:+.1f}; "
              f"{p['a_only']} trials only {p['a']}, {p['b_only']} only {p['b']})")
    for s in lotteries:
        print(f"{s['a']} and {s['b']}: {s['a_successes']} and {s['b_successes']} successes, {s['shared']} shared "
              f"({100 * s['shared_of_smaller']:.0f} % of the smaller)")


if __name__ == "__main__":
    main()
