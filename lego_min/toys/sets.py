"""Sets of toys: the paper's 250, scaled or filtered versions for the ablations, and their JSON files.

A set is made of groups: single primitives of one kind ("cuboid", "sphere", "cylinder", "ring") and
composites of 2-5 primitives of any kind (keys 2..5). Toy j of a group gets a seed derived from
(set seed, group, j) only, so a smaller set with the same seed holds the first toys of each group of the
bigger one: the toy-count scaling study trains on nested sets.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lego_min.errors import UserError
from lego_min.toys.primitives import PRIMITIVE_KINDS, TOY_COLORS
from lego_min.toys.toy import MAX_PRIMITIVES, Toy, sample_toy

# Sec. 3: "250 diverse toys, including 27 made of two primitives, 35 of three, 38 of four, and 47 of five,
# as well as individual primitives such as 46 cuboids, 18 balls, 20 cylinders, and 19 rings."
PAPER_COUNTS: dict[str | int, int] = {"cuboid": 46, "sphere": 18, "cylinder": 20, "ring": 19, 2: 27, 3: 35, 4: 38, 5: 47}
GROUP_KEYS: tuple[str | int, ...] = (*PRIMITIVE_KINDS, 2, 3, 4, 5)


def group_n_primitives(key: str | int) -> int:
    return 1 if key in PRIMITIVE_KINDS else int(key)


def _normalise_counts(counts) -> dict[str | int, int]:
    out: dict[str | int, int] = {}
    for key, value in dict(counts).items():
        # JSON and the command line give "2" for 2.
        key = int(key) if isinstance(key, str) and key.isdigit() else key
        if key not in GROUP_KEYS:
            raise UserError(f"counts has unknown group {key!r}; groups are {list(GROUP_KEYS)} (kinds = single primitives)")
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise UserError(f"counts[{key!r}] must be a non-negative integer, got {value!r}")
        out[key] = int(value)
    return {key: out.get(key, 0) for key in GROUP_KEYS}


def scale_counts(counts: dict, n: int) -> dict[str | int, int]:
    """Scale group counts to total `n`, keeping proportions (largest remainder, ties to the earlier group)."""
    counts = _normalise_counts(counts)
    total = sum(counts.values())
    if total == 0:
        raise UserError("counts are all zero after filtering; nothing to scale (relax exclude_kind / n_primitives)")
    exact = {k: n * c / total for k, c in counts.items()}
    out = {k: int(np.floor(v)) for k, v in exact.items()}
    order = sorted(counts, key=lambda k: (-(exact[k] - out[k]), GROUP_KEYS.index(k)))
    for k in order[: n - sum(out.values())]:
        out[k] += 1
    return out


def _group_seed(set_seed: int, key: str | int, index: int) -> int:
    code = GROUP_KEYS.index(key)
    return int(np.random.SeedSequence(entropy=set_seed, spawn_key=(code, index)).generate_state(1)[0])


def toy_set(
    n: int | None = None,
    counts: dict | None = None,
    exclude_kind: str | None = None,
    n_primitives: int | tuple[int, ...] | None = None,
    color: str | None = None,
    seed: int = 0,
    id_prefix: str = "toy",
) -> list[Toy]:
    """A set of toys, by default the paper's 250 (27/35/38/47 composites of 2/3/4/5, 46/18/20/19 singles).

    counts:       group -> number of toys (keys "cuboid", "sphere", "cylinder", "ring", 2, 3, 4, 5);
                  default PAPER_COUNTS.
    exclude_kind: leave one primitive type out entirely (its single group and its use in composites).
    n_primitives: keep only the groups with this many primitives (an int or a tuple of ints).
    n:            total number of toys; the kept groups are rescaled to it keeping their proportions.
                  Default: the sum of `counts` (so the ablations keep the same number of toys).
    color:        one colour for every toy (the single-colour ablation); shapes stay those of the
                  multi-colour set.
    Toy ids are "toy_000", "toy_001", ... in group order (`id_prefix` replaces "toy").
    """
    counts = _normalise_counts(PAPER_COUNTS if counts is None else counts)
    target = sum(counts.values()) if n is None else n
    if isinstance(target, bool) or not isinstance(target, (int, np.integer)) or target < 0:
        raise UserError(f"n must be a non-negative integer, got {n!r}")
    kinds = PRIMITIVE_KINDS
    if exclude_kind is not None:
        if exclude_kind not in PRIMITIVE_KINDS:
            raise UserError(f"exclude_kind must be one of {list(PRIMITIVE_KINDS)} or None, got {exclude_kind!r}")
        kinds = tuple(k for k in PRIMITIVE_KINDS if k != exclude_kind)
        counts[exclude_kind] = 0
    if n_primitives is not None:
        wanted = {n_primitives} if isinstance(n_primitives, (int, np.integer)) else set(n_primitives)
        bad = [k for k in wanted if not (isinstance(k, (int, np.integer)) and 1 <= k <= MAX_PRIMITIVES)]
        if bad or not wanted:
            raise UserError(f"n_primitives must be integers from 1 to {MAX_PRIMITIVES}, got {n_primitives!r}")
        counts = {k: (c if group_n_primitives(k) in wanted else 0) for k, c in counts.items()}
    if color is not None and color not in TOY_COLORS:
        raise UserError(f"color must be one of {list(TOY_COLORS)} or None, got {color!r}")
    if sum(counts.values()) != target:
        counts = scale_counts(counts, int(target)) if target else {k: 0 for k in counts}

    width = max(3, len(str(max(int(target) - 1, 0))))
    toys: list[Toy] = []
    for key in GROUP_KEYS:
        for j in range(counts[key]):
            single = key in PRIMITIVE_KINDS
            toys.append(
                sample_toy(
                    _group_seed(seed, key, j),
                    n_primitives=group_n_primitives(key),
                    kinds=(key,) if single else kinds,
                    color=color,
                    toy_id=f"{id_prefix}_{len(toys):0{width}d}",
                )
            )
    return toys


def paper_toy_set(seed: int = 0) -> list[Toy]:
    """Exactly the paper's 250-toy training set (toy_000 .. toy_249)."""
    return toy_set(seed=seed)


