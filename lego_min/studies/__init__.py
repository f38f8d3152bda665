"""Chapter 6's studies: the paper's scaling, ablation and robustness experiments, one command each.

    lego-min study robustness --scale cpu            # lighting, distractors, mask noise: evaluation only
    lego-min study similarity                         # success per ycb16 object against its closest toy
    lego-min study robustness --cells light40 iou60   # a subset of the cells

A study is a list of *cells*; each cell is one setting, evaluated through the usual `lego-min eval` machinery
and written as a small JSON (its settings, success on ycb16 and on the validation toys with Wilson intervals,
every trial's outcome for paired comparisons, its time) under `results/studies/<study>/cells/`. A finished
cell is skipped on the next run and an interrupted one resumes its evaluation, so a kill loses at most the
trial in progress. When every cell is there the study writes its table (markdown, beside the paper's numbers)
and its plot (PNG). `--scale` sets the sizes: `smoke` (tests: one object, a few steps), `cpu` (this machine:
ycb16 at 4 placements a object and the 48 validation toys), `paper` (all 16 placements: for a bigger machine).

Cells are independent: `--workers N` runs N at once, and on a cluster one job per cell works the same way
(`lego-min study NAME --list-cells > cells.txt`, then a Slurm array whose task i runs
`lego-min study NAME --cells $(sed -n ${SLURM_ARRAY_TASK_ID}p cells.txt)`; the README shows it), since a cell reads
only its settings and writes only its own files.

The training studies of the paper (toys x demos, poolings x demos, primitives, complexity, policy size, C and K,
absolute against delta) train a policy per cell on nested subsets of one collection, with chapter 5's recipe
(`lego_min.studies.training`):

    lego-min study toys-demos --scale cpu            # cells of the course collection (runs/course, past features)
    lego-min study c-k --cells c16-k16-d500 c4-k16-d500
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro

from lego_min.errors import UserError
from lego_min.paths import PAPER_POLICY, REPO_ROOT, data_dir
from lego_min.studies.evaluation import evaluate_sets

RESULTS = REPO_ROOT / "results" / "studies"

# The paper's robustness numbers (its appendix tables), 250 demos: what each robustness cell is read against
ROBUSTNESS_CELLS = {
    "baseline": ({}, 56.63),
    "light70": ({"lighting": 0.7}, 56.44),
    "light40": ({"lighting": 0.4}, 55.00),
    "distractor1": ({"distractors": 1}, 50.19),  # the paper: one random distractor object
    "distractor3": ({"distractors": 3}, 46.73),  # the paper: 2-5 YCB objects of clutter
    "iou80": ({"mask_source": "noisy-box:0.8"}, 55.83),
    "iou60": ({"mask_source": "noisy-box:0.6"}, 53.19),
}


@dataclass
class StudyConfig:
    """`lego-min study NAME`."""

    name: tyro.conf.Positional[Literal["robustness", "similarity", "toys-demos", "pooling-demos", "primitives",
                                       "complexity", "policy-size", "c-k", "control", "colour"]]
    """the study: robustness (lighting, distractors, mask noise; evaluation only), similarity (Chamfer distance), or a
    training study (a policy per cell: toys-demos, pooling-demos, primitives, complexity, policy-size, c-k, control,
    colour)"""
    cells: tuple[str, ...] = ()
    """run only these cells (default: all)"""
    scale: Literal["smoke", "cpu", "paper"] = "cpu"
    checkpoint: Path = PAPER_POLICY
    """the policy the evaluation-only studies test (default: the paper's policy, checkpoints/course-detpool-paper,
    which the committed cells measured)"""
    run: Path | None = None
    """training studies: the collection, a pipeline run past its features step (default: runs/course at the cpu
    scale, runs/smoke at smoke, runs/paper at paper)"""
    device: str = "cpu"
    """training studies: torch device for training (cuda on a GPU machine)"""
    eval_info: Path | None = None
    """similarity: the ycb16 evaluation whose per-object success is compared (default: the shipped policy's)"""
    workers: int = 1
    """cells at once (each evaluates with 2 workers when alone, 1 when several run)"""
    list_cells: bool = False
    """print the study's cells at this scale, one a line, and stop (for one cluster job per cell)"""
    out: Path = RESULTS
    """where the study's small results go (committed); the evaluations' own files go under <LEGO_DATA>/studies"""
    work: Path | None = None
    """folder for the evaluations' episodes and videos; default <LEGO_DATA>/studies"""


def robustness_cell(config: StudyConfig, cell: str) -> dict:
    """Evaluate one robustness cell (resuming its evaluation); returns and writes its JSON."""
    settings, paper = ROBUSTNESS_CELLS[cell]
    work = (config.work or data_dir() / "studies") / "robustness" / config.scale / cell
    t0 = time.perf_counter()
    from lego_min.policy.checkpoint import weights_digest

    result = {"study": "robustness", "cell": cell, "scale": config.scale, "settings": settings,
              "checkpoint": checkpoint_label(config.checkpoint), "weights": weights_digest(Path(config.checkpoint)),
              "paper_pc_success_250_demos": paper}
    result.update(evaluate_sets(config.checkpoint, config.scale, work, workers=2 if config.workers == 1 else 1, **settings))
    result["seconds"] = round(time.perf_counter() - t0, 1)
    path = config.out / "robustness" / config.scale / "cells" / f"{cell}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1))
    return result


def checkpoint_label(checkpoint: Path) -> str:
    """The checkpoint a cell was run with, as recorded: relative to the repository when inside it (the shipped
    policy), so committed cells are recognised as done on any clone."""
    resolved = Path(checkpoint).resolve()
    return str(resolved.relative_to(REPO_ROOT)) if resolved.is_relative_to(REPO_ROOT) else str(resolved)


def _finished(path: Path, config: StudyConfig) -> bool:
    if not path.exists():
        return False
    try:
        recorded = json.loads(path.read_text())
    except ValueError:
        return False  # cut by a kill: run the cell again (its evaluation resumes)
    if recorded.get("checkpoint") != checkpoint_label(config.checkpoint):
        return False
    if recorded.get("weights") is None:  # a cell from before the weights were recorded
        return True
    from lego_min.policy.checkpoint import weights_digest

    return recorded["weights"] == weights_digest(Path(config.checkpoint))  # other weights in the same folder: rerun


def run_robustness(config: StudyConfig) -> list[dict]:
    cells = list(config.cells or ROBUSTNESS_CELLS)
    unknown = sorted(set(cells) - set(ROBUSTNESS_CELLS))
    if unknown:
        raise UserError(f"unknown robustness cell(s) {unknown}; the cells are {list(ROBUSTNESS_CELLS)}")
    if not (Path(config.checkpoint) / "config.json").exists():
        raise UserError(f"--checkpoint {config.checkpoint}: no policy checkpoint there (config.json)")
    folder = config.out / "robustness" / config.scale / "cells"
    todo = [c for c in cells if not _finished(folder / f"{c}.json", config)]
    for cell in sorted(set(cells) - set(todo)):
        print(f"robustness/{cell}: done already ({folder / (cell + '.json')})")
    if config.workers > 1 and len(todo) > 1:
        from concurrent.futures import ProcessPoolExecutor

        from lego_min.locks import die_with_parent

        with ProcessPoolExecutor(min(config.workers, len(todo)), initializer=die_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            for cell, _ in zip(todo, pool.map(robustness_cell, [config] * len(todo), todo)):
                print(f"robustness/{cell}: written", flush=True)
    else:
        for cell in todo:
            robustness_cell(config, cell)
            print(f"robustness/{cell}: written", flush=True)
    results = [json.loads(p.read_text()) for c in ROBUSTNESS_CELLS if (p := folder / f"{c}.json").exists()]
    write_robustness_summary(results, folder.parent)
    return results


def write_robustness_summary(results: list[dict], folder: Path) -> None:
    """robustness.md (the cells beside the paper's numbers) and robustness.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["| cell | setting | ycb16 (95 % CI) | validation toys (95 % CI) | paper, 250 demos |", "|---|---|---:|---:|---:|"]
    for r in results:
        val = r.get("val_toys")
        setting = ", ".join(f"{k} {v}" for k, v in r["settings"].items()) or "as trained"
        lines.append(f"| {r['cell']} | {setting} | {r['ycb16']['pc_success']:.1f} ({r['ycb16']['ci_low']:.0f}-"
                     f"{r['ycb16']['ci_high']:.0f}), {r['ycb16']['n_trials']} trials | "
                     + (f"{val['pc_success']:.1f} ({val['ci_low']:.0f}-{val['ci_high']:.0f})" if val else "-")
                     + f" | {r['paper_pc_success_250_demos']:.1f} |")
    (folder / "robustness.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(7, 3.8))
    x = range(len(results))
    ours = [r["ycb16"]["pc_success"] for r in results]
    err = [[o - r["ycb16"]["ci_low"] for o, r in zip(ours, results)], [r["ycb16"]["ci_high"] - o for o, r in zip(ours, results)]]
    ax.errorbar(x, ours, yerr=err, fmt="o", capsize=3, label="ours, ycb16 (95 % CI)")
    ax.plot(x, [r["paper_pc_success_250_demos"] for r in results], "s", color="tab:gray", label="paper, 250 demos")
    ax.set_xticks(list(x), [r["cell"] for r in results], rotation=20)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    ax.set_title("robustness, evaluation only")
    fig.tight_layout()
    fig.savefig(folder / "robustness.png", dpi=120)
    plt.close(fig)


def run_similarity(config: StudyConfig) -> dict:
    from lego_min.sim.objects import ObjectSpec, collision_mesh, ycb16_ids
    from lego_min.studies.similarity import markdown, plot, similarity_table
    from lego_min.toys import toy_set

    source = Path(config.eval_info) if config.eval_info else Path(config.checkpoint) / "eval_info.json"
    if not source.exists():
        raise UserError(f"{source}: no ycb16 evaluation to compare with; pass --eval-info <eval_info.json of a ycb16 run>")
    info = json.loads(source.read_text())
    per_object = info["per_object"]
    ids = [i for i in ycb16_ids() if i in per_object]
    if not ids:
        raise UserError(f"{source} holds no ycb16 object; pass the eval_info.json of a ycb16 evaluation")
    t0 = time.perf_counter()
    objects = {i: collision_mesh(ObjectSpec.ycb(i)) for i in ids}
    toys = {t.toy_id: collision_mesh(ObjectSpec.toy(t)) for t in toy_set(n=250)}  # the course's training toys
    successes = {i: (per_object[i]["n_success"], per_object[i]["n_episodes"]) for i in ids}
    result = similarity_table(objects, toys, successes)
    result.update({"eval_info": str(source), "seconds": round(time.perf_counter() - t0, 1)})
    folder = config.out / "similarity"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "similarity.json").write_text(json.dumps(result, indent=1))
    (folder / "similarity.md").write_text(markdown(result, str(source)))
    plot(result, folder / "similarity.png")
    print(f"similarity: Spearman rho {result['spearman_rho']:.2f} over {len(ids)} objects; wrote {folder}")
    return result


def run(argv: list[str], prog: str) -> int:
    from lego_min.rendering import configure_vulkan

    config = tyro.cli(StudyConfig, args=argv, prog=prog)
    if config.workers < 1:
        raise UserError(f"--workers must be at least 1, got {config.workers}")
    if config.list_cells:
        from lego_min.studies.training import TRAINING_STUDIES, study_cells

        if config.name in TRAINING_STUDIES:
            names = [c.name for c in study_cells(config.name, config.scale)]
        else:
            names = list(ROBUSTNESS_CELLS) if config.name == "robustness" else []
        print("\n".join(names))
        return 0
    configure_vulkan()
    if config.name == "similarity":
        run_similarity(config)
    elif config.name == "robustness":
        run_robustness(config)
    else:
        from lego_min.studies.training import run_training_study

        run_training_study(config.name, config.cells, config.scale, config.run, config.out,
                           config.work or data_dir() / "studies", workers=config.workers, device=config.device)
    return 0
