"""The pipeline's report: one markdown file with the sizes, where the time went, the paper's table beside ours,
per-object results, paired comparisons and figures (all paths relative to the report)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import lego_min.policy.stats as stats

from lego_min.paper import PAPER_DEMOS, PAPER_SIM_TABLE, POOLING_NAMES


def load_results(run, validation: bool = False) -> dict[str, dict]:
    """{pooling: eval_info} of a pipeline Run (on the evaluation objects, or on the validation toys)."""
    infos = run.val_eval_infos() if validation else run.eval_infos()
    return {p: json.loads(path.read_text()) for p, path in infos.items()}


def validation_table(results: dict[str, dict]) -> str:
    """Success on the validation toys per policy (the set every choice is made on)."""
    lines = ["| policy | success | 95% CI | trials |", "|---|---:|---:|---:|"]
    for pooling, info in results.items():
        agg = info["aggregated"]
        lines.append(f"| {POOLING_NAMES[pooling]} | {agg['pc_success']:.1f} | {agg['ci_low']:.1f} - {agg['ci_high']:.1f} "
                     f"| {len(info['per_episode'])} |")
    return "\n".join(lines)


def results_table(results: dict[str, dict], n_demos: int) -> str:
    """Our success per pooling (95% CI) beside the paper's row for every dataset size."""
    head = f"| Method | ours, {n_demos} demos | 95% CI | " + " | ".join(f"paper {d}" for d in PAPER_DEMOS) + " |"
    lines = [head, "|---|---:|---:|" + "---:|" * len(PAPER_DEMOS)]
    if "oracle" in results:  # not in the paper: the ceiling the demos and the policy allow
        agg = results["oracle"]["aggregated"]
        lines.append(f"| Oracle (true object state, not deployable) | {agg['pc_success']:.1f} | {agg['ci_low']:.1f} - "
                     f"{agg['ci_high']:.1f} | " + " | ".join("-" for _ in PAPER_DEMOS) + " |")
    for pooling in PAPER_SIM_TABLE:
        paper = " | ".join(f"{v:.2f}" for v in PAPER_SIM_TABLE[pooling])
        agg = results.get(pooling, {}).get("aggregated")
        ours = f"{agg['pc_success']:.1f} | {agg['ci_low']:.1f} - {agg['ci_high']:.1f}" if agg else "not run | -"
        lines.append(f"| Ours - {POOLING_NAMES[pooling]} | {ours} | {paper} |")
    return "\n".join(lines)


