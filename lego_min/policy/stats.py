"""Success rates and their uncertainty for closed-loop evaluation.

An evaluation is a set of Bernoulli trials: each object is tried at a fixed set of placements (the paper's
4x4 grid). Two kinds of interval are needed:

- per object, a binomial proportion from 16 trials: the Wilson score interval, which stays inside [0, 1] and
  keeps close to its nominal coverage at small n and at rates near 0 or 1 (where the normal approximation
  collapses to a zero-width interval);
- for the mean over objects (the number the paper reports): the Wilson interval of that mean with n = all
  trials. With the protocol's equal trials per object the mean over objects is the pooled rate, and for a
  fixed object set the pooled binomial variance bounds the stratified one from above, so this interval is a
  little conservative -- and, unlike the bootstrap, it does not collapse to zero width when every trial
  failed (the common case for small CPU runs). Beside it we give the stratified bootstrap (episodes
  resampled within objects) and the stratified normal approximation.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from statistics import NormalDist

import numpy as np

from lego_min.errors import UserError


def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    return NormalDist().inv_cdf(0.5 + confidence / 2.0)


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion successes / trials."""
    if trials <= 0:
        raise ValueError(f"need at least one trial for an interval, got trials={trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in [0, trials={trials}], got {successes}")
    z = _z(confidence)
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    # Clip the rounding error at the ends: the interval contains 0 (or 1) exactly when p does.
    return max(0.0, centre - half), min(1.0, centre + half)


def group_by_object(episodes: Iterable[Mapping]) -> dict[str, list[bool]]:
    """{object_id: [success, ...]} in the order the episodes come, objects in first-seen order."""
    groups: dict[str, list[bool]] = defaultdict(list)
    for episode in episodes:
        groups[str(episode["object_id"])].append(bool(episode["success"]))
    return dict(groups)


def per_object_summary(episodes: Iterable[Mapping], confidence: float = 0.95) -> dict[str, dict]:
    """Per object: n_episodes, n_success, pc_success and the Wilson interval (percent)."""
    summary = {}
    for object_id, outcomes in group_by_object(episodes).items():
        k, n = sum(outcomes), len(outcomes)
        lo, hi = wilson_interval(k, n, confidence)
        summary[object_id] = {
            "n_episodes": n,
            "n_success": k,
            "pc_success": 100.0 * k / n,
            "ci_low": 100.0 * lo,
            "ci_high": 100.0 * hi,
        }
    return summary


def mean_over_objects(per_object: Mapping[str, Sequence[bool]]) -> float:
    """Mean of the per-object success rates, in [0, 1] (equals the episode mean when counts are equal)."""
    if not per_object:
        raise ValueError("no objects to average over")
    return float(np.mean([np.mean(np.asarray(v, dtype=float)) for v in per_object.values()]))


