"""The four shape primitives of a Cézanne toy: their size ranges, sampling inside them, random rotations.

Sizes follow the paper (Sec. 3 and Table "Dimension ranges for primitive shapes"), stored in metres.
Local frames: a cuboid has length along x, width along y, height along z; cylinder and ring axes lie
along z; every primitive is centred on its local origin (its centroid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lego_min.errors import UserError

PRIMITIVE_KINDS: tuple[str, ...] = ("cuboid", "sphere", "cylinder", "ring")

# kind -> size field -> (lo, hi) in metres. The paper gives centimetres: cuboid width 2-7.2, height 1-20,
# length 2-28; sphere diameter 1-8; cylinder diameter 4-7, height 4-12; ring diameter 6-20,
# wall thickness 0.6-1.8, height 2-6.
PRIMITIVE_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "cuboid": {"length": (0.02, 0.28), "width": (0.02, 0.072), "height": (0.01, 0.20)},
    "sphere": {"diameter": (0.01, 0.08)},
    "cylinder": {"diameter": (0.04, 0.07), "height": (0.04, 0.12)},
    "ring": {"outer_diameter": (0.06, 0.20), "wall": (0.006, 0.018), "height": (0.02, 0.06)},
}

# The paper's four toy colours (one per toy), RGBA in [0, 1].
TOY_COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.84, 0.15, 0.16, 1.0),
    "green": (0.17, 0.63, 0.17, 1.0),
    "blue": (0.12, 0.40, 0.80, 1.0),
    "yellow": (0.98, 0.80, 0.10, 1.0),
}

# Specs are rounded so that a toy written to JSON and read back is bit-identical on any machine.
SIZE_DECIMALS = 6  # micrometres
QUAT_DECIMALS = 9
QUAT_NORM_TOLERANCE = 1e-4


def _fmt_range(lo: float, hi: float) -> str:
    return f"[{lo:g}, {hi:g}] m ({lo * 100:g}-{hi * 100:g} cm)"


def _finite_vector(value, length: int, where: str) -> tuple[float, ...]:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise UserError(f"{where} must be a list of {length} numbers, got {value!r}") from None
    if array.shape != (length,):
        raise UserError(f"{where} must be a list of {length} numbers, got {value!r}")
    if not np.all(np.isfinite(array)):
        raise UserError(f"{where} must be finite (no NaN or inf), got {value!r}")
    return tuple(float(x) for x in array)


def check_size(kind: str, size, where: str = "primitive") -> dict[str, float]:
    """Validate a primitive's kind and size; return the size as a plain dict of floats in metres."""
    if not isinstance(kind, str) or kind not in PRIMITIVE_RANGES:
        raise UserError(f"{where}.kind must be one of {list(PRIMITIVE_KINDS)}, got {kind!r}")
    if not isinstance(size, dict):
        raise UserError(f"{where}.size must be a dict with fields {list(PRIMITIVE_RANGES[kind])}, got {size!r}")
    ranges = PRIMITIVE_RANGES[kind]
    unknown = sorted(set(size) - set(ranges))
    if unknown:
        raise UserError(f"{where}.size has unknown field(s) {unknown}; a {kind} has exactly {list(ranges)}")
    out = {}
    for name, (lo, hi) in ranges.items():
        if name not in size:
            raise UserError(f"{where}.size.{name} is missing; a {kind} needs {list(ranges)} (metres)")
        value = size[name]
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise UserError(f"{where}.size.{name} must be a number in metres, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise UserError(f"{where}.size.{name} must be finite, got {value}; allowed {_fmt_range(lo, hi)}")
        if not lo <= value <= hi:
            raise UserError(
                f"{where}.size.{name} = {value:g} m is out of range; allowed {_fmt_range(lo, hi)} "
                "(sizes are in metres, not centimetres)"
            )
        out[name] = value
    return out


def check_quaternion(quaternion, where: str = "primitive") -> tuple[float, float, float, float]:
    """Validate a unit quaternion (w, x, y, z) (norm within 1e-4 of 1); returned as given, so specs round-trip."""
    q = np.array(_finite_vector(quaternion, 4, f"{where}.quaternion"))
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise UserError(
            f"{where}.quaternion must be a unit quaternion (w, x, y, z), got norm {norm:.6g}; "
            "divide it by its norm"
        )
    return tuple(float(x) for x in q)


@dataclass
class Primitive:
    """One primitive of a toy: its kind, size (metres) and pose in the toy frame."""

    kind: str
    size: dict[str, float]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # (w, x, y, z)
    where: str = field(default="primitive", repr=False, compare=False)  # names the field in error messages

    def __post_init__(self):
        self.size = check_size(self.kind, self.size, self.where)
        self.position = _finite_vector(self.position, 3, f"{self.where}.position")
        self.quaternion = check_quaternion(self.quaternion, self.where)

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "size": dict(self.size),
            "position": list(self.position),
            "quaternion": list(self.quaternion),
        }

    @classmethod
    def from_dict(cls, d, where: str = "primitive") -> "Primitive":
        if not isinstance(d, dict):
            raise UserError(f"{where} must be a dict with kind, size, position, quaternion; got {d!r}")
        unknown = sorted(set(d) - {"kind", "size", "position", "quaternion"})
        if unknown:
            raise UserError(f"{where} has unknown field(s) {unknown}; allowed: kind, size, position, quaternion")
        for key in ("kind", "size"):
            if key not in d:
                raise UserError(f"{where}.{key} is missing")
        return cls(
            kind=d["kind"],
            size=d["size"],
            position=d.get("position", (0.0, 0.0, 0.0)),
            quaternion=d.get("quaternion", (1.0, 0.0, 0.0, 0.0)),
            where=where,
        )

    def rotation_matrix(self) -> np.ndarray:
        return quaternion_to_matrix(self.quaternion)

    def transform(self) -> np.ndarray:
        """4x4 pose of the primitive's local frame in the toy frame."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation_matrix()
        matrix[:3, 3] = self.position
        return matrix

    def volume(self) -> float:
        return primitive_volume(self.kind, self.size)

    def contains(self, points_toy_frame, tolerance: float = 0.0) -> np.ndarray:
        """Which points (N, 3) in the toy frame lie inside this primitive (grown by `tolerance` metres)."""
        points = np.atleast_2d(np.asarray(points_toy_frame, dtype=float))
        local = (points - np.asarray(self.position)) @ self.rotation_matrix()  # R^T (p - t), row-wise
        return contains_local(self.kind, self.size, local, tolerance)


# ---------------------------------------------------------------------------------------------------------
# Geometry of one primitive in its local frame


def primitive_volume(kind: str, size: dict[str, float]) -> float:
    if kind == "cuboid":
        return size["length"] * size["width"] * size["height"]
    if kind == "sphere":
        return math.pi / 6.0 * size["diameter"] ** 3
    if kind == "cylinder":
        return math.pi / 4.0 * size["diameter"] ** 2 * size["height"]
    if kind == "ring":
        outer = size["outer_diameter"] / 2.0
        inner = outer - size["wall"]
        return math.pi * (outer**2 - inner**2) * size["height"]
    raise UserError(f"kind must be one of {list(PRIMITIVE_KINDS)}, got {kind!r}")


def contains_local(kind: str, size: dict[str, float], local, tolerance: float = 0.0) -> np.ndarray:
    """Which points (N, 3) in the primitive's local frame lie inside it."""
    p = np.atleast_2d(np.asarray(local, dtype=float))
    t = tolerance
    if kind == "cuboid":
        half = np.array([size["length"], size["width"], size["height"]]) / 2.0
        return np.all(np.abs(p) <= half + t, axis=1)
    if kind == "sphere":
        return np.linalg.norm(p, axis=1) <= size["diameter"] / 2.0 + t
    radial = np.linalg.norm(p[:, :2], axis=1)
    in_height = np.abs(p[:, 2]) <= size["height"] / 2.0 + t
    if kind == "cylinder":
        return in_height & (radial <= size["diameter"] / 2.0 + t)
    if kind == "ring":
        outer = size["outer_diameter"] / 2.0
        inner = outer - size["wall"]
        return in_height & (radial <= outer + t) & (radial >= inner - t)
    raise UserError(f"kind must be one of {list(PRIMITIVE_KINDS)}, got {kind!r}")


