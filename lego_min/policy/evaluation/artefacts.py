"""What an evaluation leaves behind: eval_info.json (lerobot-eval's per_episode / aggregated), the markdown
table, one video per recorded episode, and a highlights video with its filmstrip."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

import lego_min.policy.stats as stats
from lego_min.policy.evaluation.protocol import VALIDATION_OBJECTS, EvalConfig
from lego_min.sim.embodiment import PANDA, Embodiment  # imports no simulator
from lego_min.sim.success import SUCCESS_RULE  # imports no simulator

INFO_FILE = "eval_info.json"
TABLE_FILE = "eval_table.md"
HIGHLIGHTS_FILE = "highlights.mp4"
FILMSTRIP_FILE = "filmstrip.png"
# Per-episode diagnostics beside lerobot-eval's fields (see rollout.GraspTrace)
DIAGNOSTIC_FIELDS = ("min_tcp_distance_m", "max_lift_m", "close_step", "close_offset_m", "diverged",
                     "outcome", "grasp_center", "cloud_points")  # the last three: the depth-grasp baseline's


def write_video(folder: Path, task: dict, success: bool, frames: list[np.ndarray]) -> str:
    import imageio.v2 as imageio

    folder.mkdir(parents=True, exist_ok=True)
    name = f"ep{task['episode_ix']:04d}_{task['object_id'].replace(':', '_')}_p{task['placement']:02d}_{'success' if success else 'fail'}.mp4"
    imageio.mimwrite(folder / name, frames, fps=10, macro_block_size=1)
    return str(Path("videos") / name)


def build_info(episodes: list[dict], cfg: EvalConfig, fingerprint: dict, eval_s: float, n_run: int,
               body: Embodiment = PANDA) -> dict:
    """eval_info.json: lerobot-eval's per_episode / aggregated, plus per_object, config and seeds; `body` is the
    embodiment the policy was trained on and evaluated with."""
    per_episode = [
        {
            "episode_ix": e["episode_ix"],
            "object_id": e["object_id"],
            "placement": e["placement"],
            "placement_pose": e.get("placement_pose"),
            "sum_reward": e.get("sum_reward"),
            "max_reward": e.get("max_reward"),
            "success": bool(e["success"]),
            "seed": e["seed"],
            "grid_seed": e["grid_seed"],
            "steps": e["steps"],
            "time_s": e.get("time_s"),
            **{k: e[k] for k in DIAGNOSTIC_FIELDS if k in e},
        }
        for e in episodes
    ]
    aggregated = stats.aggregate(per_episode, seed=cfg.seed) if per_episode else {"pc_success": None}
    total_steps = sum(e["steps"] for e in episodes)
    split = {k: sum(e.get(k, 0.0) for e in episodes) for k in ("env_s", "encoder_s", "policy_s")}
    outcomes = [e["outcome"] for e in episodes if "outcome" in e]
    if outcomes:  # a scripted policy says how each trial ended (the depth-grasp baseline: the demos' reasons)
        aggregated["outcomes"] = {k: outcomes.count(k) for k in sorted(set(outcomes))}
    aggregated.update(
        {
            "eval_s": eval_s,
            "eval_ep_s": eval_s / n_run if n_run else None,
            "step_ms": {k.removesuffix("_s"): 1000 * v / max(1, total_steps) for k, v in split.items()},
        }
    )
    return {
        "per_episode": per_episode,
        "aggregated": aggregated,
        "per_object": stats.per_object_summary(per_episode) if per_episode else {},
        "config": config_dict(cfg),
        "fingerprint": fingerprint,
        "protocol": {
            "grid": "4x4, x and y in {-0.075, -0.025, 0.025, 0.075} m, yaw from grid_seed",
            "embodiment": body.name,
            "success": SUCCESS_RULE + ", before max_steps"
            + ("" if not body.contact_links else "; held = the object touches the thumb and a finger"),
            "placements": "validation toys: toy k's first trial at cell GRID_ORDER[k % 16] (staggered)"
            if VALIDATION_OBJECTS in cfg.objects else "each object walks the grid in GRID_ORDER from cell 0",
            "close_offset": "object's centre of mass minus the TCP (world frame, m) at the first closing command",
            "execute_steps": cfg.execute_steps,
            "gripper_command": "binarised to its sign (+1 open, -1 closed)" if cfg.binarize_gripper and body.binary_closing
            else "as the policy regressed it",
            "max_steps": cfg.max_steps,
            "per_object_ci": "Wilson score, 95%",
            "mean_ci": aggregated.get("ci_method"),
            "mean_ci_alternatives": [aggregated.get("ci_bootstrap_method"), "stratified normal approximation"],
        },
        "seeds": {"base": cfg.seed, "episodes": [e["seed"] for e in per_episode]},
    }


def config_dict(cfg: EvalConfig) -> dict:
    return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()}


def markdown_table(info: dict) -> str:
    """Per-object success with Wilson intervals, and the mean over objects with its interval."""
    lines = ["| object | success | 95% CI (Wilson) | trials |", "|---|---:|---:|---:|"]
    for object_id, row in info["per_object"].items():
        lines.append(
            f"| {object_id} | {row['pc_success']:.1f}% | {row['ci_low']:.1f} - {row['ci_high']:.1f} | {row['n_episodes']} |"
        )
    agg = info["aggregated"]
    if agg.get("pc_success") is not None:
        lines.append(
            f"| **mean over objects** | **{agg['pc_success']:.1f}%** | {agg['ci_low']:.1f} - {agg['ci_high']:.1f} (Wilson, all trials) "
            f"| {agg['n_episodes']} |"
        )
    return "\n".join(lines) + "\n"


def write_highlights(out: Path, episodes: list[dict], per_outcome: int = 2, strip_frames: int = 6) -> str | None:
    """highlights.mp4: up to `per_outcome` successful then failed episode videos, one after the other;
    filmstrip.png: the same episodes as rows of `strip_frames` frames (markdown shows images, not videos)."""
    import imageio.v2 as imageio

    chosen = [e for e in episodes if e.get("video") and e["success"]][:per_outcome]
    chosen += [e for e in episodes if e.get("video") and not e["success"]][:per_outcome]
    frames, rows = [], []
    for episode in chosen:
        path = out / episode["video"]
        if not path.exists():
            continue
        clip = list(imageio.mimread(path, memtest=False))
        frames += clip + [np.zeros_like(clip[0])] * 3  # a short black gap between episodes
        picks = np.linspace(0, len(clip) - 1, strip_frames).round().astype(int)
        row = np.concatenate([clip[i] for i in picks], axis=1)
        row[:4, :, :] = (0, 200, 0) if episode["success"] else (200, 0, 0)  # green bar: success, red: failure
        rows.append(row)
    if not frames:
        return None
    imageio.mimwrite(out / HIGHLIGHTS_FILE, frames, fps=10, macro_block_size=1)
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    imageio.imwrite(out / FILMSTRIP_FILE, np.concatenate(rows, axis=0))
    return HIGHLIGHTS_FILE
