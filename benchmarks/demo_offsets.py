"""Where the demonstrations close the gripper: the baseline for the evaluation's closing offset.

The evaluation logs, per trial, the object's centre of mass minus the TCP when the policy first commands the
gripper closed (`lego_min.policy.evaluation.rollout.GraspTrace`). A perfect imitator would match the demos, so the same
number measured on the demos says how far from the centre of mass a *good* grasp closes (a composite toy is
often grasped by one part, away from its centre). Measured by setting the simulator to the recorded state
just after the first closing action (as the evaluation does) and reading the TCP and the object's centre.

    python benchmarks/demo_offsets.py DATASET_DIR [--limit N]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def demo_close_offsets(dataset_dir: Path, limit: int | None = None) -> list[dict]:
    """[{episode_id, toy_id, close_step, close_offset_m}] for the demos of a collected dataset."""
    from lego_min.sim import recording
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.observation import first_env_numpy

    meta, records = recording.load_trajectories(Path(dataset_dir))
    episode_ids = sorted(records)[:limit]
    env, rows = None, []
    try:
        for episode_id in episode_ids:
            record = records[episode_id]
            spec = ObjectSpec.from_dict(record["env_kwargs"]["obj"])
            if env is None:
                env = make_env(spec, SceneConfig(cameras=()), obs_mode="state")
            env.reset(seed=0, options={"object": spec})
            data = recording.read_trajectory(dataset_dir, episode_id)
            closing = np.flatnonzero(np.asarray(data["actions"])[:, -1] < 0)
            if not len(closing):
                continue
            step = int(closing[0])
            base = env.unwrapped
            base.set_state_dict(recording.state_at(data["env_states"], step + 1))  # after the first closing action
            offset = first_env_numpy(base._object_com()).astype(float) - first_env_numpy(base.agent.tcp.pose.p).astype(float)
            rows.append({"episode_id": episode_id, "toy_id": record.get("toy_id"), "close_step": step + 1,
                         "close_offset_m": offset.round(4).tolist()})
    finally:
        if env is not None:
            env.close()
    return rows


def summarize(rows: list[dict]) -> dict:
    """Medians of the horizontal and vertical closing offsets (cm), as the report's table gives them."""
    offsets = np.array([r["close_offset_m"] for r in rows]).reshape(-1, 3)
    return {
        "n_demos": len(rows),
        "horizontal_median_cm": round(100 * float(np.median(np.linalg.norm(offsets[:, :2], axis=1))), 2),
        "horizontal_p90_cm": round(100 * float(np.percentile(np.linalg.norm(offsets[:, :2], axis=1), 90)), 2),
        "vertical_median_cm": round(100 * float(np.median(offsets[:, 2])), 2),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--limit", type=int, default=None, help="only the first N demos")
    parser.add_argument("--out", type=Path, default=None, help="write the rows and the summary as JSON here")
    args = parser.parse_args(argv)
    rows = demo_close_offsets(args.dataset, args.limit)
    summary = summarize(rows)
    print(json.dumps(summary, indent=2))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"summary": summary, "demos": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
