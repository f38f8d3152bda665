"""`lego-min pipeline`: the whole course in one command, at the scale of a profile.

    toys -> demos (collect + render) -> MAE pretraining -> feature caches (one per pooling)
         -> policies (one per pooling) -> closed-loop evaluation (one per pooling) -> report.md

Everything lands under data_dir()/runs/<profile>/. Each finished step writes steps/<step>.json (its outputs
and how long it took); a rerun skips the steps whose record and outputs exist, so an interrupted pipeline
continues where it stopped (and the steps that resume internally, collection, training and evaluation,
continue mid-step).

Profiles (sizes, and the time measured on this project's 2-core CPU machine):
  smoke   2 toys x 1 demo, tiny everything; what the tests and `LEGO_QUICK=1` chapter 5 use (~1.5 min)
  quick   8 toys x 2 demos, DetPool and mean, 4 YCB objects x 4 placements (`make quickstart`): 333 s from a
          fresh clone at load 3-5 (demos 44 s, MAE 51 s, features 22 s, training 12 s, evaluation 202 s);
          12 min at load 6-10
  course  the paper's 250 toys x 2 demos (topped up to 500, each grasp chosen by the rule of
          lego_min.sim.grasp_rule), 48 validation toys x 1 demo, four poolings, each policy on the validation toys
          then on ycb16 x 16 placements; the `mini` policy for 10 epochs, predicting hand poses relative to the
          target's triangulated masks (`tcp-anchored-mask`, adopted in issue 39: results/labels/README.md;
          `--action-mode absolute` trains the paper's joint targets). Measured with `--poolings detpool mean` on this 2-core machine: demos
          23 min (shared with another job), MAE 11 min, features ~10 min, training 20 min, evaluation ~28 min.
          The attention policy on tokens trains about 3x longer than a pooled one (last measured: 2226 s at
          20 epochs); all four poolings took about 2 h at 20 epochs.
  paper   the paper's sizes: 250 toys x 10 demos (2500), ViT-L MVP encoder (--encoder-init), ViT-B policy,
          900 epochs at batch 512 -- for a GPU machine; see `PROFILES["paper"].notes`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from lego_min.errors import NotReadyError, UserError
from lego_min.paths import data_dir

POOLINGS_ALL = ("detpool", "attn", "cls", "mean")
ORACLE = "oracle"  # not a pooling: the true object state instead of the cameras (lego_min.policy.oracle)
RUN_ORDER = (ORACLE, *POOLINGS_ALL)  # the order of the report's rows
STEPS = ("toys", "demos", "pretrain", "features", "train", "eval", "report")


@dataclass(frozen=True)
class Profile:
    """Every size of a pipeline run."""

    name: str
    n_toys: int  # 250: the paper's set; fewer: a subset keeping the paper's mix of kinds and primitive counts
    demos_per_toy: int
    min_demos: int = 0  # collect extra demos of the graspable toys until there are this many (some toys cannot be grasped)
    grasp_choice: str = "diverse"  # demos: "diverse" (draws among the best grasps), "best", "canonical", "tolerant" or "rule" (lego_min.sim.demos)
    binarize_gripper: bool = True  # evaluation sends the gripper command's sign (+1 / -1), as the demos and a robot do
    reach_noise: float = 0.0  # DART: std (rad) of the smooth joint offset executed during each demo's reach (lego_min.sim.demos)
    # demos: largest tilt of a grasp's approach from straight down (5: top-down only). The value is the simulator's
    # GraspConfig.approach_cone_deg, written out so that importing the pipeline loads no simulator module
    # (tests/test_pipeline.py keeps the two equal)
    approach_cone_deg: float = 40.0
    descent_steps: int = 0  # demos: the descent to the grasp takes at least this many steps (0: the planner's timing)
    grasp_settle_steps: int | None = None  # demos: steps at the grasp, gripper open, before closing (None: the default)
    val_demos_per_toy: int = 0  # demos of each validation toy (never trained on): the policies' validation L1
    # the body the demos are collected with (lego_min.sim.embodiment): "panda", or "inspire_left" (chapter 7b: the
    # hand's scripted grasps; the planner's grasp options above are the Panda's). Training, evaluation and serving
    # read the body from the data and the checkpoint.
    embodiment: str = "panda"
    eval_val_toys: bool = False  # also evaluate every policy on the 48 validation toys (one staggered placement each)
    toy_subset: str = "spread"  # "spread": lego_min.toys.toy_set(n), every group scaled; "first": first n of the paper set
    image_size: int = 128
    collect_workers: int = 1
    # MAE pretraining of the encoder on the demo frames
    vit_preset: str = "tiny-128"
    mae_steps: int = 2000
    mae_batch: int = 64
    encoder_init: str | None = None  # start from an MAE / MVP checkpoint (the paper: MVP ViT-L)
    # policy
    policy_preset: str = "small"
    history: int = 16
    chunk: int = 16
    policy_steps: int = 2000
    policy_epochs: float | None = None  # if set, steps = epochs * training windows / batch (the paper: 900)
    policy_batch: int = 64
    # what the policy predicts (lego_min.policy.actions): "absolute" joint targets (the paper's), or, beyond the paper,
    # "tcp-anchored-mask": hand poses relative to where the two cameras' masks put the target (issue 39 §4,
    # lego_min.policy.anchored_actions; results/labels/README.md); the course profile predicts those
    action_mode: str = "absolute"
    save_every: int = 0  # also checkpoint every N training steps, so an interrupted long run loses little
    poolings: tuple[str, ...] = POOLINGS_ALL
    # evaluation
    eval_objects: tuple[str, ...] = ("ycb16",)
    episodes_per_object: int = 16
    execute_steps: int = 8
    max_steps: int = 200
    eval_workers: int = 2
    threads: int = 1  # torch threads per process: the machine is shared and the workers are processes
    notes: str = ""

    @property
    def n_demos(self) -> int:
        return self.n_toys * self.demos_per_toy


PROFILES: dict[str, Profile] = {
    "smoke": Profile(
        name="smoke", n_toys=2, demos_per_toy=1, toy_subset="first", image_size=64, mae_steps=20, mae_batch=16, policy_preset="tiny",
        policy_steps=30, policy_batch=32, poolings=("detpool", "mean"), eval_objects=("061_foam_brick",),
        episodes_per_object=2, max_steps=40, eval_workers=1,
        notes="the smallest run that exercises every step; its numbers mean nothing",
    ),
    "quick": Profile(
        name="quick", n_toys=8, demos_per_toy=2, mae_steps=200, mae_batch=32, policy_preset="tiny",
        policy_steps=300, policy_batch=64, poolings=("detpool", "mean"),
        eval_objects=("061_foam_brick", "005_tomato_soup_can", "009_gelatin_box", "056_tennis_ball"),
        episodes_per_object=4, max_steps=150, eval_workers=2,
        notes="make quickstart: every step at toy scale in under 20 minutes; success is expected to be near 0",
    ),
    "course": Profile(
        name="course", n_toys=250, demos_per_toy=2, min_demos=500, grasp_choice="rule", val_demos_per_toy=1,
        eval_val_toys=True, collect_workers=2, mae_steps=1000, mae_batch=64,
        policy_preset="mini", policy_epochs=10, policy_batch=64, save_every=2000, poolings=POOLINGS_ALL,
        action_mode="tcp-anchored-mask",
        eval_objects=("ycb16",), episodes_per_object=16, max_steps=160, eval_workers=2, threads=2,
        notes=(
            "the paper's 250 toys x 2 demos, four poolings, ycb16 x the 16 grid placements; "
            "`--episodes-per-object 4` evaluates a transversal of the grid (each row and column once) in a quarter "
            "of the time"
        ),
    ),
    "paper": Profile(
        name="paper", n_toys=250, demos_per_toy=10, image_size=256, collect_workers=16, vit_preset="vit-l",
        mae_steps=0, mae_batch=64, policy_preset="vit-b", policy_epochs=900, policy_batch=512,
        poolings=POOLINGS_ALL, eval_objects=("ycb16",), episodes_per_object=16, max_steps=200, eval_workers=16,
        threads=0,
        notes=(
            "the paper's sizes (2500 demos, MVP ViT-L encoder, ViT-B policy, 900 epochs, batch 512, lr 5e-4, "
            "wd 0.01, 30 warm-up epochs). Pass --encoder-init with the MVP ViT-L .pth (nothing is downloaded). "
            "The pipeline trains in one process (--device cuda); for the paper's 8 GPUs run the train step as "
            "`torchrun --nproc_per_node 8 -m lego_min.cli train --features CACHE --device cuda --preset vit-b "
            "--batch-size 512 ...` (DDP, see lego_min.policy.train)."
        ),
    ),
}


@dataclass
class PipelineConfig:
    """`lego-min pipeline` options."""

    profile: Literal["smoke", "quick", "course", "paper"] = "quick"
    """the sizes: smoke (tests), quick (make quickstart), course (the chapter 5 table), paper (GPU)"""
    root: Path | None = None
    """run folder; default: data_dir()/runs/<profile>"""
    encoder_init: Path | None = None
    """MAE/MVP checkpoint to start the encoder from (required by the paper profile)"""
    until: Literal["toys", "demos", "pretrain", "features", "train", "eval", "report"] = "report"
    """stop after this step"""
    redo: tuple[str, ...] = ()
    """steps to run again even though their outputs exist (e.g. --redo eval report)"""
    eval_workers: int | None = None
    """override the profile's evaluation workers"""
    episodes_per_object: int | None = None
    """override the profile's evaluation episodes per object (16 = every grid placement once)"""
    poolings: tuple[Literal["oracle", "detpool", "attn", "cls", "mean"], ...] | None = None
    """override the profile's poolings (features, training and evaluation), e.g. --poolings detpool mean;
    'oracle' adds the policy that reads the object's true state instead of the cameras (the ladder's first rung)"""
    device: str = "cpu"
    """torch device for pretraining, features and training"""
    grasp_choice: Literal["diverse", "best", "canonical", "tolerant", "rule"] | None = None
    """override the profile's grasp choice for the demos (diverse: the paper's varied grasps; best: one per state;
    canonical: best, with the closing axis fixed by the object's footprint; tolerant: the grasp that forgives the most
    sideways error; rule: no sampling, top-down nearest the footprint's centre, ties toward the robot)"""
    action_mode: Literal["absolute", "tcp-anchored-mask"] | None = None
    """override what the policies predict: absolute joint targets (the paper's), or hand poses relative to where the
    two cameras' masks put the target (beyond the paper: results/labels/README.md)"""
    reach_noise: float | None = None
    """override the profile's DART noise (rad) on the training demos' reach; the validation demos stay clean"""
    approach_cone_deg: float | None = None
    """override the profile's largest approach tilt from straight down for the demos' grasps (5: top-down only)"""
    descent_steps: int | None = None
    """override the profile's slowest descent: the demos' last move to the grasp takes at least this many steps"""
    grasp_settle_steps: int | None = None
    """override the profile's wait at the grasp pose, gripper open, before the demos close the gripper"""
    demos_per_toy: int | None = None
    """override the profile's demos per toy (the paper's scaling axis); a profile that tops up to a number of
    demos (course: 500) tops up to n_toys x this instead"""
    embodiment: Literal["panda", "inspire_left"] = "panda"
    """the body: panda, or inspire_left (chapter 7b: the H1-2's left Inspire hand, scripted hand grasps; its runs go
    to runs/<profile>-inspire_left). Training, evaluation and serving read the body from the demos and the checkpoint"""
    n_toys: int | None = None
    """override the profile's number of toys (the other scaling axis: more toys instead of more demos of each;
    toys beyond the paper's 250 come from the same generator and mix); a profile that tops up tops up to
    n_toys x demos_per_toy"""


