"""Chapter 6's training studies: each cell trains a policy on part of one collection, or with one training option
changed, and evaluates it as the robustness cells do.

    lego-min study toys-demos --scale cpu             # unique toys x demos, nested subsets of the course demos
    lego-min study primitives --cells all no-sphere   # a subset of a study's cells
    lego-min study c-k --run data/runs/my-collection  # another collection (a pipeline run past its features step)

The collection is a pipeline run that has finished its `features` step (`--run`; by default runs/course at the cpu
scale, runs/paper at the paper scale, runs/smoke at the smoke scale). Its demos, its encoder and its feature caches
are shared by every cell: a cell only chooses episodes and training options, so no cell collects, renders or
encodes anything (but the colour study's, which render the same demos again with the toys in one colour, once per
colour: lego_min.studies.recolour). The subsets are nested: the first n toys of one fixed shuffled order of the collection's toys
(which keeps the collection's mix of kinds and sizes), and of those toys every toy's first demo, then every toy's
second, and so on, so a smaller cell's demos are part of every larger cell's with the same toys.

A cell trains for the collection's profile recipe (the course: the `mini` policy, 10 epochs at batch 64, C = K =
16, absolute joint targets; the paper: 900 epochs at batch 512), with `epochs` counted over the cell's own demos,
then is evaluated on a ycb16 transversal and the 48 validation toys. Its JSON (settings, the subset's size, both
success rates with Wilson intervals, every trial's outcome, the time) lands in results/studies/<study>/<scale>/cells;
its policy, episodes and evaluation under <LEGO_DATA>/studies/policies, in a folder named by what the policy
depends on (`policy_key`): cells of different studies that train the same policy (every study's reference cell)
share it. A finished cell is skipped; a killed one resumes its training from the last checkpoint (every 2,000
steps) and its evaluation from the last finished trial.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego_min.errors import UserError
from lego_min.paper import PAPER_DEMOS, PAPER_SIM_TABLE
from lego_min.paths import data_dir

PRIMITIVE_KINDS = ("cuboid", "sphere", "ring", "cylinder")
EXECUTE_STEPS = 8  # actions executed per chunk in evaluation, as in chapter 5 (EvalConfig.execute_steps)


@dataclass(frozen=True)
class Cell:
    """One cell of a training study: which episodes of the collection, and which training options."""

    name: str
    n_toys: int | None = None  # the first n toys of the collection's fixed shuffled order (None: every toy)
    n_demos: int | None = None  # demos in all, spread round-robin over those toys (None: all their demos)
    without: str | None = None  # leave out every toy that has a primitive of this kind (the primitive ablation)
    n_primitives: int | None = None  # only toys of exactly this many primitives (the complexity ablation)
    pooling: str = "detpool"
    preset: str = "mini"  # the policy transformer's size (lego_min.policy.model.POLICY_PRESETS)
    history: int = 16  # C: the steps of features and joint positions the policy reads
    chunk: int = 16  # K: the actions it predicts
    action_mode: str = "absolute"  # absolute joint targets (the paper's) or "delta"
    color: str | None = None  # every toy in this colour: the collection rendered again (lego_min.studies.recolour)
    # the paper's row for the same setting: ((demos, success % on YCB), ...), from the table named in the study
    paper: tuple[tuple[int, float], ...] = ()

    def settings(self) -> dict:
        """What the cell trains with, as recorded in its JSON (and compared to decide whether it is done)."""
        settings = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("name", "paper")}
        if settings["color"] is None:  # the toys' own colours, as every cell recorded before the colour study
            del settings["color"]
        return settings


def _row(values) -> tuple[tuple[int, float], ...]:
    return tuple(zip(PAPER_DEMOS, values))


# The paper's tables (appendix): primitive ablation, complexity ablation, condition / prediction length, control mode
PAPER_WITHOUT = {"cuboid": (37.88, 56.35, 65.38, 72.12), "sphere": (44.13, 47.31, 61.83, 63.08),
                 "ring": (44.23, 67.5, 68.56, 72.6), "cylinder": (45.29, 57.6, 69.52, 72.31)}
PAPER_WITHOUT_DEMOS = (100, 200, 500, 1000)
PAPER_ONLY_K = {2: (9.04, 32.6, 44.42), 3: (7.31, 15.77, 23.17), 4: (7.69, 12.4, 23.36), 5: (4.32, 10.87, 10.19)}
PAPER_ONLY_K_DEMOS = (25, 125, 250)
PAPER_C_K = {(16, 4): (63.65, 71.92, 63.94, 69.85, 69.42, 70.67), (16, 8): (59.04, 69.90, 68.85, 77.31, 73.27, 78.65),
             (16, 16): PAPER_SIM_TABLE["detpool"], (8, 16): (38.94, 54.71, 57.60, 62.31, 70.00, 71.15),
             (4, 16): (22.12, 30.38, 38.46, 52.07, 52.88, 54.30)}
PAPER_DELTA = (29.71, 30.19, 31.63, 34.90, 36.44, 37.02)
PAPER_RED = (50.1, 66.44, 68.94, 72.6, 75.48, 76.35)  # table "Effect of toy colors": red toys only

# What each study tests, and the paper's finding it is read against (chapter 6 prints these)
STUDY_QUESTIONS = {
    "toys-demos": "unique toys x demos (the paper's scaling figure, left): demos matter more than toys, with "
                  "diminishing returns in toys (the figure gives no numbers in the text)",
    "pooling-demos": "the poolings at two demo counts (the simulation table): DetPool ahead of every other pooling",
    "primitives": "leave one primitive out (table 'Ablation of primitive types'): removing the sphere hurts most",
    "complexity": "only k-primitive toys at an equal demo count (table 'Ablation of toy complexity'): two "
                  "primitives most useful",
    "policy-size": "the policy transformer's width (the scaling figure, right): success grows with size until 86M",
    "c-k": "condition length C and prediction length K (the table of c and k): a short C hurts far more than K",
    "control": "absolute against delta joint targets (table 'control mode'): absolute far ahead",
    "colour": "every toy red against the four colours (table 'Effect of toy colors'): four colours ahead by 1.3 to 6.5 "
              "points, and red toys alone still generalise",
}


def study_cells(study: str, scale: str) -> list[Cell]:
    """The cells of a study at a scale; the first is the reference the others are compared with, pair by pair.

    cpu: nested subsets of the course collection (250 toys x 2 demos, 500 demos); paper: of a 250 x 10 collection
    (2,500 demos, the paper's largest), with the paper's ViT-B policy; smoke: of the smoke run's 2 toys x 1 demo,
    to exercise the machinery.
    """
    if scale not in RECIPES:
        raise UserError(f"unknown scale {scale!r}; the scales are {list(RECIPES)}")
    cells = _cells(study, scale)
    if scale == "paper":  # the paper's policy transformer wherever a cell does not choose the size itself
        cells = [dataclasses.replace(c, preset="vit-b") if study != "policy-size" else c for c in cells]
    return cells


def _cells(study: str, scale: str) -> list[Cell]:
    detpool = PAPER_SIM_TABLE["detpool"]
    if study == "toys-demos":
        # None: every toy of the collection that gave a demo (the course's: 242 of its 250)
        grid = {"smoke": ((None, 2), (1, 1)),
                "cpu": ((None, 500), (None, 250), (125, 250), (125, 120), (60, 120)),
                "paper": ((None, 2500), (None, 1000), (125, 1000), (None, 250), (125, 250), (25, 250))}[scale]
        return [Cell(f"t{t or 'all'}-d{d}", n_toys=t, n_demos=d, paper=_row(detpool) if t is None else ()) for t, d in grid]
    if study == "pooling-demos":
        poolings = ("detpool", "mean") if scale != "paper" else ("detpool", "mean", "cls", "attn")
        demos = {"smoke": (2, 1), "cpu": (500, 250), "paper": (2500, 1000, 250)}[scale]
        return [Cell(f"{p}-d{d}", n_demos=d, pooling=p, paper=_row(PAPER_SIM_TABLE[p])) for d in demos for p in poolings]
    if study == "primitives":
        demos = {"smoke": (1,), "cpu": (200,), "paper": (200, 1000)}[scale]
        kinds = ("sphere",) if scale == "smoke" else PRIMITIVE_KINDS  # the smoke run's two toys are single cuboids
        cells = []
        for d in demos:
            cells.append(Cell(f"all-d{d}", n_demos=d))
            cells += [Cell(f"no-{k}-d{d}", n_demos=d, without=k, paper=tuple(zip(PAPER_WITHOUT_DEMOS, PAPER_WITHOUT[k])))
                      for k in kinds]
        return cells
    if study == "complexity":
        demos, ks = {"smoke": (1, (1,)), "cpu": (50, (1, 2, 3, 4, 5)), "paper": (250, (1, 2, 3, 4, 5))}[scale]
        return [Cell(f"only{k}-d{demos}", n_demos=demos, n_primitives=k,
                     paper=tuple(zip(PAPER_ONLY_K_DEMOS, PAPER_ONLY_K[k])) if k in PAPER_ONLY_K else ()) for k in ks]
    if study == "policy-size":
        presets = {"smoke": ("tiny", "mini"), "cpu": ("mini", "tiny", "small"), "paper": ("vit-b", "vit-s", "small")}[scale]
        demos = {"smoke": 2, "cpu": 500, "paper": 2500}[scale]
        return [Cell(f"{p}-d{demos}", n_demos=demos, preset=p) for p in presets]
    if study == "c-k":
        pairs = ((16, 16), (4, 4)) if scale == "smoke" else ((16, 16), (16, 8), (16, 4), (8, 16), (4, 16))
        demos = {"smoke": 2, "cpu": 500, "paper": 2500}[scale]
        return [Cell(f"c{c}-k{k}-d{demos}", n_demos=demos, history=c, chunk=k, paper=_row(PAPER_C_K.get((c, k), ())))
                for c, k in pairs]
    if study == "control":
        demos = {"smoke": 2, "cpu": 500, "paper": 2500}[scale]
        return [Cell(f"absolute-d{demos}", n_demos=demos, paper=_row(detpool)),
                Cell(f"delta-d{demos}", n_demos=demos, action_mode="delta", paper=_row(PAPER_DELTA))]
    if study == "colour":
        demos = {"smoke": 2, "cpu": 500, "paper": 2500}[scale]
        return [Cell(f"four-d{demos}", n_demos=demos, paper=_row(detpool)),
                Cell(f"red-d{demos}", n_demos=demos, color="red", paper=_row(PAPER_RED))]
    raise UserError(f"unknown training study {study!r}; the training studies are {list(STUDY_QUESTIONS)}")


TRAINING_STUDIES = tuple(STUDY_QUESTIONS)


def toy_order(toy_ids, seed: int = 0) -> list[str]:
    """The collection's toys in one fixed shuffled order: its first n are the n-toy subset, nested in n."""
    ids = sorted(toy_ids)
    return [ids[i] for i in np.random.default_rng(seed).permutation(len(ids))]


def select_episodes(records: list[dict], toys: dict[str, dict], cell: Cell) -> list[int]:
    """The episode ids a cell trains on, from the collection's demo records and its toys (toys.json by toy id)."""
    order = toy_order({r["toy_id"] for r in records})
    if cell.without is not None:
        if cell.without not in PRIMITIVE_KINDS:
            raise UserError(f"cell {cell.name}: without={cell.without!r} is not a primitive kind {PRIMITIVE_KINDS}")
        order = [t for t in order if all(p["kind"] != cell.without for p in toys[t]["primitives"])]
    if cell.n_primitives is not None:
        order = [t for t in order if len(toys[t]["primitives"]) == cell.n_primitives]
    if cell.n_toys is not None:
        if cell.n_toys > len(order):
            raise UserError(f"cell {cell.name}: {cell.n_toys} toys asked, the collection has {len(order)} that fit: "
                            "use a collection with more toys (lego-min pipeline --n-toys N --until features)")
        order = order[: cell.n_toys]
    by_toy: dict[str, list[dict]] = {}
    for r in records:
        by_toy.setdefault(r["toy_id"], []).append(r)
    demos = {t: sorted(by_toy[t], key=lambda r: r["demo_index"]) for t in order}
    picked = [demos[t][rank]["episode_id"] for rank in range(max((len(d) for d in demos.values()), default=0))
              for t in order if rank < len(demos[t])]
    if cell.n_demos is not None:
        if cell.n_demos > len(picked):
            raise UserError(f"cell {cell.name}: {cell.n_demos} demos asked, the collection holds {len(picked)} of the "
                            f"{len(order)} toys the cell keeps: use a collection with more demos per toy "
                            "(lego-min pipeline --demos-per-toy N --until features) or a smaller cell")
        picked = picked[: cell.n_demos]
    if not picked:
        raise UserError(f"cell {cell.name}: no demo of the collection fits it (settings {cell.settings()})")
    return sorted(int(e) for e in picked)


@dataclass(frozen=True)
class Recipe:
    """How long and how a cell trains: the collection profile's recipe."""

    epochs: float | None  # epochs over the cell's own demos (None: a fixed number of steps)
    steps: int
    batch: int
    threads: int
    profile: str


RECIPES = {  # per study scale: the profile whose recipe its cells follow
    "smoke": Recipe(epochs=None, steps=20, batch=16, threads=1, profile="smoke"),
    "cpu": Recipe(epochs=10, steps=0, batch=64, threads=2, profile="course"),
    "paper": Recipe(epochs=900, steps=0, batch=512, threads=8, profile="paper"),
}
DEFAULT_RUNS = {"smoke": "smoke", "cpu": "course", "paper": "paper"}


def collection_label(root: Path) -> str:
    """The collection as a cell records it: relative to the data folder when inside it, so that committed cells
    are recognised on any machine whose collection lies in the same place."""
    resolved, base = Path(root).resolve(), data_dir().resolve()
    return str(resolved.relative_to(base)) if resolved.is_relative_to(base) else str(resolved)


class Collection:
    """A pipeline run past its features step, seen as the material of a training study."""

    def __init__(self, root: Path):
        from lego_min.pipeline import Run, pipeline_until_features
        from lego_min.sim.dataset import DemoDataset

        self.root = Path(root)
        run = Run(self.root.name, self.root)
        if run.record("features") is None:
            raise UserError(f"{self.root} is not a pipeline run past its features step: make it with "
                            f"{pipeline_until_features(self.root)} (or pass --run <a run folder>)")
        self.demos = DemoDataset(run.outputs("demos")["dataset"])
        self.toys = {t["toy_id"]: t for t in json.loads(Path(run.outputs("toys")["toys_json"]).read_text())}
        features = run.outputs("features")
        self.caches, self.val_caches = features["caches"], features.get("val_caches", {})
        self.label = collection_label(self.root)
        # what tells this collection from one rebuilt in the same place (demo collection is not bit-for-bit
        # repeatable): its demos, episode by episode
        demos = sorted((int(r["episode_id"]), r["toy_id"], int(r["length"])) for r in self.demos.records)
        self.demos_digest = hashlib.sha1(json.dumps(demos).encode()).hexdigest()[:12]

    def cache(self, pooling: str) -> Path:
        if pooling not in self.caches:
            raise UserError(f"the collection {self.root} has no {pooling} feature cache (it has {sorted(self.caches)}): "
                            f"`lego-min pipeline --root {self.root} --poolings {' '.join(sorted({*self.caches, pooling}))} "
                            "--until features` adds it (the demos and the encoder are reused)")
        return Path(self.caches[pooling])


def _finished(path: Path, cell: Cell, label: str, scale: str) -> bool:
    """Whether a cell's JSON holds this cell's result on the collection `label` (collection_label) at `scale`."""
    if not path.exists():
        return False
    try:
        recorded = json.loads(path.read_text())
    except ValueError:
        return False  # cut by a kill while it was written: run the cell again (training and evaluation resume)
    return (recorded.get("settings") == cell.settings() and recorded.get("collection") == label
            and recorded.get("scale") == scale)


def train_cell(study: str, cell: Cell, episodes: list[int], collection: Collection, scale: str, work: Path,
               device: str = "cpu", threads: int | None = None) -> tuple[Path, dict]:
    """Train a cell's policy on its `episodes` (resuming a cut run); returns (checkpoint, what it trained on)."""
    from lego_min.policy import PolicyConfig, TrainConfig, train

    recipe = RECIPES[scale]
    records = {int(r["episode_id"]): r for r in collection.demos.records}
    n_frames = sum(int(records[e]["length"]) for e in episodes)
    steps = recipe.steps if recipe.epochs is None else max(1, math.ceil(recipe.epochs * n_frames / recipe.batch))
    data = {"n_demos": len(episodes), "n_toys": len({records[e]["toy_id"] for e in episodes}),
            "n_frames": n_frames, "steps": steps, "batch": recipe.batch, "epochs": recipe.epochs}
    work.mkdir(parents=True, exist_ok=True)
    episodes_file = work / "episodes.json"
    episodes_file.write_text(json.dumps(episodes))
    out, done = work / "policy", work / "trained.json"
    try:
        recorded = json.loads(done.read_text()) if done.exists() else {}
    except ValueError:
        recorded = {}  # cut by a kill while it was written: the training resumes from its last checkpoint
    if recorded.get("data") == data and recorded.get("checkpoint") and Path(recorded["checkpoint"]).exists():
        return Path(recorded["checkpoint"]), {**data, "train_seconds": recorded["train_seconds"]}
    resume = (out / "checkpoints").exists()
    val = collection.val_caches.get(cell.pooling)
    t0 = time.perf_counter()
    checkpoint = train(TrainConfig(
        features=collection.cache(cell.pooling), out=out, preset=cell.preset,
        policy=PolicyConfig(history=cell.history, chunk=cell.chunk), action_mode=cell.action_mode, steps=steps,
        batch_size=recipe.batch, num_threads=threads or recipe.threads, device=device, resume=resume,
        overwrite=not resume, save_every=2000, progress=False, val_features=Path(val) if val else None,
        eval_every=500, episodes=episodes_file,
    ))
    seconds = round(time.perf_counter() - t0, 1)
    done.write_text(json.dumps({"checkpoint": str(checkpoint), "data": data, "train_seconds": seconds}))
    print(f"{study}/{cell.name}: trained on {data['n_demos']} demos of {data['n_toys']} toys, {steps} steps, {seconds:.0f} s",
          flush=True)
    return Path(checkpoint), {**data, "train_seconds": seconds}


def policy_key(cell: Cell, episodes: list[int], collection: Collection, scale: str) -> str:
    """What a cell's policy depends on, hashed: the same episodes of the same collection with the same training
    options give the same policy, so cells of different studies that coincide (every study's reference: 500
    demos, C = K = 16, mini, absolute) train and evaluate it once. The collection counts by its demos and its
    feature cache (whose name carries the encoder's digest), so a collection rebuilt in the same folder trains
    its own policies instead of reusing those of the one it replaced."""
    options = {k: v for k, v in cell.settings().items() if k in ("pooling", "preset", "history", "chunk", "action_mode", "color")}
    text = json.dumps({"collection": collection.label, "demos": collection.demos_digest,
                       "cache": collection.cache(cell.pooling).name, "scale": scale,
                       "recipe": dataclasses.asdict(RECIPES[scale]), "episodes": episodes, **options}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def training_cell(study: str, cell: Cell, root: Path, scale: str, out: Path, work: Path, workers: int = 1,
                  device: str = "cpu") -> dict:
    """Train and evaluate one cell; returns and writes its JSON."""
    from lego_min.studies.evaluation import evaluate_sets
    from lego_min.studies.recolour import recoloured_collection

    source = Collection(root)
    # a colour cell trains on the same demos rendered again with every toy in its colour (the same episode ids)
    collection = source if cell.color is None else Collection(recoloured_collection(root, cell.color, (cell.pooling,)))
    episodes = select_episodes(collection.demos.records, collection.toys, cell)
    cell_work = work / "policies" / scale / policy_key(cell, episodes, collection, scale)
    threads = max(1, RECIPES[scale].threads // workers)
    checkpoint, data = train_cell(study, cell, episodes, collection, scale, cell_work, device=device, threads=threads)
    t0 = time.perf_counter()
    # the evaluation's 8 executed steps per chunk, or all of a shorter chunk (K = 4 replans every 4 steps)
    execute_steps = min(EXECUTE_STEPS, cell.chunk)
    sets = evaluate_sets(checkpoint, scale, cell_work / "eval", workers=2 if workers == 1 else 1,
                         execute_steps=execute_steps)
    result = {"study": study, "cell": cell.name, "scale": scale, "collection": source.label,
              "settings": cell.settings(), **data, **sets, "paper": [list(p) for p in cell.paper],
              "execute_steps": execute_steps, "eval_seconds": round(time.perf_counter() - t0, 1), "checkpoint": str(checkpoint),
              "policy_key": cell_work.name}
    path = out / study / scale / "cells" / f"{cell.name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1))
    return result


def _cells_in_turn(study: str, cells: list[Cell], *args) -> None:
    for cell in cells:
        training_cell(study, cell, *args)


def run_training_study(study: str, cells: tuple[str, ...], scale: str, root: Path | None, out: Path, work: Path,
                       workers: int = 1, device: str = "cpu") -> list[dict]:
    """Run a study's cells (those not done yet), then write its table and plot from every finished cell."""
    every = study_cells(study, scale)
    names = [c.name for c in every]
    unknown = sorted(set(cells) - set(names))
    if unknown:
        raise UserError(f"unknown cell(s) {unknown} of study {study} at scale {scale}; its cells are {names}")
    chosen = [c for c in every if not cells or c.name in cells]
    root = Path(root) if root is not None else data_dir() / "runs" / DEFAULT_RUNS[scale]
    folder = out / study / scale / "cells"
    todo = [c for c in chosen if not _finished(folder / f"{c.name}.json", c, collection_label(root), scale)]
    for cell in chosen:
        if cell not in todo:
            print(f"{study}/{cell.name}: done already ({folder / (cell.name + '.json')})")
    if not todo:  # every cell is done (committed, on a fresh clone): the table and plot need no collection
        return _summarise(study, every, folder)
    collection = Collection(root)  # checks the collection before any cell starts
    # every cell fits the collection, checked before any trains
    episodes = {c.name: select_episodes(collection.demos.records, collection.toys, c) for c in chosen}
    for cell in chosen:
        collection.cache(cell.pooling)
    if workers > 1 and len(todo) > 1:
        from concurrent.futures import ProcessPoolExecutor

        # cells that train the same policy go to the same worker, one after the other (the second reuses it)
        groups: dict[str, list[Cell]] = {}
        for cell in todo:
            groups.setdefault(policy_key(cell, episodes[cell.name], collection, scale), []).append(cell)
        from lego_min.locks import die_with_parent

        with ProcessPoolExecutor(min(workers, len(groups)), initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(_cells_in_turn, study, group, root, scale, out, work, workers, device)
                       for group in groups.values()]
            for group, future in zip(groups.values(), futures):
                future.result()
                for cell in group:
                    print(f"{study}/{cell.name}: written", flush=True)
    else:
        for cell in todo:
            training_cell(study, cell, root, scale, out, work, 1, device)
            print(f"{study}/{cell.name}: written", flush=True)
    return _summarise(study, every, folder)


def _summarise(study: str, every: list[Cell], folder: Path) -> list[dict]:
    """The study's table and plot from every finished cell in `folder`; returns the cells' results."""
    results = [json.loads(p.read_text()) for c in every if (p := folder / f"{c.name}.json").exists()]
    write_training_summary(study, results, folder.parent)
    return results


def paired_against(reference: dict, result: dict, key: str) -> dict | None:
    """The cell minus the reference on the same trials of one set (ycb16 or val_toys), in points."""
    from lego_min.policy.stats import paired_difference

    if key not in reference or key not in result:
        return None

    def episodes(r):
        return [{"object_id": k.rsplit("#", 1)[0], "placement": int(k.rsplit("#", 1)[1]), "success": v}
                for k, v in r[key]["per_trial"].items()]

    return paired_difference(episodes(result), episodes(reference))


def _paper_text(paper) -> str:
    return ", ".join(f"{d}: {v:.1f}" for d, v in paper) or "-"


def write_training_summary(study: str, results: list[dict], folder: Path) -> None:
    """<study>.md (every cell beside the paper's row, paired with the first cell) and <study>.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not results:
        return
    reference = results[0]
    lines = [f"{STUDY_QUESTIONS[study]}.", "",
             f"Each cell against `{reference['cell']}`, paired trial by trial (points, 95 % CI).", "",
             "| cell | toys | demos | training steps | validation toys (95 % CI) | vs ref. | ycb16 (95 % CI) | vs ref. "
             "| paper (demos: % on YCB) |", "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in results:
        cols = []
        for key in ("val_toys", "ycb16"):
            s = r.get(key)
            cols.append(f"{s['n_success']}/{s['n_trials']} ({s['ci_low']:.0f}-{s['ci_high']:.0f})" if s else "-")
            d = paired_against(reference, r, key) if r is not reference else None
            cols.append(f"{d['diff']:+.1f} ({d['ci_low']:+.1f} to {d['ci_high']:+.1f})" if d else "-")
        lines.append(f"| {r['cell']} | {r['n_toys']} | {r['n_demos']} | {r['steps']} | " + " | ".join(cols)
                     + f" | {_paper_text(r['paper'])} |")
    hours = sum(r.get("train_seconds", 0) + r.get("eval_seconds", 0) for r in results) / 3600
    lines += ["", f"{len(results)} cells, {hours:.1f} h of training and evaluation in all."]
    (folder / f"{study}.md").write_text("\n".join(lines) + "\n")

    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    x = np.arange(len(results))
    for offset, key, label in ((-0.12, "val_toys", "ours, validation toys"), (0.12, "ycb16", "ours, ycb16")):
        rows = [(i, r[key]) for i, r in zip(x, results) if key in r]
        if not rows:
            continue
        pos, sets = [i + offset for i, _ in rows], [s for _, s in rows]
        pc = [s["pc_success"] for s in sets]
        ax.errorbar(pos, pc, yerr=[[p - s["ci_low"] for p, s in zip(pc, sets)], [s["ci_high"] - p for p, s in zip(pc, sets)]],
                    fmt="o", capsize=3, label=label)
    paper = [(i, dict(map(tuple, r["paper"])).get(r["n_demos"])) for i, r in zip(x, results)]
    paper = [(i, v) for i, v in paper if v is not None]
    if paper:
        ax.plot([i for i, _ in paper], [v for _, v in paper], "s", color="tab:gray", label="paper, same demo count")
    ax.set_xticks(x, [r["cell"] for r in results], rotation=20, fontsize=8)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    ax.set_title(study)
    fig.tight_layout()
    fig.savefig(folder / f"{study}.png", dpi=120)
    plt.close(fig)
