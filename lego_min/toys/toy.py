"""A Cézanne toy: 1 to 5 primitives glued together, one colour, sampled deterministically from a seed.

The paper's recipe (Sec. 3, "Generating Cézanne Toys"): choose 1-5 primitives of the four types (with
repetition), randomise their dimensions, put the first at the origin and the centroid of each later one at
a random point inside a previously placed primitive, give every primitive a random 3-D rotation, and colour
the toy red, green, blue or yellow.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lego_min.errors import UserError
from lego_min.toys.primitives import (
    PRIMITIVE_KINDS,
    SIZE_DECIMALS,
    TOY_COLORS,
    Primitive,
    random_quaternion,
    sample_point_local,
    sample_size,
)

MIN_PRIMITIVES, MAX_PRIMITIVES = 1, 5
# A later primitive's centroid may sit this far outside its parent (JSON specs are rounded to micrometres).
CONNECT_TOLERANCE = 1e-5


@dataclass
class Toy:
    """A toy spec: plain data, validated on construction, JSON-ready via to_dict / from_dict."""

    toy_id: str
    seed: int
    color: str
    primitives: list[Primitive] = field(default_factory=list)

    def __post_init__(self):
        if not isinstance(self.toy_id, str) or not self.toy_id:
            raise UserError(f"toy_id must be a non-empty string, got {self.toy_id!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise UserError(f"seed must be a non-negative integer, got {self.seed!r}")
        self.seed = int(self.seed)
        if self.color not in TOY_COLORS:
            raise UserError(f"color must be one of {list(TOY_COLORS)}, got {self.color!r}")
        if not isinstance(self.primitives, (list, tuple)):
            raise UserError(f"primitives must be a list of 1-5 primitives, got {type(self.primitives).__name__}")
        if not MIN_PRIMITIVES <= len(self.primitives) <= MAX_PRIMITIVES:
            raise UserError(
                f"primitives must hold {MIN_PRIMITIVES} to {MAX_PRIMITIVES} primitives, got {len(self.primitives)}"
            )
        self.primitives = list(self.primitives)
        for i, p in enumerate(self.primitives):
            if not isinstance(p, Primitive):
                raise UserError(f"primitives[{i}] must be a Primitive, got {type(p).__name__}")
            if i and not any(q.contains(p.position, CONNECT_TOLERANCE)[0] for q in self.primitives[:i]):
                raise UserError(
                    f"primitives[{i}].position {p.position} is not inside any earlier primitive, so the toy "
                    "would fall apart; place each centroid inside primitives[0..i-1]"
                )

    @property
    def n_primitives(self) -> int:
        return len(self.primitives)

    @property
    def kinds(self) -> list[str]:
        return [p.kind for p in self.primitives]

    @property
    def rgba(self) -> tuple[float, float, float, float]:
        return TOY_COLORS[self.color]

    def to_dict(self) -> dict:
        return {
            "toy_id": self.toy_id,
            "seed": self.seed,
            "color": self.color,
            "primitives": [p.to_dict() for p in self.primitives],
        }

    @classmethod
    def from_dict(cls, d) -> "Toy":
        if not isinstance(d, dict):
            raise UserError(f"a toy must be a dict with toy_id, seed, color, primitives; got {type(d).__name__}")
        missing = [k for k in ("toy_id", "seed", "color", "primitives") if k not in d]
        if missing:
            raise UserError(f"toy is missing field(s) {missing}")
        unknown = sorted(set(d) - {"toy_id", "seed", "color", "primitives"})
        if unknown:
            raise UserError(f"toy has unknown field(s) {unknown}; allowed: toy_id, seed, color, primitives")
        raw = d["primitives"]
        if not isinstance(raw, list):
            raise UserError(f"primitives must be a list of 1-5 primitive dicts, got {type(raw).__name__}")
        primitives = [Primitive.from_dict(p, where=f"primitives[{i}]") for i, p in enumerate(raw)]
        return cls(toy_id=d["toy_id"], seed=d["seed"], color=d["color"], primitives=primitives)


def toy_rng(seed: int) -> np.random.Generator:
    """The toy's own random stream: PCG64 from the seed, identical on every machine."""
    return np.random.Generator(np.random.PCG64(seed))


def sample_toy(
    seed: int,
    n_primitives: int | None = None,
    kinds: tuple[str, ...] | list[str] | None = None,
    color: str | None = None,
    toy_id: str | None = None,
) -> Toy:
    """Sample one toy from `seed`. `kinds` restricts the primitive types; `color` fixes the colour.

    The draws always happen in the same order (count, colour, then per primitive: kind, size, parent,
    centroid, rotation), so fixing `color` keeps the shape and fixing `n_primitives` keeps the colour.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise UserError(f"seed must be a non-negative integer, got {seed!r}")
    kinds = tuple(PRIMITIVE_KINDS if kinds is None else kinds)
    if not kinds or any(k not in PRIMITIVE_KINDS for k in kinds):
        raise UserError(f"kinds must be a non-empty subset of {list(PRIMITIVE_KINDS)}, got {list(kinds)}")
    if n_primitives is not None and not (
        isinstance(n_primitives, (int, np.integer)) and MIN_PRIMITIVES <= n_primitives <= MAX_PRIMITIVES
    ):
        raise UserError(f"n_primitives must be an integer from {MIN_PRIMITIVES} to {MAX_PRIMITIVES}, got {n_primitives!r}")
    if color is not None and color not in TOY_COLORS:
        raise UserError(f"color must be one of {list(TOY_COLORS)} or None, got {color!r}")

    rng = toy_rng(int(seed))
    drawn_n = int(rng.integers(MIN_PRIMITIVES, MAX_PRIMITIVES + 1))
    drawn_color = list(TOY_COLORS)[int(rng.integers(len(TOY_COLORS)))]
    n = drawn_n if n_primitives is None else int(n_primitives)

    primitives: list[Primitive] = []
    for i in range(n):
        kind = kinds[int(rng.integers(len(kinds)))]
        size = sample_size(kind, rng)
        parent_index = int(rng.integers(i)) if i else None
        if parent_index is None:
            position = np.zeros(3)
        else:
            parent = primitives[parent_index]
            local = sample_point_local(parent.kind, parent.size, rng)
            position = parent.rotation_matrix() @ local + np.asarray(parent.position)
        quaternion = random_quaternion(rng)
        position = tuple(float(x) for x in np.round(position, SIZE_DECIMALS) + 0.0)  # +0.0 turns -0.0 into 0.0
        primitives.append(Primitive(kind, size, position, quaternion, where=f"primitives[{i}]"))

    return Toy(
        toy_id=toy_id if toy_id is not None else f"toy_seed{int(seed)}",
        seed=int(seed),
        color=drawn_color if color is None else color,
        primitives=primitives,
    )