# ----------------------------------------------------------------------------------------------------------
# The run folder.


@dataclass
class Run:
    name: str
    root: Path

    def step_file(self, step: str) -> Path:
        return self.root / "steps" / f"{step}.json"

    def record(self, step: str) -> dict | None:
        path = self.step_file(step)
        return json.loads(path.read_text()) if path.exists() else None

    def outputs(self, step: str) -> dict:
        """What a finished step produced; a clear error if it has not run."""
        record = self.record(step)
        if record is None:
            raise NotReadyError(f"step {step!r} has not finished in {self.root}: run the pipeline up to it first")
        return record["outputs"]

    def eval_dir(self, pooling: str) -> Path:
        return self.root / "eval" / pooling

    def val_eval_dir(self, pooling: str) -> Path:
        return self.root / "eval-val" / pooling

    def val_eval_infos(self) -> dict[str, Path]:
        """{pooling: eval_info.json} of the validation-toy evaluations so far."""
        found = {p: self.val_eval_dir(p) / "eval_info.json" for p in RUN_ORDER}
        return {p: path for p, path in found.items() if path.exists()}

    def eval_infos(self) -> dict[str, Path]:
        """{pooling: eval_info.json} for the poolings evaluated so far, in the paper's order."""
        found = {p: self.eval_dir(p) / "eval_info.json" for p in RUN_ORDER}
        return {p: path for p, path in found.items() if path.exists()}

    @property
    def finished(self) -> bool:
        return self.record("eval") is not None and bool(self.eval_infos())


