"""How hard should the hand's drives push? The side cage and the tilted pinch at several torque limits (issue 23 §2).

ManiSkill's floating Inspire hand drives its six finger joints with a stiffness of 1000 N m/rad up to 20 N m,
on finger links of 3-8 g. Closed on an object, a finger then pushes with hundreds of newtons, and the solver
throws the object (and often the hand) metres away. This runs `hand_grasp_families.py`'s side cage and
tilted pinch on its four primitives with the drives capped at each limit, and writes one JSON with the
successes, the holds and the throws per limit; `lego_min.sim.embodiment.INSPIRE_LEFT.drive_force_limit` is
chosen from it.

    python benchmarks/hand_finger_force.py --out results/hand/finger-force.json   # ~8 min
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCHMARKS))
import hand_grasp_families  # noqa: E402

LIMITS = {"side-cage": (20.0, 2.0, 1.0, 0.5, 0.2, 0.1, 0.05), "tilted-pinch": (20.0, 0.2, 0.1)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    rows, t0 = [], time.perf_counter()
    with tempfile.TemporaryDirectory() as scratch:
        for family, limits in LIMITS.items():
            for limit in limits:
                out = Path(scratch) / f"{family}-{limit}.json"
                hand_grasp_families.main(["--family", family, "--finger-force-limit", str(limit), "--out", str(out)])
                result = json.loads(out.read_text())
                rows.append({"family": family, "finger_force_limit_nm": limit, "trials": result["trials"],
                             "skipped": result["skipped"], "successes": result["successes"],
                             "held_when_closed": sum(o["held_when_closed"] for o in result["by_object"].values()),
                             "flung": sum(o["flung"] for o in result["by_object"].values()),
                             "by_object": result["by_object"], "seconds": result["seconds"]})
    summary = {"command": "python benchmarks/hand_finger_force.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "what": "successes per drive torque limit (N m; ManiSkill's: 20), four primitives x 2 placements per "
                       "setting; 'flung': the object thrown above 1 m", "rows": rows,
               "seconds": round(time.perf_counter() - t0, 1)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=1) + "\n")
    for row in rows:
        print(f"{row['family']:13s} {row['finger_force_limit_nm']:5g} N m: {row['successes']:3d} of {row['trials']} "
              f"(held {row['held_when_closed']}, flung {row['flung']}, skipped {row['skipped']})")


if __name__ == "__main__":
    main()