def bootstrap_mean_ci(
    per_object: Mapping[str, Sequence[bool]],
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Stratified percentile bootstrap interval of `mean_over_objects` (episodes resampled within objects)."""
    _z(confidence)  # validates confidence
    rng = np.random.default_rng(seed)
    rates = np.zeros((n_resamples, len(per_object)))
    for j, outcomes in enumerate(per_object.values()):
        outcomes = np.asarray(outcomes, dtype=float)
        if outcomes.size == 0:
            raise ValueError("an object with no episodes cannot be averaged")
        draws = rng.integers(0, outcomes.size, size=(n_resamples, outcomes.size))
        rates[:, j] = outcomes[draws].mean(axis=1)
    means = rates.mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    return float(np.quantile(means, alpha)), float(np.quantile(means, 1.0 - alpha))


def normal_mean_ci(per_object: Mapping[str, Sequence[bool]], confidence: float = 0.95) -> tuple[float, float]:
    """Normal approximation: var(mean of M rates) = sum_o p_o (1 - p_o) / n_o / M^2, clipped to [0, 1]."""
    z = _z(confidence)
    rates = [(np.mean(np.asarray(v, dtype=float)), len(v)) for v in per_object.values()]
    mean = float(np.mean([p for p, _ in rates]))
    se = math.sqrt(sum(p * (1 - p) / n for p, n in rates)) / len(rates)
    return max(0.0, mean - z * se), min(1.0, mean + z * se)


def aggregate(episodes: Sequence[Mapping], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0) -> dict:
    """The `aggregated` block of eval_info.json: pc_success (mean over objects) with its intervals, in percent."""
    if not episodes:
        raise ValueError("no finished episodes to aggregate")
    groups = group_by_object(episodes)
    mean = mean_over_objects(groups)
    wilson = wilson_interval(round(mean * len(episodes)), len(episodes), confidence)
    boot = bootstrap_mean_ci(groups, confidence, n_resamples, seed)
    normal = normal_mean_ci(groups, confidence)
    rewards = [e["sum_reward"] for e in episodes if e.get("sum_reward") is not None]
    max_rewards = [e["max_reward"] for e in episodes if e.get("max_reward") is not None]
    steps = [e["steps"] for e in episodes if e.get("steps") is not None]
    return {
        "pc_success": 100.0 * mean,
        "pc_success_episodes": 100.0 * float(np.mean([bool(e["success"]) for e in episodes])),
        "ci_low": 100.0 * wilson[0],
        "ci_high": 100.0 * wilson[1],
        "ci_method": "Wilson score interval of the mean over objects with n = all trials",
        "ci_bootstrap_low": 100.0 * boot[0],
        "ci_bootstrap_high": 100.0 * boot[1],
        "ci_bootstrap_method": f"stratified bootstrap over episodes within objects, {n_resamples} resamples, seed {seed}",
        "ci_normal_low": 100.0 * normal[0],
        "ci_normal_high": 100.0 * normal[1],
        "confidence": confidence,
        "n_objects": len(groups),
        "n_episodes": len(episodes),
        "avg_sum_reward": float(np.mean(rewards)) if rewards else None,
        "avg_max_reward": float(np.mean(max_rewards)) if max_rewards else None,
        "avg_steps": float(np.mean(steps)) if steps else None,
    }


def paired_difference(
    episodes_a: Iterable[Mapping],
    episodes_b: Iterable[Mapping],
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
) -> dict:
    """Success of A minus success of B on the same (object, placement) trials, in percentage points.

    Pairing removes the placement-to-placement difficulty that both policies share, so the interval is
    narrower than comparing two independent rates. The interval is a bootstrap over the paired trials,
    stratified by object; `a_only` / `b_only` are the discordant pairs (McNemar's counts). When every object
    has a single trial (the validation toys' protocol), strata of one trial cannot vary, so the bootstrap
    resamples the trials themselves.
    """
    a = {(str(e["object_id"]), int(e["placement"])): bool(e["success"]) for e in episodes_a}
    b = {(str(e["object_id"]), int(e["placement"])): bool(e["success"]) for e in episodes_b}
    keys = sorted(a.keys() & b.keys())
    if not keys:
        raise UserError("the two evaluations share no (object_id, placement) trial: nothing to pair")
    diffs: dict[str, list[float]] = defaultdict(list)
    for key in keys:
        diffs[key[0]].append(float(a[key]) - float(b[key]))
    if max(len(d) for d in diffs.values()) == 1:
        diffs = {"every trial": [d[0] for d in diffs.values()]}
    rng = np.random.default_rng(seed)
    boot = np.zeros((n_resamples, len(diffs)))
    for j, d in enumerate(diffs.values()):
        d = np.asarray(d)
        boot[:, j] = d[rng.integers(0, d.size, size=(n_resamples, d.size))].mean(axis=1)
    means = boot.mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    return {
        "diff": 100.0 * float(np.mean([np.mean(d) for d in diffs.values()])),
        "ci_low": 100.0 * float(np.quantile(means, alpha)),
        "ci_high": 100.0 * float(np.quantile(means, 1.0 - alpha)),
        "n_pairs": len(keys),
        "a_only": sum(a[k] and not b[k] for k in keys),
        "b_only": sum(b[k] and not a[k] for k in keys),
    }