def run_dir(profile: str, embodiment: str = "panda") -> Path:
    """runs/<profile>, or runs/<profile>-<body> for a body other than the Panda (its runs never mix with the Panda's)."""
    return data_dir() / "runs" / (profile if embodiment == "panda" else f"{profile}-{embodiment}")


def find_finished_run(names=("course", "quick", "smoke")) -> Run | None:
    """The first of the named profiles whose pipeline has finished its evaluations, or None."""
    for name in names:
        run = Run(name, run_dir(name))
        if run.finished:
            return run
    return None


def finished_or_new_run(names=("course", "quick", "smoke")) -> Run:
    """The largest finished run (as find_finished_run); if there is none, run one now: the smoke profile in
    quick mode (LEGO_QUICK=1), else quick. What the chapters that read a pipeline's results start from."""
    from lego_min.paths import data_dir, quick_mode

    run = find_finished_run(names)
    if run is None:
        profile = "smoke" if quick_mode() else "quick"
        print(f"no finished pipeline run found under {data_dir() / 'runs'}: running the {profile!r} profile now")
        run_profile(PROFILES[profile])
        run = find_finished_run((profile,))
    return run


# ----------------------------------------------------------------------------------------------------------
# The steps. Each returns a dict of its outputs (paths as strings); run_profile times and records it.


