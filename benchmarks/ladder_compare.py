"""Two rungs of the ladder compared trial by trial on the validation toys (one trial per toy, same placements).

    python benchmarks/ladder_compare.py results/ladder/oracle-c16-dart.json results/ladder/oracle-c16-best.json
    python benchmarks/ladder_compare.py --objects A.json B.json   # the validation objects' trials instead

Each argument is a rung file (results/ladder/<name>.json) or an eval_info.json of the validation toys (e.g.
results/course/eval-val/detpool/eval_info.json). Prints A - B in points with a 95 % bootstrap interval over
the paired trials, and the discordant counts (A only, B only) of McNemar's test. Rung files keep one outcome
per toy (no placement), so this pairs by toy and resamples trials, as lego_min.policy.stats.paired_difference
does for eval_info files with one trial per object.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def trial_successes(path: Path, objects: bool = False) -> dict[str, bool]:
    """Per-trial outcomes of a rung file or eval_info.json; `objects`: the rung's validation-object trials."""
    data = json.loads(Path(path).read_text())
    if objects:
        if not (data.get("val_objects") or {}).get("per_trial_success"):
            raise SystemExit(f"{path} holds no validation-object trials (a rung run with --val-objects-episodes 0 or before them)")
        return {k: bool(v) for k, v in data["val_objects"]["per_trial_success"].items()}
    if "per_trial_success" in data:
        return {k: bool(v) for k, v in data["per_trial_success"].items()}
    return {str(e["object_id"]): bool(e["success"]) for e in data["per_episode"]}


def paired(a: dict[str, bool], b: dict[str, bool], n_resamples: int = 10000, seed: int = 0) -> dict:
    keys = sorted(a.keys() & b.keys())
    if not keys:
        raise SystemExit("the two files share no trial: compare rungs evaluated on the same validation toys")
    diff = np.array([float(a[k]) - float(b[k]) for k in keys])
    boot = diff[np.random.default_rng(seed).integers(0, len(diff), size=(n_resamples, len(diff)))].mean(axis=1)
    low, high = np.percentile(boot, [2.5, 97.5])
    return {"n_trials": len(keys), "difference_points": round(100 * diff.mean(), 1),
            "ci_low": round(100 * low, 1), "ci_high": round(100 * high, 1),
            "a_only": int((diff > 0).sum()), "b_only": int((diff < 0).sum()),
            "both": int(sum(a[k] and b[k] for k in keys))}


def label(path: Path) -> str:
    """A rung's name, or the pooling folder of an eval_info.json (e.g. eval-val/detpool)."""
    path = Path(path)
    return path.stem if path.stem != "eval_info" else f"{path.parent.parent.name}/{path.parent.name}"


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    objects = "--objects" in args
    args = [a for a in args if a != "--objects"]
    if len(args) != 2:
        raise SystemExit(__doc__)
    result = paired(trial_successes(Path(args[0]), objects), trial_successes(Path(args[1]), objects))
    print(f"{label(args[0])} - {label(args[1])}: {result['difference_points']:+.1f} points "
          f"(95 % CI {result['ci_low']:+.1f} to {result['ci_high']:+.1f}, {result['n_trials']} paired trials; "
          f"A only {result['a_only']}, B only {result['b_only']}, both {result['both']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
