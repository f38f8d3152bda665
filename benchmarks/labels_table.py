"""Issue 39's rungs side by side: each policy beside its demonstrator on the same validation trials, paired with a
baseline (results/labels/README.md §4).

    python benchmarks/labels_table.py --baseline data/evals/shipped --out results/labels/rungs.json \
        data/runs/course-rule/ladder/detpool-rule-s0 data/runs/course-rule/ladder/detpool-rule-s1 ...

Each folder holds a policy's evaluations on the validation toys (2 placements each: eval-val-x2/) and the
validation objects (8 each: eval-val-objects/), as `benchmarks/ladder.py --val-toys-episodes 2` leaves them; the
baseline is the prefix of two `lego-min eval` folders (<prefix>-val-toys-x2, <prefix>-val-objects-x8). The
demonstrator files are `lego-min demonstrator` outputs over the same trials. Paired differences are
lego_min.policy.stats.paired_difference (bootstrap over the paired trials, stratified by object).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

SETS = {"val_toys": ("eval-val-x2", "-val-toys-x2"), "val_objects": ("eval-val-objects", "-val-objects-x8")}


def episodes(folder: Path) -> list[dict]:
    return json.loads((folder / "eval_info.json").read_text())["per_episode"]


def main(argv: list[str] | None = None) -> None:
    from lego_min.policy.evaluation.demonstrator import successes, summarize
    from lego_min.policy.stats import paired_difference

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("rungs", nargs="+", type=Path)
    parser.add_argument("--baseline", type=Path, required=True)
    parser.add_argument("--baseline-demonstrator", default="best", help="the baseline's grasp choice")
    parser.add_argument("--demonstrator", default="rule", help="the rungs' grasp choice")
    parser.add_argument("--demonstrators", type=Path, default=Path("data/demonstrator"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    def row(name: str, evals: dict[str, list[dict]], choice: str, base: dict[str, list[dict]] | None) -> dict:
        out = {"policy": name, "demonstrator": choice}
        for key, runs in evals.items():
            trials = json.loads((args.demonstrators / f"{choice}-{key.replace('_', '-')}" / "demonstrator_info.json")
                                .read_text())["trials"]
            entry = {k: v for k, v in summarize(trials, successes(runs))["summary"].items() if k != "first_failures"}
            if base is not None:
                d = paired_difference(runs, base[key])
                entry["minus_baseline"] = {k: round(v, 1) if isinstance(v, float) else v for k, v in d.items()}
            out[key] = entry
        return out

    base = {key: episodes(Path(f"{args.baseline}{suffix}")) for key, (_, suffix) in SETS.items()}
    rows = [row(str(args.baseline), base, args.baseline_demonstrator, None)]
    for folder in args.rungs:
        rows.append(row(folder.name, {key: episodes(folder / sub) for key, (sub, _) in SETS.items()}, args.demonstrator, base))
    command = "python benchmarks/labels_table.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": command, "rows": rows}, indent=1) + "\n")
    print("| policy | demonstrator | val toys: policy / demonstrator, kept | objects: policy / demonstrator, kept | "
          "toys - baseline (95 % CI) | objects - baseline (95 % CI) |")
    print("|---|---|---:|---:|---:|---:|")
    for r in rows:
        cells = []
        for key in SETS:
            s = r[key]
            cells.append(f"{s['policy']}/{s['trials']} / {s['demonstrator_first']}, {s['kept']} ({100 * (s['kept_share'] or 0):.0f} %)")
        diffs = [f"{r[k]['minus_baseline']['diff']:+.1f} ({r[k]['minus_baseline']['ci_low']:+.1f} to "
                 f"{r[k]['minus_baseline']['ci_high']:+.1f})" if "minus_baseline" in r[k] else "-" for k in SETS]
        print(f"| {r['policy']} | {r['demonstrator']} | " + " | ".join(cells + diffs) + " |")


if __name__ == "__main__":
    main()