def step_toys(profile: Profile, run: Run, config: PipelineConfig, fresh: bool) -> dict:
    from lego_min.toys import paper_toy_set, toy_set
    from lego_min.toys.assets import make_toy_assets

    if profile.toy_subset not in ("spread", "first"):
        raise UserError(f"toy_subset must be 'spread' or 'first', got {profile.toy_subset!r}")
    # the first toys of the paper set are all single cuboids: a small run needs the spread subset
    toys = paper_toy_set()[: profile.n_toys] if profile.toy_subset == "first" else toy_set(n=profile.n_toys)
    paths = make_toy_assets(run.root / "toys", toys, stl=False)  # STL files are for printing, not for the sim
    return {"toys_json": str(paths["toys"]), "n_toys": len(toys), "gallery": str(paths.get("gallery", ""))}


def step_demos(profile: Profile, run: Run, config: PipelineConfig, fresh: bool) -> dict:
    from lego_min.sim.dataset import DemoDataset
    from lego_min.sim.collect import CollectConfig, collect_demos

    def collect(out: Path, toys: str, demos_per_toy: int, min_demos: int, reach_noise: float) -> dict:
        # the planner's grasp options shape the Panda's demos; a hand's scripted grasps take none of them
        planned = {} if profile.embodiment != "panda" else dict(
            grasp_choice=profile.grasp_choice, reach_noise=reach_noise, approach_cone_deg=profile.approach_cone_deg,
            descent_steps=profile.descent_steps, grasp_settle_steps=profile.grasp_settle_steps)
        folder = collect_demos(
            CollectConfig(
                out=out, toys=toys, demos_per_toy=demos_per_toy, min_demos=min_demos, embodiment=profile.embodiment,
                workers=profile.collect_workers, render=True, image_size=profile.image_size, progress=False, **planned,
            )
        )
        dataset = DemoDataset(folder, image_size=profile.image_size)
        if not len(dataset):
            raise UserError(_no_demos_message(folder, profile.embodiment))
        return {"dataset": str(folder), "n_demos": len(dataset), "n_frames": int(sum(r["length"] for r in dataset.records))}

    outputs = collect(run.root / "demos", run.outputs("toys")["toys_json"], profile.demos_per_toy, profile.min_demos,
                      profile.reach_noise)
    if profile.val_demos_per_toy:  # the validation toys' demos: never trained on, they give the validation L1
        # clean demos, like the closed loop's target: the validation L1 measures the plan, not the noise
        val = collect(run.root / "val-demos", "val", profile.val_demos_per_toy, 0, 0.0)
        outputs.update({f"val_{k}": v for k, v in val.items()})
    return outputs


def _no_demos_message(folder: Path, body: str) -> str:
    """Why a collection gave no demo, from its stats.json: nothing later can train on it."""
    totals = (json.loads((folder / "stats.json").read_text()) if (folder / "stats.json").exists() else {}).get("totals", {})
    failures = ", ".join(f"{n} {why}" for why, n in sorted(totals.get("failures", {}).items())) or "none recorded"
    hint = (" The hand's scripted grasps rarely lift a toy yet (results/hand/README.md, issue 23 §2)."
            if body != "panda" else " Try more toys (--n-toys) or another --grasp-choice.")
    return (f"the demos step collected no demo in {folder}: {totals.get('attempts', 0)} grasp attempts, none lifted "
            f"the toy (failures: {failures}), so there is nothing to train on.{hint}")


