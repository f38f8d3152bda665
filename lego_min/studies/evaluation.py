"""How every study cell is evaluated: the scale's ycb16 trials and the 48 validation toys, resumable.

The robustness cells (`lego_min.studies`) and the training cells (`lego_min.studies.training`) share it, so that
their trials are the same and any two cells pair trial by trial.
"""

from __future__ import annotations

from pathlib import Path

SCALES = {  # ycb16 objects, episodes per object, validation toys evaluated, time limit
    "smoke": {"objects": ("061_foam_brick",), "episodes_per_object": 1, "val_toys": False, "max_steps": 8},
    "cpu": {"objects": ("ycb16",), "episodes_per_object": 4, "val_toys": True, "max_steps": 160},
    "paper": {"objects": ("ycb16",), "episodes_per_object": 16, "val_toys": True, "max_steps": 160},
}


def evaluate_sets(checkpoint: Path, scale: str, work: Path, workers: int = 1, **settings) -> dict:
    """A policy on the scale's ycb16 trials and (cpu, paper) the 48 validation toys, resuming each evaluation in
    `work`: {"ycb16": ..., "val_toys": ...}, each with its successes, Wilson interval and every trial's outcome."""
    from lego_min.policy.evaluation import VALIDATION_OBJECTS, EvalConfig, evaluate
    from lego_min.policy.stats import wilson_interval

    sizes = SCALES[scale]
    sets = [("ycb16", sizes["objects"], sizes["episodes_per_object"])]
    if sizes["val_toys"]:
        sets.append(("val_toys", (VALIDATION_OBJECTS,), 1))
    result = {}
    for key, objects, episodes in sets:
        info = evaluate(EvalConfig(checkpoint=Path(checkpoint), objects=objects, episodes_per_object=episodes,
                                   max_steps=sizes["max_steps"], workers=workers, record_per_object=0,
                                   out=work / key, **settings))
        wins, n = sum(bool(e["success"]) for e in info["per_episode"]), len(info["per_episode"])
        low, high = wilson_interval(wins, n)
        result[key] = {"n_success": wins, "n_trials": n, "pc_success": 100.0 * wins / n, "ci_low": 100 * low,
                       "ci_high": 100 * high,
                       "per_trial": {f"{e['object_id']}#{e['episode_ix']}": bool(e["success"]) for e in info["per_episode"]}}
    return result
