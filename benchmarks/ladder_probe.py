"""Rung 2 of the ladder: does a pooled feature still say where the object is? A linear probe, in cm.

    python benchmarks/ladder_probe.py --run data/runs/course

Ridge regression from the two cameras' cached features (concatenated) to the object's x, y (its centre of
mass, from the recorded env states), fitted on the training demos and scored on the validation toys' demos,
never on ycb16. Two moments of each demo: its first frame (the arm at rest, out of the way) and the frame of
the first closing command (the hand over the object, where mean pooling also sees the arm). The floor is
the error of always guessing the training mean.

Writes results/ladder/probe.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def object_xy(dataset_dir: Path, episode_id, frame: int, geometry_cache: dict, objects: dict) -> np.ndarray:
    from lego_min.policy.oracle import raw_pose_matrix
    from lego_min.sim.objects import ObjectSpec, object_geometry
    from lego_min.sim.recording import read_trajectory

    pose = read_trajectory(dataset_dir, int(episode_id))["env_states"]["actors"]["target"][frame]
    key = json.dumps(objects[int(episode_id)], sort_keys=True)
    if key not in geometry_cache:
        geometry_cache[key] = np.asarray(object_geometry(ObjectSpec.from_dict(objects[int(episode_id)])).center_mass)
    matrix = raw_pose_matrix(pose)
    return (matrix[:3, :3] @ geometry_cache[key] + matrix[:3, 3])[:2]


def probe_samples(cache_dir: Path, moment: str) -> tuple[np.ndarray, np.ndarray]:
    from lego_min.sim.recording import read_json
    from lego_min.vision import FeatureCache

    cache = FeatureCache(cache_dir)
    dataset_dir = Path(cache_dir).parent.parent
    objects = {int(r["episode_id"]): r["env_kwargs"]["obj"] for r in read_json(dataset_dir / "trajectories.json")["episodes"]}
    geometry: dict = {}
    features, targets = [], []
    for episode_id in cache.episode_ids:
        episode = cache.load_episode(episode_id)
        closing = np.flatnonzero(episode["action"][:, -1] < 0)
        frame = 0 if moment == "rest" else int(closing[0]) if len(closing) else len(episode["action"]) - 1
        features.append(np.asarray(episode["features"][frame], dtype=np.float64).reshape(-1))
        targets.append(object_xy(dataset_dir, episode_id, frame, geometry, objects))
    return np.stack(features), np.stack(targets)


def ridge_error_cm(train_x, train_y, test_x, test_y, alpha: float) -> dict:
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6
    a, b = (train_x - mean) / std, (test_x - mean) / std
    y_mean = train_y.mean(0)
    weights = np.linalg.solve(a.T @ a + alpha * np.eye(a.shape[1]), a.T @ (train_y - y_mean))
    errors = np.linalg.norm(b @ weights + y_mean - test_y, axis=1) * 100
    return {"median_cm": round(float(np.median(errors)), 2), "p90_cm": round(float(np.percentile(errors, 90)), 2)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="linear probe of object position from the cached features")
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--alpha", type=float, default=10.0, help="ridge penalty on standardised features")
    parser.add_argument("--out", type=Path, default=REPO / "results" / "ladder" / "probe.json")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from lego_min.pipeline import Run

    run = Run(args.run.name, args.run.resolve())
    features = run.outputs("features")
    result = {"command": "python benchmarks/ladder_probe.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "alpha": args.alpha, "train": "training demos", "test": "validation toys' demos", "poolings": {}}
    for pooling, cache in features["caches"].items():
        if pooling not in features.get("val_caches", {}) or pooling in ("oracle", "attn"):
            continue
        rows = {}
        for moment in ("rest", "closing"):
            train_x, train_y = probe_samples(Path(cache), moment)
            test_x, test_y = probe_samples(Path(features["val_caches"][pooling]), moment)
            rows[moment] = ridge_error_cm(train_x, train_y, test_x, test_y, args.alpha)
            guess = np.linalg.norm(test_y - train_y.mean(0), axis=1) * 100
            rows[moment]["always_the_mean_median_cm"] = round(float(np.median(guess)), 2)
            rows[moment]["n_train"], rows[moment]["n_test"] = len(train_x), len(test_x)
        result["poolings"][pooling] = rows
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(json.dumps(result["poolings"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