def step_pretrain(profile: Profile, run: Run, config: PipelineConfig, fresh: bool) -> dict:
    from lego_min.vision import PretrainConfig, pretrain

    init = config.encoder_init or profile.encoder_init
    if profile.mae_steps == 0 and init is None:
        raise UserError(
            f"the {profile.name!r} profile starts from a pretrained encoder and trains no MAE itself: pass "
            "--encoder-init PATH (e.g. MVP's ViT-L .pth; nothing is downloaded)"
        )
    out = run.root / "encoder"
    if profile.mae_steps == 0:
        return {"encoder": str(init), "mae_steps": 0}
    pretrain(
        PretrainConfig(
            data=run.outputs("demos")["dataset"], out=str(out), steps=profile.mae_steps, batch_size=profile.mae_batch,
            model=profile.vit_preset, image_size=profile.image_size, init=str(init) if init else None,
            threads=profile.threads, device=config.device, progress=False,
            overwrite=True,  # the run owns its folder: an encoder there is this step's own, cut short
        )
    )
    return {"encoder": str(out), "mae_steps": profile.mae_steps}


def vision_poolings(poolings) -> tuple[str, ...]:
    """The poolings that need a feature cache (the oracle reuses the first one's states and actions)."""
    vision = tuple(p for p in poolings if p != ORACLE)
    if not vision:
        raise UserError("the oracle needs a pooling beside it (its states and actions come from that cache): add e.g. detpool")
    return vision


def step_features(profile: Profile, run: Run, config: PipelineConfig, fresh: bool) -> dict:
    from lego_min.vision import build_feature_caches

    demos = run.outputs("demos")
    outputs = {}
    for key, dataset in (("caches", demos["dataset"]), ("val_caches", demos.get("val_dataset"))):
        if dataset is None:
            continue
        # one ViT pass for DetPool, one shared by mean, CLS and attention pooling
        caches = build_feature_caches(
            dataset, run.outputs("pretrain")["encoder"], poolings=vision_poolings(profile.poolings),
            image_size=profile.image_size, device=config.device, progress=False,
        )
        caches = {pooling: os.fspath(cache) for pooling, cache in caches.items()}
        if ORACLE in profile.poolings:
            caches = {ORACLE: next(iter(caches.values())), **caches}
        outputs[key] = caches
    return outputs


def policy_steps(profile: Profile, n_frames: int) -> int:
    """Training steps: the profile's, or epochs x windows / batch (one window per demo frame)."""
    if profile.policy_epochs is None:
        return profile.policy_steps
    return max(1, math.ceil(profile.policy_epochs * n_frames / profile.policy_batch))


def step_train(profile: Profile, run: Run, config: PipelineConfig, fresh: bool) -> dict:
    from lego_min.policy import PolicyConfig, TrainConfig, train

    steps = policy_steps(profile, run.outputs("demos")["n_frames"])
    features = run.outputs("features")
    val_caches = features.get("val_caches", {})
    checkpoints = {}
    for pooling, cache in features["caches"].items():
        out = run.root / "policies" / pooling
        resume = (out / "checkpoints").exists() and not fresh
        checkpoints[pooling] = str(
            train(
                TrainConfig(
                    features=Path(cache), out=out, preset=profile.policy_preset,
                    policy=PolicyConfig(history=profile.history, chunk=profile.chunk), steps=steps,
                    batch_size=profile.policy_batch, num_threads=profile.threads, device=config.device, resume=resume,
                    overwrite=not resume, save_every=profile.save_every, progress=False,
                    oracle=pooling == ORACLE, val_features=Path(val_caches[pooling]) if pooling in val_caches else None,
                    eval_every=500, action_mode=profile.action_mode,
                )
            )
        )
    return {"checkpoints": checkpoints, "steps": steps}