VALIDATION_SEED = 1  # the paper set uses seed 0
VALIDATION_SIZE = 48
VALIDATION_PREFIX = "val"


def validation_toy_set(n: int = VALIDATION_SIZE) -> list[Toy]:
    """Toys for tuning, never trained on: the paper set's generator and mix of groups, another seed.

    Ids are "val_000" .. so they can never be mistaken for training toys. Every design choice is made on
    these toys (`lego-min eval --objects val-toys`), so that ycb16 stays a test set measured once.
    """
    return toy_set(n=n, seed=VALIDATION_SEED, id_prefix=VALIDATION_PREFIX)


def count_groups(toys: list[Toy]) -> dict[str | int, int]:
    """Histogram in the paper's groups: single primitives by kind, composites by number of primitives."""
    counts = {key: 0 for key in GROUP_KEYS}
    for toy in toys:
        counts[toy.primitives[0].kind if toy.n_primitives == 1 else toy.n_primitives] += 1
    return counts


def save_toys(toys: list[Toy], path) -> Path:
    """Write toys as a JSON list of toy dicts."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([t.to_dict() for t in toys], indent=1))
    return path


def load_toys(path) -> list[Toy]:
    """Read and validate a JSON list of toy dicts; errors name the toy index and field."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no toy file at {path}; write one with `lego-min toys --out {path.parent}`")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise UserError(f"{path} is not valid JSON ({error}); write it with `lego-min toys` or fix it by hand") from None
    if not isinstance(data, list):
        raise UserError(f"{path} must hold a JSON list of toy dicts, got {type(data).__name__}")
    if not data:
        raise UserError(f"{path} holds no toys: an empty list has nothing to collect, evaluate or print")
    toys = []
    for i, d in enumerate(data):
        try:
            toys.append(Toy.from_dict(d))
        except ValueError as error:
            raise UserError(f"{path}: toys[{i}]: {error}") from None
    ids = [t.toy_id for t in toys]
    if len(set(ids)) != len(ids):
        raise UserError(f"{path}: toy ids must be unique; duplicated: {sorted({i for i in ids if ids.count(i) > 1})}")
    return toys
