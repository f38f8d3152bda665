"""The two numbers the TCP rungs of chapter 5 rest on, measured on a run's validation demos.

    python benchmarks/tcp_checks.py --run data/runs/course-best --out results/ladder/tcp-checks-course-best.json

1. Round trip: every 8 steps of each validation demo, the next 16 joint targets -> their hand poses
   (`joints_to_tcp`) -> joints again by inverse kinematics from the measured joints (`tcp_to_joints`, what the
   runner does). The largest joint difference per chunk, and the time per chunk.
2. The anchor probes of the tcp-anchored rungs (`ladder/<rung>/policy/checkpoints/last`, its `anchor_probe`):
   the object's x, y error on the validation demos' first frames, in cm.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a pipeline run folder with validation features")
    parser.add_argument("--rungs", nargs="*", default=["oracle-c16-best-anchored", "detpool-c16-best-anchored"])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from lego_min.pipeline import Run
    from lego_min.experiments.anchor import AnchoredCodec, first_frame_features, object_positions
    from lego_min.policy.checkpoint import read_config
    from lego_min.policy.oracle import OracleFeatures
    from lego_min.policy.hand_poses import joints_to_tcp, tcp_to_joints
    from lego_min.vision import FeatureCache

    run = Run(args.run.name, args.run.resolve())
    val_caches = run.outputs("features")["val_caches"]
    val = FeatureCache(next(iter(val_caches.values())))
    worst, t0, n_chunks = [], time.perf_counter(), 0
    for episode_id in val.episode_ids:
        episode = val.load_episode(episode_id)
        tcp = joints_to_tcp(episode["action"])
        for t in range(0, len(tcp), 8):
            back = tcp_to_joints(tcp[t:t + 16], episode["state"][t][:7])
            worst.append(float(np.abs(back[:, :7] - episode["action"][t:t + 16, :7]).max()))
            n_chunks += 1
    result = {
        "command": "python benchmarks/tcp_checks.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "round_trip": {"n_demos": len(val.episode_ids), "n_chunks": n_chunks,
                       "max_joint_difference_rad": {"median": round(float(np.median(worst)), 5),
                                                    "p99": round(float(np.percentile(worst, 99)), 5),
                                                    "max": round(float(np.max(worst)), 5)},
                       "ms_per_chunk": round(1000 * (time.perf_counter() - t0) / n_chunks, 2)},
        "anchor_probe_val_cm": {},
    }
    for rung in args.rungs:
        checkpoint = run.root / "ladder" / rung / "policy" / "checkpoints" / "last"
        config = read_config(checkpoint)
        pooling = config["features"]["pooling"]
        source = OracleFeatures(FeatureCache(val_caches["detpool"]), octaves=config["features"].get("oracle_octaves", 6)) \
            if pooling == "oracle" else FeatureCache(val_caches[pooling])
        ids = list(source.episode_ids)
        estimate = AnchoredCodec.from_config(config).probe.predict(first_frame_features(source, ids))
        truth = object_positions(source, ids)
        error = np.linalg.norm(estimate[:, :2] - np.stack([truth[e] for e in ids])[:, :2], axis=1)
        result["anchor_probe_val_cm"][rung] = {"median": round(float(np.median(error) * 100), 2),
                                               "p90": round(float(np.percentile(error, 90) * 100), 2)}
    args.out.write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