def step_eval(profile: Profile, run: Run, config: PipelineConfig, fresh: bool) -> dict:
    from lego_min.policy.evaluation import VALIDATION_OBJECTS, EvalConfig, evaluate

    import shutil

    workers = config.eval_workers or profile.eval_workers  # the profile's threads are shared among them

    def run_one(checkpoint: str, objects: tuple[str, ...], episodes_per_object: int, out: Path) -> dict:
        if fresh and out.exists():
            shutil.rmtree(out)  # episodes of an older policy must not be resumed
        info = evaluate(
            EvalConfig(
                checkpoint=Path(checkpoint), objects=objects, episodes_per_object=episodes_per_object,
                execute_steps=profile.execute_steps, max_steps=profile.max_steps, workers=workers, out=out,
                binarize_gripper=profile.binarize_gripper,
                threads_per_worker=max(1, profile.threads // workers),
            )
        )
        return {"pc_success": info["aggregated"]["pc_success"], "eval_info": str(out / "eval_info.json")}

    results, val_results = {}, {}
    checkpoints = run.outputs("train")["checkpoints"]
    for pooling, checkpoint in checkpoints.items() if profile.eval_val_toys else ():
        # the validation toys first, for every policy: they are what choices are made on
        val_results[pooling] = run_one(checkpoint, (VALIDATION_OBJECTS,), 1, run.val_eval_dir(pooling))
        print(f"{pooling}: {val_results[pooling]['pc_success']:.1f}% success on the validation toys")
    for pooling, checkpoint in checkpoints.items():
        results[pooling] = run_one(checkpoint, profile.eval_objects, profile.episodes_per_object, run.eval_dir(pooling))
        print(f"{pooling}: {results[pooling]['pc_success']:.1f}% success on {', '.join(profile.eval_objects)}")
    return {"results": results, "val_results": val_results}


def step_report(profile: Profile, run: Run, config: PipelineConfig, fresh: bool) -> dict:
    from lego_min.report import write_report

    return {"report": str(write_report(run, profile, STEPS))}


STEP_FUNCTIONS = {
    "toys": step_toys, "demos": step_demos, "pretrain": step_pretrain, "features": step_features,
    "train": step_train, "eval": step_eval, "report": step_report,
}


def _outputs_exist(record: dict) -> bool:
    """Every path-like output a step recorded still exists (a deleted folder makes the step run again)."""
    paths = []
    for value in record["outputs"].values():
        values = value.values() if isinstance(value, dict) else [value]
        for v in values:
            v = v.get("eval_info") if isinstance(v, dict) else v
            if isinstance(v, str) and v.startswith(os.sep):
                paths.append(Path(v))
    return all(p.exists() for p in paths)


# The profile fields each step's outputs depend on (a step also reruns when a step before it ran). Workers,
# threads and notes change how fast a step runs, not what it makes, so they never invalidate a finished step.
STEP_FIELDS = {
    "toys": ("n_toys", "toy_subset"),
    "demos": ("demos_per_toy", "min_demos", "grasp_choice", "reach_noise", "approach_cone_deg", "descent_steps",
              "grasp_settle_steps", "val_demos_per_toy", "image_size", "embodiment"),
    "pretrain": ("vit_preset", "mae_steps", "mae_batch", "encoder_init"),
    "features": ("poolings",),
    "train": ("policy_preset", "history", "chunk", "policy_steps", "policy_epochs", "policy_batch", "poolings",
              "action_mode"),
    "eval": ("eval_objects", "episodes_per_object", "execute_steps", "max_steps", "eval_val_toys", "poolings",
             "binarize_gripper"),
    "report": (),
}


# What a field meant in runs recorded before it existed (a field not listed here counts as equal).
LEGACY_VALUES = {"binarize_gripper": False, "descent_steps": 0, "grasp_settle_steps": None, "embodiment": "panda",
                 "action_mode": "absolute"}


def _same_field(recorded: dict, current: dict, key: str) -> bool:
    """The recorded profile has this field's current value (a field it does not know yet counts as equal, unless
    LEGACY_VALUES says what it was)."""
    return recorded.get(key, LEGACY_VALUES.get(key, current[key])) == current[key]


def _same_sizes(recorded: dict, current: dict, step: str) -> bool:
    """The recorded profile matches on every field this step depends on."""
    return bool(recorded) and all(_same_field(recorded, current, k) for k in STEP_FIELDS[step])


def _only_poolings_added(recorded: dict, current: dict, step: str) -> bool:
    """This step's settings differ from its record only by poolings added: the existing poolings' caches,
    policies and evaluations stay valid, and the step only has to make the new ones."""
    if "poolings" not in STEP_FIELDS[step] or not recorded.get("poolings"):
        return False
    same = all(_same_field(recorded, current, k) for k in STEP_FIELDS[step] if k != "poolings")
    return same and set(recorded["poolings"]) < set(current["poolings"])


def run_profile(profile: Profile, config: PipelineConfig | None = None) -> Run:
    """Run (or resume) every step of `profile` up to config.until; returns the Run."""
    config = config or PipelineConfig(profile=profile.name)
    unknown = set(config.redo) - set(STEPS)
    if unknown:
        raise UserError(f"--redo names unknown step(s) {sorted(unknown)}; steps are {', '.join(STEPS)}")
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, profile.threads)))
    import torch

    if profile.threads:
        torch.set_num_threads(profile.threads)
    run = Run(profile.name, (Path(config.root) if config.root else run_dir(profile.name, profile.embodiment)).resolve())
    existing = run.root / "profile.json"
    if existing.exists():  # refuse before anything is written: the other run's files must survive
        try:
            recorded = json.loads(existing.read_text())
            other, other_body = recorded.get("name"), recorded.get("embodiment", "panda")
        except (json.JSONDecodeError, AttributeError) as error:
            raise UserError(f"{existing} is not a profile written by the pipeline ({error}); pass another --root") from None
        if other != profile.name:
            raise UserError(f"{run.root} holds a run of the {other!r} profile; pass another --root for the "
                             f"{profile.name!r} profile, or delete that folder to replace it")
        if other_body != profile.embodiment:
            raise UserError(f"{run.root} holds a run with the {other_body} body; pass another --root for "
                            f"--embodiment {profile.embodiment}, or delete that folder to replace it")
    from lego_min.locks import FolderLock

    # one pipeline per run folder for the whole run: two would both redo a step and delete each other's outputs
    with FolderLock(run.root, "lego-min pipeline"):
        return _run_steps(profile, config, run)


