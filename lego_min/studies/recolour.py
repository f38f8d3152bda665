"""A collection re-rendered with every toy in one colour: the material of the colour study (the paper's red toys
against its four colours, table "Effect of toy colors").

Colour changes no physics, so the one-colour collection keeps the source's demos exactly (the same trajectories,
env states and actions, episode by episode) and only renders them again with the toys recoloured; its cells are
then paired with the source's on the same demos, and differ in nothing but the pixels the policy trained on.

    <source>-<colour>/          a pipeline-run folder that `Collection` reads like any other
      toys/toys.json            the source's toys, recoloured
      demos/                    trajectories.json (recoloured), trajectories.h5 and index.json (copied), the new
                                observations_<size>.h5, features/<pooling>-<key>
      steps/*.json              the steps it went through, in the pipeline's record format

The encoder is the source's (steps/pretrain.json points at it): the paper's encoder is pretrained on other images
and never sees the toys, so its features do not depend on the toys' colours either. The validation demos (the
policy's validation L1) are the source's, in their four colours, like every evaluation. A kill loses at most the
episode being rendered or the feature cache being built: the next call resumes.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from lego_min.errors import UserError
from lego_min.sim.recording import atomic_write_text

COPIED = ("trajectories.h5", "index.json", "run.json", "stats.json")  # what rendering does not change


def recoloured_root(source: Path, colour: str) -> Path:
    return Path(source).with_name(f"{Path(source).name}-{colour}")


def _record(run, step: str, outputs: dict, seconds: float, source) -> None:
    """A step record in the pipeline's format, with the source run it was made from."""
    atomic_write_text(run.step_file(step), json.dumps(
        {"step": step, "seconds": seconds, "seconds_this_run": seconds, "outputs": outputs,
         "profile": source.record("features")["profile"], "finished_at": time.strftime("%Y-%m-%d %H:%M:%S"),
         "recoloured_from": str(source.root)}, indent=2))


def recoloured_trajectories(trajectories: dict, colour: str) -> dict:
    """trajectories.json with every toy of every episode in `colour` (objects that are not toys stay as they are)."""
    out = json.loads(json.dumps(trajectories))
    for episode in out["episodes"]:
        obj = episode["env_kwargs"]["obj"]
        if obj.get("toy") is not None:
            obj["toy"]["color"] = colour
    return out


def recoloured_collection(source: Path, colour: str, poolings=("detpool",), workers: int = 2) -> Path:
    """Build (or resume, or find finished) the one-colour copy of a collection; returns its run folder."""
    from lego_min.pipeline import Run, pipeline_until_features
    from lego_min.sim.replay import render_observations
    from lego_min.toys.primitives import TOY_COLORS
    from lego_min.vision import build_feature_caches

    if colour not in TOY_COLORS:
        raise UserError(f"colour {colour!r} is not a toy colour; the toy colours are {list(TOY_COLORS)}")
    source = Path(source)
    src = Run(source.name, source)
    if src.record("features") is None:
        raise UserError(f"{source} is not a pipeline run past its features step: make it first "
                        f"({pipeline_until_features(source, 'detpool')})")
    root = recoloured_root(source, colour)
    run = Run(root.name, root)
    built = (run.record("features") or {}).get("outputs", {}).get("caches", {})
    if all(p in built and Path(built[p]).exists() for p in poolings):
        return root
    profile = src.record("features")["profile"]
    (root / "steps").mkdir(parents=True, exist_ok=True)
    if not (root / "profile.json").exists():
        atomic_write_text(root / "profile.json", (source / "profile.json").read_text())

    toys = [{**t, "color": colour} for t in json.loads(Path(src.outputs("toys")["toys_json"]).read_text())]
    (root / "toys").mkdir(exist_ok=True)
    atomic_write_text(root / "toys" / "toys.json", json.dumps(toys, indent=1))
    _record(run, "toys", {"toys_json": str(root / "toys" / "toys.json"), "n_toys": len(toys)}, 0.0, src)

    source_demos, demos = Path(src.outputs("demos")["dataset"]), root / "demos"
    demos.mkdir(exist_ok=True)
    for name in COPIED:
        if (source_demos / name).exists() and not (demos / name).exists():
            partial = demos / f"{name}.partial"  # a kill during the copy leaves no file that looks complete
            shutil.copyfile(source_demos / name, partial)
            os.replace(partial, demos / name)
    trajectories = json.loads((source_demos / "trajectories.json").read_text())
    atomic_write_text(demos / "trajectories.json", json.dumps(recoloured_trajectories(trajectories, colour)))
    image_size = int(profile["image_size"])
    rendered = json.loads((source_demos / f"render_{image_size}.json").read_text())  # the source's cameras
    t0 = time.perf_counter()
    render_observations(demos, image_size=image_size, cameras=tuple(rendered["cameras"]), workers=workers, progress=False)
    demo_outputs = {k: v for k, v in src.outputs("demos").items() if k.startswith("val_")}  # the source's, four colours
    demo_outputs.update(dataset=str(demos), n_demos=src.outputs("demos")["n_demos"],
                        n_frames=src.outputs("demos")["n_frames"])
    _record(run, "demos", demo_outputs, time.perf_counter() - t0, src)
    _record(run, "pretrain", src.outputs("pretrain"), 0.0, src)

    t0 = time.perf_counter()
    caches = build_feature_caches(demos, src.outputs("pretrain")["encoder"], poolings=tuple(poolings),
                                  image_size=image_size, progress=False)
    source_val = src.outputs("features").get("val_caches", {})
    _record(run, "features", {"caches": {p: os.fspath(c) for p, c in caches.items()},
                              "val_caches": {p: source_val[p] for p in poolings if p in source_val}},
            time.perf_counter() - t0, src)
    return root