def per_object_table(results: dict[str, dict]) -> str:
    """Successes / trials per object and pooling, with the Wilson interval in percent."""
    poolings = list(results)
    objects = list(dict.fromkeys(o for info in results.values() for o in info["per_object"]))
    lines = ["| object | " + " | ".join(POOLING_NAMES[p] for p in poolings) + " |", "|---|" + "---:|" * len(poolings)]
    for obj in objects:
        cells = []
        for p in poolings:
            row = results[p]["per_object"].get(obj)
            cells.append(f"{row['n_success']}/{row['n_episodes']} ({row['ci_low']:.0f}-{row['ci_high']:.0f})" if row else "-")
        lines.append(f"| {obj} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired_table(results: dict[str, dict]) -> str:
    if "detpool" not in results or len(results) < 2:
        return "(needs DetPool and at least one baseline)"
    lines = ["| comparison | difference (points) | 95% CI | DetPool-only | baseline-only | pairs |", "|---|---:|---:|---:|---:|---:|"]
    for p in results:
        if p == "detpool":
            continue
        d = stats.paired_difference(results["detpool"]["per_episode"], results[p]["per_episode"])
        lines.append(
            f"| DetPool - {POOLING_NAMES[p]} | {d['diff']:+.1f} | {d['ci_low']:+.1f} - {d['ci_high']:+.1f} "
            f"| {d['a_only']} | {d['b_only']} | {d['n_pairs']} |"
        )
    return "\n".join(lines)


LIFTED_M = 0.02  # an object that rose this much was held at some point


def trial_endings(episodes: list[dict]) -> dict:
    """How trials ended, from the eval's grasp diagnostics (lego_min.policy.evaluation.rollout.GraspTrace): counts of
    successes and of each kind of failure, and medians (cm) of the closing offset and the closest approach."""
    import numpy as np

    failed = [e for e in episodes if not e["success"]]
    offsets = np.array([e["close_offset_m"] for e in episodes if e["close_offset_m"] is not None]).reshape(-1, 3)
    return {
        "trials": len(episodes),
        "success": len(episodes) - len(failed),
        "lifted_then_lost": sum(e["max_lift_m"] >= LIFTED_M for e in failed),
        "closed_nothing_lifted": sum(e["close_step"] is not None and e["max_lift_m"] < LIFTED_M for e in failed),
        "never_closed": sum(e["close_step"] is None for e in failed),
        "close_offset_horizontal_median_cm": 100 * float(np.median(np.linalg.norm(offsets[:, :2], axis=1))) if len(offsets) else None,
        "close_offset_vertical_median_cm": 100 * float(np.median(offsets[:, 2])) if len(offsets) else None,
        "min_tcp_distance_median_cm": 100 * float(np.median([e["min_tcp_distance_m"] for e in episodes])),
    }


# How a trial ended, in words shared by a learned policy's episode, the depth-grasp baseline's and a demonstrator trial
ENDINGS = ("lifted", "no candidate", "blocked", "never closed", "missed", "slipped")
_REASONS = {"ok": "lifted", "no_grasp": "no candidate", "no_cloud": "no candidate", "missed": "missed",
            "slipped": "slipped"}  # the demos' failure reasons (lego_min.sim.demos); any other is a plan that failed


def ending(trial: dict) -> str:
    """One of ENDINGS: "no candidate" (no grasp on what was seen), "blocked" (no motion plan to any), "never closed"
    (a policy that never commanded the gripper shut), "missed" (closed, nothing lifted), "slipped" (lifted, then
    lost). A demonstrator trial (`lego-min demonstrator`) is read at its first execution, a scripted policy's
    episode by its `outcome`, a learned policy's by its grasp trace."""
    if "outcomes" in trial:
        return _REASONS.get((trial["outcomes"] or ["no_grasp"])[0], "blocked")
    if "outcome" in trial:
        return _REASONS.get(trial["outcome"], "blocked")
    if trial["success"]:
        return "lifted"
    if "close_step" not in trial:
        raise ValueError("the episode has no grasp trace (close_step, max_lift_m): evaluate it with LegoPick-v1")
    if trial["close_step"] is None:
        return "never closed"
    return "slipped" if trial["max_lift_m"] >= LIFTED_M else "missed"


def ending_counts(trials: list[dict]) -> dict[str, int]:
    """How many trials ended each way (every one of ENDINGS, zeros included)."""
    ended = [ending(t) for t in trials]
    return {kind: ended.count(kind) for kind in ENDINGS}


def failure_table(results: dict[str, dict]) -> str:
    """How the trials ended, per pooling (see trial_endings)."""
    lines = [
        "| pooling | trials | success | lifted, then lost | closed, nothing lifted | never closed | "
        "offset at closing, horizontal (median cm) | vertical (median cm, + = object above the TCP) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for pooling, info in results.items():
        episodes = [e for e in info["per_episode"] if "max_lift_m" in e]
        if not episodes:
            continue
        ended = trial_endings(episodes)
        n = ended["trials"]
        horizontal, vertical = ended["close_offset_horizontal_median_cm"], ended["close_offset_vertical_median_cm"]
        share = lambda k: f"{100 * k / n:.0f}%"  # noqa: E731
        lines.append(
            f"| {POOLING_NAMES[pooling]} | {n} | {share(ended['success'])} | {share(ended['lifted_then_lost'])} | "
            f"{share(ended['closed_nothing_lifted'])} | {share(ended['never_closed'])} | "
            f"{'-' if horizontal is None else f'{horizontal:.1f}'} | {'-' if vertical is None else f'{vertical:+.1f}'} |"
        )
    return "\n".join(lines) if len(lines) > 2 else ""


def timing_table(run, steps: tuple[str, ...]) -> str:
    records = [(s, run.record(s)) for s in steps]
    records = [(s, r) for s, r in records if r]
    total = sum(r["seconds"] for _, r in records) or 1.0
    lines = ["| step | seconds | share |", "|---|---:|---:|"]
    lines += [f"| {s} | {r['seconds']:.0f} | {100 * r['seconds'] / total:.0f}% |" for s, r in records]
    lines.append(f"| **total** | **{total:.0f}** ({total / 60:.1f} min) | |")
    return "\n".join(lines)


def plot_poolings(results: dict[str, dict], n_demos: int, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    poolings = [p for p in PAPER_SIM_TABLE if p in results]
    ours = np.array([results[p]["aggregated"]["pc_success"] for p in poolings])
    err = np.array([[o - results[p]["aggregated"]["ci_low"], results[p]["aggregated"]["ci_high"] - o] for p, o in zip(poolings, ours)]).T
    xs = np.arange(len(poolings))
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    ax.bar(xs - 0.2, ours, 0.4, yerr=err, capsize=3, label=f"ours ({n_demos} demos, 95% CI)")
    column = min(range(len(PAPER_DEMOS)), key=lambda i: abs(PAPER_DEMOS[i] - n_demos))
    ax.bar(xs + 0.2, [PAPER_SIM_TABLE[p][column] for p in poolings], 0.4, alpha=0.6, label=f"paper ({PAPER_DEMOS[column]} demos)")
    ax.set_xticks(xs, [POOLING_NAMES[p] for p in poolings])
    ax.set_ylabel("YCB success (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _figure(root: Path, path: Path | str | None, caption: str) -> str:
    if not path or not Path(path).exists():
        return ""
    return f"![{caption}]({os.path.relpath(path, root)})\n*{caption}*\n"


def write_report(run, profile, steps: tuple[str, ...]) -> Path:
    """Write <run>/report.md (and its figures) from the step records and eval_info files; returns its path.
    `steps`: the pipeline's steps in order, for the timing table (passed in: the report does not import the pipeline)."""
    root = Path(run.root)
    results = load_results(run)
    parts = [f"# lego-min pipeline report: profile `{profile.name}`\n", f"{profile.notes}\n"]
    demos = run.record("demos") or {"outputs": {}}
    n_demos = demos["outputs"].get("n_demos", profile.n_demos)
    parts.append("## Sizes\n")
    parts.append(
        f"- toys: {profile.n_toys} ({'the first of the paper set' if profile.toy_subset == 'first' else 'the paper set' if profile.n_toys == 250 else 'a subset with the paper set mix'}), demos per toy: {profile.demos_per_toy} "
        f"({n_demos} demos collected, {demos['outputs'].get('n_frames', '?')} frames"
        + (f"; at least {profile.min_demos}, topped up with extra demos of the graspable toys" if profile.min_demos else "")
        + f"), images {profile.image_size} px\n"
        f"- encoder: {profile.vit_preset}, MAE {profile.mae_steps} steps x batch {profile.mae_batch}"
        + (f", initialised from {profile.encoder_init}" if profile.encoder_init else "") + "\n"
        f"- policy: preset {profile.policy_preset}, C={profile.history}, K={profile.chunk}, "
        f"{(run.record('train') or {'outputs': {}})['outputs'].get('steps', profile.policy_steps)} steps x batch {profile.policy_batch}\n"
        f"- evaluation: {', '.join(profile.eval_objects)}, {profile.episodes_per_object} grid placements each, "
        f"execute {profile.execute_steps} of K={profile.chunk} actions per chunk, time limit {profile.max_steps} steps\n"
    )
    parts.append("## Where the time went\n")
    parts.append(timing_table(run, steps) + "\n")
    if results:
        any_info = next(iter(results.values()))
        split = any_info["aggregated"].get("step_ms", {})
        if split:
            parts.append(
                "Evaluation, per control step (ms, first pooling): "
                + ", ".join(f"{k} {v:.1f}" for k, v in split.items())
                + " (env = physics + rendering of the next observation).\n"
            )
        parts.append("## Zero-shot success on YCB, beside the paper's Table (simulation)\n")
        parts.append(results_table(results, n_demos) + "\n")
        parts.append(
            "Mean over objects of the per-object success; interval: "
            + any_info["aggregated"].get("ci_method", "")
            + ". The paper's numbers are means over 65 YCB objects x 16 trials; ours over "
            + f"{any_info['aggregated']['n_objects']} objects.\n"
        )
        parts.append(_figure(root, plot_poolings(results, n_demos, root / "figures" / "poolings.png"), "success per pooling"))
        parts.append("## Per object (successes/trials, Wilson 95% CI in %)\n")
        parts.append(per_object_table(results) + "\n")
        failures = failure_table(results)
        if failures:
            parts.append("## How the trials ended\n")
            parts.append(
                failures + "\n\nOffsets are the object's centre minus the gripper's TCP when the policy first "
                "commands the gripper closed; a demo closes with the TCP at the grasp point, which for a "
                "composite object need not be its centre.\n"
            )
        parts.append("## DetPool against the baselines, paired by trial\n")
        parts.append(paired_table(results) + "\n")
        videos = [(p, root / "eval" / p / info["highlights_video"]) for p, info in results.items() if info.get("highlights_video")]
        if videos:
            parts.append("## Videos (successes first, then failures; left | right camera)\n")
            for p, v in videos:
                parts.append(f"- {POOLING_NAMES[p]}: [{os.path.relpath(v, root)}]({os.path.relpath(v, root)})\n")
                parts.append(_figure(root, v.parent / "filmstrip.png", f"{POOLING_NAMES[p]}: recorded episodes (green bar: success, red: failure)"))
    else:
        parts.append("No evaluation results yet.\n")
    validation = load_results(run, validation=True)
    if validation:
        parts.append("## Validation toys (never trained on; every design choice is made here)\n")
        parts.append(validation_table(validation) + "\n")
        failures = failure_table(validation)
        if failures:
            parts.append(failures + "\n")
        parts.append(paired_table(validation) + "\n")
    parts.append("## Figures from the earlier steps\n")
    toys = run.record("toys")
    parts.append(_figure(root, root / "toys" / "gallery.png", "the training toys"))
    parts.append(_figure(root, root / "encoder" / "loss.png", "MAE pretraining loss"))
    parts.append(_figure(root, root / "encoder" / "reconstruction.png", "MAE reconstructions"))
    for pooling in profile.poolings:
        parts.append(_figure(root, root / "policies" / pooling / "loss.png", f"policy training loss ({pooling})"))
    if toys is None:
        parts.append("(the toys step has not run)\n")
    path = root / "report.md"
    path.write_text("\n".join(p for p in parts if p))
    return path