def _run_steps(profile: Profile, config: PipelineConfig, run: Run) -> Run:
    (run.root / "steps").mkdir(parents=True, exist_ok=True)
    (run.root / "profile.json").write_text(json.dumps(dataclasses.asdict(profile), indent=2))
    profile_json = json.loads(json.dumps(dataclasses.asdict(profile)))
    redo, upstream_ran, upstream_fresh = set(config.redo), False, False
    for step in STEPS:
        record = run.record(step)
        changed = record is not None and not _same_sizes(record.get("profile", {}), profile_json, step)
        grown = changed and _only_poolings_added(record.get("profile", {}), profile_json, step)
        done = record is not None and not changed and _outputs_exist(record)
        if done and step not in redo and not upstream_ran:
            print(f"[{profile.name}] {step}: done ({record['seconds']:.0f} s), skipping")
        else:
            # fresh: redo from scratch (asked for, its settings changed, or an earlier step was redone from
            # scratch); otherwise the step resumes from what it left: an interrupted step, or one that only has
            # poolings to add (`--poolings detpool mean cls attn` after `detpool mean` keeps the first two)
            fresh = step in redo or upstream_fresh or (changed and not grown)
            upstream_ran = True  # everything after a step that ran depends on it, so runs again too
            upstream_fresh = upstream_fresh or fresh
            print(f"[{profile.name}] {step} ...", flush=True)
            t0 = time.perf_counter()
            outputs = STEP_FUNCTIONS[step](profile, run, config, fresh)
            seconds = time.perf_counter() - t0
            # a step that only added poolings kept the earlier run's work: its time counts too, so the report
            # says what the step costs from scratch
            earlier = record["seconds"] if grown and not fresh else 0.0
            record = {"step": step, "seconds": earlier + seconds, "seconds_this_run": seconds, "outputs": outputs,
                      "profile": profile_json, "finished_at": time.strftime("%Y-%m-%d %H:%M:%S")}
            run.step_file(step).write_text(json.dumps(record, indent=2))
            print(f"[{profile.name}] {step}: {record['seconds']:.0f} s", flush=True)
        if step == config.until:
            break
    return run


def pipeline_until_features(root: Path, poolings: str = "detpool mean") -> str:
    """The command that makes `root` a run past its features step: its own profile (recorded, else its folder's
    name, else course) into that very folder."""
    profile = Path(root).name if Path(root).name in PROFILES else "course"
    try:
        profile = json.loads((Path(root) / "profile.json").read_text()).get("name", profile)
    except (OSError, ValueError):
        pass
    return f"`lego-min pipeline --profile {profile} --root {root} --poolings {poolings} --until features`"


