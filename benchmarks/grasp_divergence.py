"""How far does a demo's chosen grasp move when nothing the cameras see has changed? (issue 39 §2)

A cloned policy can only keep a grasp that is a function of what it sees. For each toy (the paper's 250, every
`--every`-th), in its most probable resting pose, this asks a grasp choice for its first candidate:

- between generator seeds (the issue's target: median <= 0.5 cm, mean <= 1 cm on every class): the toy centred, yaw 0, the choice made with `--seeds` generator seeds. The mean
  distance between the chosen centres over all pairs of seeds (cm) and the mean angle between their closing
  axes (degrees, modulo pi: the jaw is symmetric);
- between placements: the toy turned to `--yaws` yaws (seed 0), the same spread of the choices taken back into
  the toy's own frame (right for a toy that looks different turned) and relative to the toy's position in the
  world (right for a symmetric one: a ring's wall nearest the robot), and the smaller of the two per toy;

and reports median, mean and worst over the toys of each class: the number of primitives, with and without a
ring. Choices: `best` (the collection's argmax over sampled candidates), `canonical` (its closing-axis bonus)
and `rule` (lego_min.sim.grasp_rule: computed candidates, a deterministic cost).

    python benchmarks/grasp_divergence.py --choices best rule --out results/labels/grasp-divergence.json

No simulator: the resting poses come from the collision mesh (lego_min.sim.objects.stable_poses).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing


def choose(choice: str, mesh, com, seed: int):
    """The grasp a choice puts first, or None where it has no candidate."""
    from lego_min.sim.demos import ordered_candidates

    ordered = ordered_candidates(choice, mesh, com, rng=np.random.default_rng(seed), seed=seed)
    return ordered[0] if ordered else None


def _spread(centers: list[np.ndarray], closings: list[np.ndarray]) -> tuple[float, float]:
    """Mean pairwise centre distance (cm) and closing-axis angle (degrees, mod pi) of a set of choices."""
    pairs = list(itertools.combinations(range(len(centers)), 2))
    if not pairs:
        return 0.0, 0.0
    distance = [np.linalg.norm(centers[i] - centers[j]) * 100 for i, j in pairs]
    angle = [np.degrees(np.arccos(np.clip(abs(np.dot(closings[i], closings[j])), 0.0, 1.0))) for i, j in pairs]
    return float(np.mean(distance)), float(np.mean(angle))


def toy_divergence(toy, choice: str, seeds: int, yaws: int) -> dict:
    from lego_min.sim.objects import ObjectSpec, object_geometry, stable_poses

    spec = ObjectSpec.toy(toy)
    geometry = object_geometry(spec)
    rest = stable_poses(spec)[0][0]
    row = {"toy_id": toy.toy_id, "n_primitives": toy.n_primitives,
           "ring": any(p.kind == "ring" for p in toy.primitives)}

    def posed(yaw: float) -> tuple:
        turn = np.eye(4)
        turn[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        world = turn @ rest
        mesh = geometry.mesh.copy()
        mesh.apply_transform(world)
        return mesh, world[:3, :3] @ geometry.center_mass + world[:3, 3], world

    mesh, com, _ = posed(0.0)
    by_seed = [g for g in (choose(choice, mesh, com, s) for s in range(seeds)) if g is not None]
    row["seed_cm"], row["seed_deg"] = _spread([g.center for g in by_seed], [g.closing for g in by_seed])
    toy_frame, world_frame = ([], []), ([], [])
    for k in range(yaws):
        mesh, com, world = posed(2 * np.pi * k / yaws)
        grasp = choose(choice, mesh, com, 0)
        if grasp is not None:
            toy_frame[0].append(world[:3, :3].T @ (grasp.center - world[:3, 3]))
            toy_frame[1].append(world[:3, :3].T @ grasp.closing)
            world_frame[0].append(grasp.center - world[:3, 3])
            world_frame[1].append(grasp.closing)
    row["turned_toy_cm"], row["turned_toy_deg"] = _spread(*toy_frame)
    row["turned_world_cm"], row["turned_world_deg"] = _spread(*world_frame)
    # a symmetric toy looks the same turned: a choice fixed in the world (the ring's wall nearest the robot) is
    # as predictable as one fixed in the toy. The smaller of the two is what a policy cannot read off the image.
    row["turned_cm"] = min(row["turned_toy_cm"], row["turned_world_cm"])
    row["com_offset_cm"] = float(np.linalg.norm((by_seed[0].center - posed(0.0)[1])[:2]) * 100) if by_seed else None
    row["no_candidate"] = len(by_seed) < seeds
    return row


def _summary(rows: list[dict]) -> dict:
    out = {"toys": len(rows)}
    for key in ("seed_cm", "seed_deg", "turned_cm", "turned_toy_cm", "turned_world_cm", "com_offset_cm"):
        values = np.array([r[key] for r in rows if r[key] is not None])
        if len(values):
            out[key] = {"median": round(float(np.median(values)), 3), "mean": round(float(values.mean()), 3),
                        "worst": round(float(values.max()), 3)}
    out["no_candidate"] = sum(r["no_candidate"] for r in rows)
    return out


def classes(rows: list[dict]) -> dict:
    """Summaries per class: all toys, with and without a ring, and by number of primitives."""
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        groups["all"].append(r)
        groups["ring" if r["ring"] else "no ring"].append(r)
        groups[f"{r['n_primitives']} primitives"].append(r)
    return {name: _summary(group) for name, group in sorted(groups.items())}


def main(argv: list[str] | None = None) -> None:
    from lego_min.toys import paper_toy_set

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--choices", nargs="+", default=["best", "rule"])
    parser.add_argument("--every", type=int, default=5, help="every n-th of the paper's 250 toys (5: 50 toys)")
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--yaws", type=int, default=6)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    toys = paper_toy_set()[:: args.every]
    result = {"command": "python benchmarks/grasp_divergence.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "toys": [t.toy_id for t in toys], "seeds": args.seeds, "yaws": args.yaws, "choices": {}}
    for choice in args.choices:
        t0 = time.perf_counter()
        rows = [toy_divergence(toy, choice, args.seeds, args.yaws) for toy in toys]
        result["choices"][choice] = {"seconds": round(time.perf_counter() - t0, 1), "classes": classes(rows), "toys": rows}
        print(choice, json.dumps(result["choices"][choice]["classes"]["ring"]),
              json.dumps(result["choices"][choice]["classes"]["no ring"]), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print("->", args.out)


if __name__ == "__main__":
    main()
