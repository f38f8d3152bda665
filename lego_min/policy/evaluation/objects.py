"""What an object name means in an evaluation: 'ycb16' (the test set), 'val-toys' (the validation toys),
'val-objects' (the everyday validation objects), 'toys' (the policy's training toys) or single ids, and the
sim's ObjectSpec for each."""

from __future__ import annotations

import json
from pathlib import Path

from lego_min.errors import UserError
from lego_min.policy.evaluation.protocol import EVERYDAY_PREFIX, VALIDATION_EVERYDAY, VALIDATION_OBJECTS


def _default_toys_path() -> Path:
    from lego_min.paths import data_dir

    return data_dir() / "toys" / "toys.json"


def everyday_ids() -> list[str]:
    """The validation objects' ids ('val:<id>'), with a clear error when they have not been prepared."""
    from lego_min.paths import val_objects_dir
    from lego_min.sim.objects import ycb16_ids

    folder = val_objects_dir()
    if not (folder / "manifest.json").is_file():
        raise FileNotFoundError(
            f"no validation objects in {folder} (manifest.json missing): prepare them with "
            "`python scripts/prepare_val_objects.py` (or point LEGO_VAL_OBJECTS at a folder that has them)."
        )
    return [EVERYDAY_PREFIX + i for i in ycb16_ids(folder)]


def may_name_training_toys(names) -> bool:
    """Whether a name could be a toy of the policy's own training set ('toys', or an id that is neither a named
    set, a ycb16 object nor a validation object), so the evaluation must find those toys."""
    from lego_min.sim.objects import ycb16_ids

    known = {"ycb16", VALIDATION_OBJECTS, VALIDATION_EVERYDAY, *ycb16_ids()}
    return any(n == "toys" or not (n in known or n.startswith(EVERYDAY_PREFIX)) for n in names)


def resolve_objects(names: tuple[str, ...] | list[str], toys_path: Path | None = None) -> list[str]:
    """Expand 'ycb16' / 'val-toys' / 'val-objects' / 'toys' and check explicit ids; returns object ids (toys as
    'toy:<toy_id>', validation objects as 'val:<id>')."""
    from lego_min.sim.objects import ycb16_ids
    from lego_min.toys import validation_toy_set

    ycb = list(ycb16_ids())
    ids: list[str] = []
    toys = None
    for name in names:
        if name == "ycb16":
            ids += ycb
        elif name == VALIDATION_OBJECTS:
            ids += [f"toy:{t.toy_id}" for t in validation_toy_set()]
        elif name == VALIDATION_EVERYDAY:
            ids += everyday_ids()
        elif name.startswith(EVERYDAY_PREFIX):
            known = everyday_ids()
            if name not in known:
                raise UserError(f"unknown validation object {name!r}; choose one of {known} or 'val-objects'")
            ids.append(name)
        elif name == "toys":
            toys = toys if toys is not None else _load_toys(toys_path)
            ids += [f"toy:{t.toy_id}" for t in toys]
        elif name in ycb:
            ids.append(name)
        else:
            toys = toys if toys is not None else _load_toys(toys_path, missing_ok=True)
            toy_id = name.removeprefix("toy:")
            if any(t.toy_id == toy_id for t in [*toys, *validation_toy_set()]):
                ids.append(f"toy:{toy_id}")
            else:
                raise UserError(
                    f"unknown object {name!r}: use 'ycb16', 'val-toys', 'val-objects', 'toys', a ycb16 id ({', '.join(ycb[:3])}, ...) "
                    f"or a toy id from {toys_path or _default_toys_path()}"
                )
    if not ids:
        raise UserError("no objects to evaluate: pass --objects ycb16, toys or object ids")
    return list(dict.fromkeys(ids))  # keep order, drop repeats


def training_toys(checkpoint: Path) -> list:
    """The toys a policy was trained on, read from its demo dataset (found through the feature cache)."""
    from lego_min.policy.checkpoint import read_config
    from lego_min.toys import Toy

    cache = read_config(checkpoint).get("features", {}).get("cache")
    trajectories = Path(cache).parent.parent / "trajectories.json" if cache else None
    if trajectories is None or not trajectories.exists():
        return []
    toys = {}
    for episode in json.loads(trajectories.read_text()).get("episodes", []):
        toy = episode.get("env_kwargs", {}).get("obj", {}).get("toy")
        if toy and toy["toy_id"] not in toys:
            toys[toy["toy_id"]] = Toy.from_dict(toy)
    return list(toys.values())


def _load_toys(toys_path: Path | None, missing_ok: bool = False):
    from lego_min.toys import load_toys

    path = Path(toys_path) if toys_path else _default_toys_path()
    if not path.exists():
        if missing_ok:
            return []
        raise FileNotFoundError(f"no toys file at {path}: run `lego-min toys` first or pass --toys-path")
    return load_toys(path)


def object_spec(object_id: str, toys_path: Path | None = None):
    """The sim's ObjectSpec for an id from `resolve_objects`."""
    from lego_min.sim.objects import ObjectSpec

    if object_id.startswith("toy:"):
        from lego_min.toys import VALIDATION_PREFIX, validation_toy_set

        toy_id = object_id.removeprefix("toy:")
        toys = validation_toy_set() if toy_id.startswith(VALIDATION_PREFIX + "_") else _load_toys(toys_path)
        toy = next((t for t in toys if t.toy_id == toy_id), None)
        if toy is None:
            raise UserError(f"toy {toy_id!r} is not in {toys_path or _default_toys_path()}")
        return ObjectSpec.toy(toy)
    if object_id.startswith(EVERYDAY_PREFIX):  # a validation object: ycb16's format in another folder
        from lego_min.paths import val_objects_dir

        return ObjectSpec.ycb(object_id.removeprefix(EVERYDAY_PREFIX), root=val_objects_dir())
    return ObjectSpec.ycb(object_id)