def with_overrides(profile: Profile, config: PipelineConfig) -> Profile:
    """The profile with the command line's overrides (each checked; a bad one raises UserError naming the option)."""
    if config.episodes_per_object is not None:
        if config.episodes_per_object < 1:
            raise UserError(f"--episodes-per-object must be >= 1, got {config.episodes_per_object}")
        profile = dataclasses.replace(profile, episodes_per_object=config.episodes_per_object)
    if config.poolings:
        profile = dataclasses.replace(profile, poolings=tuple(dict.fromkeys(config.poolings)))
    if config.grasp_choice:
        profile = dataclasses.replace(profile, grasp_choice=config.grasp_choice)
    if config.action_mode:
        profile = dataclasses.replace(profile, action_mode=config.action_mode)
    if config.reach_noise is not None:
        if config.reach_noise < 0:
            raise UserError(f"--reach-noise must be >= 0 (rad), got {config.reach_noise}")
        profile = dataclasses.replace(profile, reach_noise=config.reach_noise)
    if config.approach_cone_deg is not None:
        if not 0 < config.approach_cone_deg <= 90:
            raise UserError(f"--approach-cone-deg must lie in (0, 90] degrees from straight down, got {config.approach_cone_deg}")
        profile = dataclasses.replace(profile, approach_cone_deg=config.approach_cone_deg)
    for name in ("descent_steps", "grasp_settle_steps"):
        value = getattr(config, name)
        if value is not None:
            if value < 0:
                raise UserError(f"--{name.replace('_', '-')} must be >= 0 (steps), got {value}")
            profile = dataclasses.replace(profile, **{name: value})
    if config.n_toys is not None:
        if config.n_toys < 1:
            raise UserError(f"--n-toys must be >= 1, got {config.n_toys}")
        profile = dataclasses.replace(profile, n_toys=config.n_toys)
    if config.demos_per_toy is not None:
        if config.demos_per_toy < 1:
            raise UserError(f"--demos-per-toy must be >= 1, got {config.demos_per_toy}")
        profile = dataclasses.replace(profile, demos_per_toy=config.demos_per_toy)
    if config.n_toys is not None or config.demos_per_toy is not None:
        profile = dataclasses.replace(profile, min_demos=profile.n_toys * profile.demos_per_toy if profile.min_demos else 0)
    if config.embodiment != "panda":
        profile = _for_body(profile, config)
    return profile


def _for_body(profile: Profile, config: PipelineConfig) -> Profile:
    """The profile for another body than the Panda: its own demos, no Panda-only option."""
    from lego_min.sim.embodiment import embodiment

    embodiment(config.embodiment)  # an unknown body fails here, naming the known ones
    panda_only = [f"--{name.replace('_', '-')}" for name in ("grasp_choice", "action_mode", "reach_noise", "approach_cone_deg",
                                                             "descent_steps", "grasp_settle_steps")
                  if getattr(config, name) is not None]
    if panda_only:
        raise UserError(f"{', '.join(panda_only)} shape the Panda's planned grasps; --embodiment {config.embodiment} "
                        "collects the hand's scripted grasps: leave them out")
    if "oracle" in profile.poolings:
        raise UserError(f"the oracle rung reads a Panda scene's object state; --embodiment {config.embodiment} trains "
                        f"the camera poolings only: pass --poolings without oracle")
    # the Panda's action frame (hand poses from its TCP) is not the hand's: its policies predict joint targets.
    # The hand's collector reads no grasp choice; "best" is what its committed runs recorded (results/hand/)
    return dataclasses.replace(profile, embodiment=config.embodiment, action_mode="absolute", grasp_choice="best")


def run(argv: list[str], prog: str) -> int:
    """`lego-min pipeline --profile quick|course|paper`."""
    import tyro

    from lego_min.rendering import configure_vulkan

    configure_vulkan()
    config = tyro.cli(PipelineConfig, args=argv, prog=prog)
    profile = with_overrides(PROFILES[config.profile], config)
    print(f"pipeline profile {profile.name!r}: {profile.notes}")
    t0 = time.perf_counter()
    from lego_min.interrupts import Interrupted

    try:
        result = run_profile(profile, config)
    except Interrupted as stop:  # a step's own advice (train's --resume) is the pipeline's to follow: it resumes itself
        raise Interrupted("every finished step and the unit of work of the step under way are kept; run the same "
                          "`lego-min pipeline` command again to continue", stop.signum) from None
    print(f"\nfinished in {time.perf_counter() - t0:.0f} s. Outputs under {result.root}")
    report = result.record("report")
    if report:
        print(f"report: {report['outputs']['report']}")
    return 0
