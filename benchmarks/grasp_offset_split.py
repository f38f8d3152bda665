"""Which validation toys each rung grasps, split by how far the toy's own demo grasps from its centre of mass.

    python benchmarks/grasp_offset_split.py --offsets results/ladder/demo_close_offsets_val_best.json \
        --rungs results/ladder/oracle-c16-best-binary-gripper.eval_info.json results/ladder/oracle-c16-best-anchored.json ...

A demo of a compact toy closes on its centre of mass; a demo of a long or branched composite closes on one of
its parts, centimetres away. The oracle's input (centre of mass, box extents, footprint axis) cannot say
which part: if the oracle succeeds on the compact toys and fails on the others, its ceiling is set by what its
eight numbers leave out, not by the policy. `--offsets` is `python benchmarks/demo_offsets.py` on the
validation demos; each rung file is a ladder result (`per_trial_success`) or an eval_info.json.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def successes(path: Path) -> dict[str, bool]:
    data = json.loads(path.read_text())
    if "per_trial_success" in data:
        return data["per_trial_success"]
    return {e["object_id"]: bool(e["success"]) for e in data["per_episode"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--offsets", type=Path, required=True, help="demo_offsets JSON of the validation demos")
    parser.add_argument("--rungs", type=Path, nargs="+", required=True)
    parser.add_argument("--near-cm", type=float, default=3.0, help="a demo closing within this of the centre of mass is 'near'")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)

    demos = json.loads(args.offsets.read_text())["demos"]
    offset_cm = {f"toy:{d['toy_id']}": 100 * math.hypot(*d["close_offset_m"][:2]) for d in demos if d.get("close_offset_m")}
    near = sorted(k for k, v in offset_cm.items() if v < args.near_cm)
    far = sorted(k for k, v in offset_cm.items() if v >= args.near_cm)
    rows = {}
    for path in args.rungs:
        trials = successes(path)
        name = f"{path.parent.parent.name}/{path.parent.name}" if path.stem == "eval_info" else path.stem.replace(".eval_info", "")
        rows[name] = {
            "near": sum(trials.get(k, False) for k in near), "far": sum(trials.get(k, False) for k in far),
            "all": sum(trials.values()), "n_trials": len(trials),
        }
    result = {
        "command": "python benchmarks/grasp_offset_split.py --offsets " + str(args.offsets) + " --rungs "
                   + " ".join(str(p) for p in args.rungs),
        "near_cm": args.near_cm, "n_near": len(near), "n_far": len(far),
        "demo_offset_cm": {k: round(v, 2) for k, v in sorted(offset_cm.items())},
        "successes": rows,
    }
    print(f"{len(near)} toys whose demo closes within {args.near_cm:g} cm of the centre of mass, {len(far)} beyond")
    for name, row in rows.items():
        print(f"  {name:44s} near {row['near']:2d}/{len(near)}   far {row['far']:2d}/{len(far)}   all {row['all']}/{row['n_trials']}")
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