def sample_size(kind: str, rng: np.random.Generator) -> dict[str, float]:
    """Each dimension uniform in its range (the paper randomises each one independently)."""
    if kind not in PRIMITIVE_RANGES:
        raise UserError(f"kind must be one of {list(PRIMITIVE_KINDS)}, got {kind!r}")
    return {name: round(float(rng.uniform(lo, hi)), SIZE_DECIMALS) for name, (lo, hi) in PRIMITIVE_RANGES[kind].items()}


def sample_point_local(kind: str, size: dict[str, float], rng: np.random.Generator) -> np.ndarray:
    """A point drawn uniformly in the VOLUME of a primitive, in its local frame (3,)."""
    if kind == "cuboid":
        half = np.array([size["length"], size["width"], size["height"]]) / 2.0
        return rng.uniform(-half, half)
    if kind == "sphere":
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        # P(r < s) = (s / R)^3 for a uniform ball, so r = R * u^(1/3).
        return direction * (size["diameter"] / 2.0) * rng.uniform() ** (1.0 / 3.0)
    if kind in ("cylinder", "ring"):
        outer = size["diameter" if kind == "cylinder" else "outer_diameter"] / 2.0
        inner = 0.0 if kind == "cylinder" else outer - size["wall"]
        # Area between radii grows like r^2, so invert the CDF (r^2 - inner^2) / (outer^2 - inner^2).
        radius = math.sqrt(rng.uniform() * (outer**2 - inner**2) + inner**2)
        angle = rng.uniform(0.0, 2.0 * math.pi)
        z = rng.uniform(-size["height"] / 2.0, size["height"] / 2.0)
        return np.array([radius * math.cos(angle), radius * math.sin(angle), z])
    raise UserError(f"kind must be one of {list(PRIMITIVE_KINDS)}, got {kind!r}")


# ---------------------------------------------------------------------------------------------------------
# Rotations (quaternions are (w, x, y, z), like SAPIEN and trimesh)


def random_quaternion(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A rotation drawn uniformly from SO(3): a normalised 4-D Gaussian is uniform on the 3-sphere."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    if q[0] < 0:  # q and -q are the same rotation; keep w >= 0 so specs are canonical
        q = -q
    return tuple(float(x) for x in np.round(q, QUAT_DECIMALS))


def quaternion_to_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
