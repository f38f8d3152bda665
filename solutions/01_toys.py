# %% [markdown]
# # Chapter 1 — Cézanne toys: random objects from four primitives
#
# > *"Treat nature by means of the cylinder, the sphere, the cone."* — Paul Cézanne, quoted by the paper
#
# The LEGO paper trains a grasping policy on **250 random toys and nothing else**, then asks it to pick up
# real YCB objects it has never seen. Each toy is a random glue-up of one to five primitives — cuboids,
# spheres, cylinders and rings — with random sizes, random rotations and one of four colours (paper,
# Sec. 3). The toys are simple on purpose: they are out of distribution for every test object, yet they
# share the parts real objects are made of (handles, lids, rims, boxes, balls).
#
# In this chapter you build the toy generator that every later chapter trains on.
#
# **Objectives.** By the end you can
# - sample points *uniformly in volume* inside a sphere, a cylinder and a ring's wall (and say why the naive
#   way is wrong),
# - draw a rotation uniformly from SO(3),
# - compose a toy the paper's way: each new primitive's centroid inside an earlier primitive,
# - reproduce the paper's training-set histogram (27/35/38/47 toys of 2/3/4/5 primitives; 46/18/20/19
#   single cuboids/spheres/cylinders/rings) and scale it to other set sizes,
# - validate a toy spec with errors that name the field and the fix,
# - turn a toy into a print-ready STL (millimetres, on the bed, shrunk to fit a 256 mm printer).
#
# **Prerequisites.** numpy (arrays, `np.random.Generator`), a little probability (a CDF and its inverse),
# rotation matrices. No simulator and no GPU: everything here runs in a few seconds on a laptop.
#
# **Contents.**
# 1. The four primitives ........................................ (worked example: the cuboid)
# 2. Points uniform in volume ................................... Exercises 1.1, 1.2, 1.3
# 3. Uniform random rotations ................................... Exercise 1.4
# 4. Composing a toy ............................................ Exercise 1.5
# 5. The paper's training set ................................... Exercise 1.6
# 6. Validating a spec .......................................... Exercise 1.7
# 7. From spec to printer and simulator ......................... Exercise 1.8
# 8. Gallery, 3-D page and the assets later chapters use
#
# Run it as a script (`python chapters/01_toys.py`, or `LEGO_QUICK=1` for a smaller run), as a notebook
# (`lego-min course notebook`), and check your answers with `lego-min grade 1`. Outputs go to
# `$LEGO_DATA/ch01` (default `data/ch01`).

# %%
from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from lego_min.toys import (
    PAPER_COUNTS,
    PRIMITIVE_KINDS,
    PRIMITIVE_RANGES,
    TOY_COLORS,
    Toy,
    quaternion_to_matrix,
    sample_size,
)

BED_MM = 256.0  # the paper printed on Bambu P1P printers: a 256 mm cube (appendix "Toy Manufacturing")


# %% [markdown]
# ## 1. The four primitives
#
# The paper gives size ranges in centimetres (Sec. 3 and its appendix table); the library stores them in
# **metres**, the simulator's unit. Every primitive lives in its own *local frame*, centred on its
# centroid: a cuboid has its length along x, width along y and height along z; cylinders and rings stand
# along z. A toy places each primitive with a position and a rotation (a unit quaternion `(w, x, y, z)`,
# SAPIEN's convention) in the *toy frame*.

# %%
if __name__ == "__main__":
    print(f"{'kind':<9} {'field':<15} range (cm)")
    for kind, fields in PRIMITIVE_RANGES.items():
        for name, (lo, hi) in fields.items():
            print(f"{kind:<9} {name:<15} {lo * 100:g} - {hi * 100:g}")


# %% [markdown]
# **Worked example: a point uniformly inside a cuboid.** Each coordinate is independent and uniform on
# `[-extent/2, extent/2]`; the volume element `dx dy dz` is the same everywhere, so nothing more is needed.
# The curved primitives are where it gets interesting.


# %%
def sample_point_in_cuboid(length: float, width: float, height: float, rng: np.random.Generator) -> np.ndarray:
    """A point uniform inside a cuboid centred at the origin (length along x, width y, height z)."""
    half = np.array([length, width, height]) / 2.0
    return rng.uniform(-half, half)


# %% [markdown]
# ## 2. Points uniform in volume
#
# When a toy grows, the next primitive's centroid is drawn **inside** an earlier primitive (that is what
# keeps the toy in one piece). "Inside" should mean *uniform in volume*: every cubic millimetre of the
# parent equally likely. Using polar coordinates naively breaks this: a radius drawn uniformly in `[0, R]`
# piles points up near the centre, because a thin shell at radius `r` holds volume proportional to `r²`
# (sphere) or `r` (cylinder).
#
# The fix is **inverse-CDF sampling**. For a ball of radius R, the fraction of volume within radius s is
# `P(r < s) = (s/R)³`. Set this equal to `u ~ U(0, 1)` and solve: `r = R · u^(1/3)`. The direction must be
# uniform on the sphere: normalise a 3-D standard normal vector (the Gaussian is rotation-invariant).
#
# ### Exercise 1.1 — a point uniformly inside a sphere


# %%
def sample_point_in_sphere(diameter: float, rng: np.random.Generator) -> np.ndarray:
    """A point uniform in the volume of a ball of this diameter, centred at the origin. Returns (3,)."""
    ### BEGIN SOLUTION Exercise 1.1: sample a point uniformly inside a sphere
    ## Hint: uniform in volume means a shell at radius r must be picked in proportion to its area, r^2: invert the
    ## Hint: CDF of r.
    ## Code hint: direction = a 3-D standard normal draw divided by its norm (uniform on the unit sphere);
    ## Code hint: radius = (diameter / 2) * u ** (1 / 3) with u uniform in [0, 1).
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    radius = diameter / 2.0 * rng.uniform() ** (1.0 / 3.0)
    return direction * radius
    ### END SOLUTION


# %% [markdown]
# ### Exercise 1.2 — a point uniformly inside a cylinder
#
# Along the axis the cylinder is uniform (like a cuboid). Across it, the disc of radius R holds area
# `π s²` within radius s, so `P(r < s) = (s/R)²` and `r = R · sqrt(u)`. The angle is uniform in `[0, 2π)`.


# %%
def sample_point_in_cylinder(diameter: float, height: float, rng: np.random.Generator) -> np.ndarray:
    """A point uniform in a solid cylinder along z, centred at the origin. Returns (3,)."""
    ### BEGIN SOLUTION Exercise 1.2: sample a point uniformly inside a cylinder
    ## Hint: a disc's area grows with r^2, so the radius follows sqrt(u); height and angle are uniform on their own.
    ## Code hint: r = (diameter / 2) * sqrt(u), angle uniform in [0, 2*pi), z uniform in [-height/2, height/2].
    radius = diameter / 2.0 * math.sqrt(rng.uniform())
    angle = rng.uniform(0.0, 2.0 * math.pi)
    z = rng.uniform(-height / 2.0, height / 2.0)
    return np.array([radius * math.cos(angle), radius * math.sin(angle), z])
    ### END SOLUTION


# %% [markdown]
# ### Exercise 1.3 — a point uniformly inside a ring's wall
#
# A ring is a hollow cylinder: outer radius `R = outer_diameter / 2`, inner radius `r₀ = R - wall`. A
# point inside the ring's *bounding box* (or its hole) is not inside the ring, and would leave the next
# primitive floating in the hole. The area between `r₀` and `s` is `π (s² - r₀²)`, so
# `P(r < s) = (s² - r₀²) / (R² - r₀²)`; invert it.


# %%
def sample_point_in_ring(outer_diameter: float, wall: float, height: float, rng: np.random.Generator) -> np.ndarray:
    """A point uniform in the wall of a ring (hollow cylinder along z), centred at the origin. Returns (3,)."""
    ### BEGIN SOLUTION Exercise 1.3: sample a point uniformly inside a ring's wall
    ## Hint: a ring's wall is the disc between two radii: invert the CDF of r^2 between inner^2 and outer^2.
    ## Code hint: outer = outer_diameter / 2, inner = outer - wall;
    ## Code hint: r = sqrt(u * (outer**2 - inner**2) + inner**2); angle and z as for the cylinder.
    outer = outer_diameter / 2.0
    inner = outer - wall
    radius = math.sqrt(rng.uniform() * (outer**2 - inner**2) + inner**2)
    angle = rng.uniform(0.0, 2.0 * math.pi)
    z = rng.uniform(-height / 2.0, height / 2.0)
    return np.array([radius * math.cos(angle), radius * math.sin(angle), z])
    ### END SOLUTION


# %%
def sample_point_in_primitive(kind: str, size: dict[str, float], rng: np.random.Generator) -> np.ndarray:
    """Dispatch to the sampler of one primitive kind (local frame)."""
    if kind == "cuboid":
        return sample_point_in_cuboid(size["length"], size["width"], size["height"], rng)
    if kind == "sphere":
        return sample_point_in_sphere(size["diameter"], rng)
    if kind == "cylinder":
        return sample_point_in_cylinder(size["diameter"], size["height"], rng)
    if kind == "ring":
        return sample_point_in_ring(size["outer_diameter"], size["wall"], size["height"], rng)
    raise ValueError(f"kind must be one of {list(PRIMITIVE_KINDS)}, got {kind!r}")


# %% [markdown]
# **Check it with a picture.** Below, 4000 points in a thick ring: your sampler against the naive one that
# draws the radius uniformly in `[r₀, R]`. For a uniform-in-area sampler the histogram of radii rises
# linearly (more area at larger radius), and the radius that splits the wall's area in half,
# `sqrt((R² + r₀²) / 2)`, has half the points on each side.

# %%
if __name__ == "__main__":
    from lego_min.course.figures import in_notebook, pyplot, show  # PNG files always; inline too in a notebook
    from lego_min.paths import data_dir, quick_mode

    plt = pyplot()
    OUT = data_dir() / "ch01"
    OUT.mkdir(parents=True, exist_ok=True)
    QUICK = quick_mode()

    rng = np.random.default_rng(0)
    ring = {"outer_diameter": 0.06, "wall": 0.018, "height": 0.04}
    outer, inner = 0.03, 0.012
    ours = np.array([sample_point_in_ring(**ring, rng=rng) for _ in range(4000)])
    naive_r = rng.uniform(inner, outer, size=4000)
    naive_a = rng.uniform(0, 2 * np.pi, size=4000)
    naive = np.stack([naive_r * np.cos(naive_a), naive_r * np.sin(naive_a)], axis=1)
    median = math.sqrt((outer**2 + inner**2) / 2)

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    axes[0].scatter(ours[:, 0] * 100, ours[:, 1] * 100, s=1, color="tab:blue")
    axes[0].set_title("your sampler (top view)")
    axes[1].scatter(naive[:, 0] * 100, naive[:, 1] * 100, s=1, color="tab:red")
    axes[1].set_title("naive: r uniform (crowds the inside)")
    for ax in axes[:2]:
        ax.set_aspect("equal")
        ax.set_xlabel("x (cm)")
    axes[2].hist(np.linalg.norm(ours[:, :2], axis=1) * 100, bins=30, alpha=0.6, label="yours", color="tab:blue")
    axes[2].hist(naive_r * 100, bins=30, alpha=0.6, label="naive", color="tab:red")
    axes[2].axvline(median * 100, color="k", lw=1, ls="--", label="half-area radius")
    axes[2].set_xlabel("radius (cm)")
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    show(fig, OUT / "ring_sampling.png", dpi=100)
    inside = np.mean(np.linalg.norm(ours[:, :2], axis=1) < median)
    print(f"fraction below the half-area radius: yours {inside:.3f}, naive {np.mean(naive_r < median):.3f} "
          f"(uniform in area: 0.5) -> {OUT / 'ring_sampling.png'}")


# %% [markdown]
# ## 3. Uniform random rotations
#
# "Each primitive is also assigned a random 3D rotation" (Sec. 3). Random Euler angles are *not* uniform
# over rotations: they over-sample orientations near the poles. A clean way to get the uniform (Haar)
# distribution: a 4-D standard normal vector, normalised, is uniform on the unit 3-sphere, and unit
# quaternions on the 3-sphere map uniformly onto SO(3). `q` and `-q` are the same rotation; keep `w ≥ 0`
# so every rotation has one spelling.
#
# ### Exercise 1.4 — a uniform random rotation


# %%
def random_rotation_quaternion(rng: np.random.Generator) -> np.ndarray:
    """A unit quaternion (w, x, y, z) with w >= 0, uniformly distributed over 3-D rotations. Returns (4,)."""
    ### BEGIN SOLUTION Exercise 1.4: draw a rotation uniformly from SO(3)
    ## Hint: a unit quaternion drawn from an isotropic 4-D Gaussian is uniform on SO(3); q and -q are one rotation.
    ## Code hint: q = rng.normal(size=4); divide by its norm; flip the sign of q if q[0] < 0.
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q
    ### END SOLUTION


# %% [markdown]
# A quick check: rotate the z axis by many random rotations. For uniform rotations the rotated axis is
# uniform on the sphere, so (Archimedes) its z component is uniform on `[-1, 1]`.

# %%
if __name__ == "__main__":
    z_axis = np.array([quaternion_to_matrix(random_rotation_quaternion(rng))[:, 2] for _ in range(4000)])
    euler = rng.uniform(0, 2 * np.pi, size=(4000, 3))
    euler_z = np.cos(euler[:, 1] / 2)  # ZYZ with all three angles uniform: beta in [0, pi), z = cos(beta)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.hist(z_axis[:, 2], bins=25, alpha=0.6, label="quaternion (uniform)", density=True)
    ax.hist(euler_z, bins=25, alpha=0.6, label="uniform Euler angles", density=True)
    ax.set_xlabel("z component of the rotated z axis")
    ax.legend(fontsize=8)
    fig.tight_layout()
    show(fig, OUT / "rotations.png", dpi=100)
    print(f"rotated z axis: mean {z_axis[:, 2].mean():+.3f}, fraction in [0, 0.5]: "
          f"{np.mean((z_axis[:, 2] >= 0) & (z_axis[:, 2] <= 0.5)):.3f} (uniform: 0.25)")


# %% [markdown]
# ## 4. Composing a toy
#
# The paper's recipe (Sec. 3, "Generating Cézanne Toys"):
# 1. choose the number of primitives (1-5) and their kinds, with repetition;
# 2. randomise each primitive's dimensions (uniform in its range — `lego_min.toys.sample_size` does it);
# 3. put the first primitive at the origin;
# 4. for each later primitive, pick one of the **earlier** primitives uniformly (its *parent*) and put the
#    new centroid at a uniform point inside the parent. The parent is rotated and moved, so map the point
#    from the parent's local frame to the toy frame: `p_toy = R_parent @ p_local + t_parent`;
# 5. give every primitive its own uniform random rotation.
#
# ### Exercise 1.5 — compose a toy from primitives


# %%
def compose_toy(
    kinds: list[str],
    rng: np.random.Generator,
    sample_point: Callable | None = None,
    random_rotation: Callable | None = None,
) -> tuple[list[dict], list[int | None]]:
    """Sizes, positions and rotations for primitives of these kinds, assembled the paper's way.

    Returns (primitives, parents): primitives are dicts {"kind", "size", "position" (3,), "quaternion" (4,)}
    in the toy frame; parents[i] is the index of the earlier primitive whose volume holds primitive i's
    centroid (None for the first). `sample_point(kind, size, rng)` and `random_rotation(rng)` default to
    this chapter's functions.
    """
    sample_point = sample_point_in_primitive if sample_point is None else sample_point
    random_rotation = random_rotation_quaternion if random_rotation is None else random_rotation
    primitives: list[dict] = []
    parents: list[int | None] = []
    for i, kind in enumerate(kinds):
        size = sample_size(kind, rng)
        ### BEGIN SOLUTION Exercise 1.5: compose a toy: each centroid inside an earlier primitive, random rotations
        ## Hint: each new primitive's centroid is a uniform point inside a randomly chosen earlier primitive, in
        ## Hint: world coordinates.
        ## Code hint: i == 0: position (0, 0, 0), parent None. Otherwise parent = int(rng.integers(i)) (an index),
        ## Code hint: p = primitives[parent], and position = quaternion_to_matrix(p["quaternion"])
        ## Code hint: @ sample_point(p["kind"], p["size"], rng) + p["position"]. Then quaternion = random_rotation(rng).
        if i == 0:
            parent, position = None, np.zeros(3)
        else:
            parent = int(rng.integers(i))
            p = primitives[parent]
            local = np.asarray(sample_point(p["kind"], p["size"], rng), dtype=float)
            position = quaternion_to_matrix(p["quaternion"]) @ local + np.asarray(p["position"])
        quaternion = np.asarray(random_rotation(rng), dtype=float)
        ### END SOLUTION
        primitives.append({"kind": kind, "size": size, "position": position, "quaternion": quaternion})
        parents.append(parent)
    return primitives, parents


# %%
def toy_from_parts(toy_id: str, color: str, primitives: list[dict], seed: int = 0) -> Toy:
    """A validated lego_min Toy from composed primitive dicts (numpy arrays become plain lists)."""
    spec = [{**p, "position": [float(x) for x in p["position"]], "quaternion": [float(x) for x in p["quaternion"]]}
            for p in primitives]
    return Toy.from_dict({"toy_id": toy_id, "seed": seed, "color": color, "primitives": spec})


# %% [markdown]
# Let's build a few toys with *your* functions and look at them. `Toy.from_dict` validates them, including
# the rule that every later centroid lies inside an earlier primitive.

# %%
if __name__ == "__main__":
    from lego_min.toys.pictures import draw_toy

    rng = np.random.default_rng(1)
    colors = list(TOY_COLORS)
    mine = []
    for n in range(1, 6):
        for j in range(2 if QUICK else 3):
            kinds = [PRIMITIVE_KINDS[k] for k in rng.integers(len(PRIMITIVE_KINDS), size=n)]
            parts, parents = compose_toy(kinds, rng)
            mine.append(toy_from_parts(f"mine_{n}_{j}", colors[int(rng.integers(4))], parts))
    per_row = len(mine) // 5
    fig = plt.figure(figsize=(max(6.0, 2.0 * per_row), 10))
    for i, toy in enumerate(mine):
        ax = fig.add_subplot(5, per_row, i + 1, projection="3d")
        draw_toy(ax, toy)
    fig.suptitle("your compose_toy, rows: 1-5 primitives")
    fig.tight_layout()
    show(fig, OUT / "my_toys.png", dpi=90)
    print(f"{len(mine)} toys from compose_toy -> {OUT / 'my_toys.png'}")


# %% [markdown]
# ## 5. The paper's training set
#
# The paper does not sample the number of primitives uniformly: its 250 toys are 103 single primitives
# (46 cuboids, 18 spheres, 20 cylinders, 19 rings) and 27, 35, 38 and 47 toys of 2, 3, 4 and 5 primitives.
# `lego_min.toys.PAPER_COUNTS` holds these groups. The scaling and ablation studies need sets of other sizes
# with **the same proportions**. Multiplying by `n / 250` gives fractions; rounding each one separately can
# miss the total. The *largest-remainder* method fixes that: take the floors, then give the leftover toys
# one each to the groups with the largest fractional parts (ties: the group listed first).
#
# ### Exercise 1.6 — scale the paper's histogram to n toys


# %%
def scale_counts(counts: dict, n: int) -> dict:
    """Group counts summing to n, proportional to `counts` (largest remainder; ties go to the earlier key)."""
    total = sum(counts.values())
    if total <= 0 or n < 0:
        raise ValueError(f"need positive counts and n >= 0, got total {total} and n {n}")
    ### BEGIN SOLUTION Exercise 1.6: scale the paper's toy histogram to n toys (largest remainder)
    ## Hint: scale every count, keep the integer parts, then hand the missing units to the largest fractional parts.
    ## Code hint: exact[k] = n * counts[k] / total; start from floor(exact[k]);
    ## Code hint: sort the keys by (-(exact - floor), position in counts) and add 1 to the first n - sum(floors).
    keys = list(counts)
    exact = {k: n * counts[k] / total for k in keys}
    out = {k: math.floor(exact[k]) for k in keys}
    leftover = n - sum(out.values())
    for k in sorted(keys, key=lambda k: (-(exact[k] - out[k]), keys.index(k)))[:leftover]:
        out[k] += 1
    return out
    ### END SOLUTION


# %%
if __name__ == "__main__":
    from lego_min.toys import count_groups, paper_toy_set, toy_set

    paper = paper_toy_set()
    assert count_groups(paper) == PAPER_COUNTS
    sizes = (25, 50, 100, 250)
    labels = [str(k) if isinstance(k, str) else f"{k} prims" for k in PAPER_COUNTS]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    width = 0.8 / len(sizes)
    for j, n in enumerate(sizes):
        scaled = scale_counts(PAPER_COUNTS, n)
        assert sum(scaled.values()) == n
        ax.bar(np.arange(len(labels)) + j * width, list(scaled.values()), width, label=f"n = {n}")
    ax.set_xticks(np.arange(len(labels)) + 0.4 - width / 2, labels)
    ax.set_ylabel("toys")
    ax.set_title("the paper's toy histogram, scaled (single primitives by kind, then composites)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    show(fig, OUT / "histogram.png", dpi=100)
    print("n = 100:", scale_counts(PAPER_COUNTS, 100), "->", OUT / "histogram.png")
    # The library's toy_set uses the same rule; smaller sets are nested in bigger ones (same seed).
    print("toy_set(n=100) groups:", count_groups(toy_set(n=100)))


# %% [markdown]
# ## 6. Validating a spec
#
# Toy specs travel: to JSON files, to the simulator, to the printer farm, to other people. A spec with a
# ring wall of `3` (centimetres typed where metres were meant) or a `NaN` from a bug should be stopped at the
# door with a message that says **which field**, **what is allowed**, and **how to fix it** — e.g.
# `primitives[2].size.wall = 3 m is out of range; allowed [0.006, 0.018] m`. `lego_min.toys.Toy.from_dict`
# does this for the whole toy; you write the check for one primitive's size.
#
# ### Exercise 1.7 — validate a primitive's size


# %%
def check_primitive_size(kind: str, size: dict, where: str = "primitive") -> dict[str, float]:
    """Return `size` as floats if it is valid for `kind`; else raise ValueError naming f"{where}.size.<field>".

    Rules: kind in PRIMITIVE_RANGES; exactly the kind's fields (no missing, no unknown); every value a real
    number (not bool, not str), finite, inside its (lo, hi) range in metres. Messages name the field and the
    allowed range or fields.
    """
    ### BEGIN SOLUTION Exercise 1.7: validate a primitive's size with errors that name the field
    ## Hint: check the kind first, then that the size has exactly the kind's fields, then each value: a real finite
    ## Hint: number in range.
    ## Code hint: unknown kind -> f"{where}.kind must be one of [...]"; then compare set(size) with the kind's fields;
    ## Code hint: for each field: isinstance(v, bool) or not isinstance(v, (int, float)) -> error; math.isfinite;
    ## Code hint: lo <= v <= hi, else f"{where}.size.{name} = {v} m is out of range; allowed [{lo}, {hi}] m".
    if kind not in PRIMITIVE_RANGES:
        raise ValueError(f"{where}.kind must be one of {list(PRIMITIVE_RANGES)}, got {kind!r}")
    ranges = PRIMITIVE_RANGES[kind]
    if not isinstance(size, dict):
        raise ValueError(f"{where}.size must be a dict with fields {list(ranges)}, got {size!r}")
    unknown = sorted(set(size) - set(ranges))
    if unknown:
        raise ValueError(f"{where}.size has unknown field(s) {unknown}; a {kind} has {list(ranges)}")
    out = {}
    for name, (lo, hi) in ranges.items():
        if name not in size:
            raise ValueError(f"{where}.size.{name} is missing; a {kind} needs {list(ranges)}")
        value = size[name]
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f"{where}.size.{name} must be a number in metres, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"{where}.size.{name} must be finite, got {value}; allowed [{lo}, {hi}] m")
        if not lo <= value <= hi:
            raise ValueError(f"{where}.size.{name} = {value} m is out of range; allowed [{lo}, {hi}] m")
        out[name] = float(value)
    return out
    ### END SOLUTION


# %%
if __name__ == "__main__":
    for bad in ({"outer_diameter": 0.1, "wall": 3.0, "height": 0.03},
                {"outer_diameter": 0.1, "wall": float("nan"), "height": 0.03},
                {"outer_diameter": 0.1, "height": 0.03}):
        try:
            check_primitive_size("ring", bad, where="primitives[2]")
        except ValueError as error:
            print("rejected:", error)
    # The library applies the same kind of checks to whole toys, including the connection rule:
    bad_toy = paper[130].to_dict()
    bad_toy["primitives"][1]["position"] = [1.0, 0.0, 0.0]
    try:
        Toy.from_dict(bad_toy)
    except ValueError as error:
        print("rejected:", error)


# %% [markdown]
# ## 7. From spec to printer and simulator
#
# The paper 3-D printed all 250 toys in PLA (appendix "Toy Manufacturing"). A slicer wants an STL in
# **millimetres**, resting **on the bed** (lowest point at z = 0), and small enough for the build volume —
# the paper had to shrink some five-primitive toys by 20% to fit the 256 mm cube. Thin ring walls snapped
# when the prints came off the bed, so it is worth reporting walls thinner than about 1.2 mm after scaling.
#
# `lego_min.toys.export_stl` does the whole job: it rests the toy on its lowest stable face (the convex-hull
# face nearest the centre of mass), turns it about z to fit the square bed best, then scales and moves it.
# You write the last step.
#
# ### Exercise 1.8 — scale a mesh to fit the bed and put it on the bed


# %%
def fit_to_bed(vertices_mm: np.ndarray, bed_mm: float = BED_MM) -> tuple[np.ndarray, float]:
    """Shrink (never enlarge) vertices (N, 3) in mm so the largest extent is <= bed_mm, then move them so the
    lowest point is at z = 0 and the bounding box is centred at x = y = 0. Returns (new vertices, scale)."""
    if not bed_mm > 0:
        raise ValueError(f"bed_mm must be positive, got {bed_mm}")
    ### BEGIN SOLUTION Exercise 1.8: scale a toy mesh to fit the print bed and rest it at z = 0
    ## Hint: shrink (never enlarge) uniformly until the longest side fits the bed, then move the box to rest centred
    ## Hint: on z = 0.
    ## Code hint: extent = vertices.max(0) - vertices.min(0); scale = min(1, bed_mm / extent.max());
    ## Code hint: scale about the origin, then subtract (centre_x, centre_y, min_z) of the scaled box.
    v = np.asarray(vertices_mm, dtype=float)
    extent = v.max(axis=0) - v.min(axis=0)
    scale = min(1.0, bed_mm / float(extent.max()))
    v = v * scale
    low, high = v.min(axis=0), v.max(axis=0)
    v = v - np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, low[2]])
    return v, scale
    ### END SOLUTION


# %%
if __name__ == "__main__":
    from lego_min.toys import export_stl, toy_mesh
    from lego_min.toys.meshes import stable_rest_transform

    biggest = max(paper[-47:], key=lambda t: float(np.max(toy_mesh(t).extents)))
    mesh = toy_mesh(biggest)
    mesh.apply_scale(1000.0)
    mesh.apply_transform(stable_rest_transform(mesh))
    yours, your_scale = fit_to_bed(mesh.vertices)
    report = export_stl(biggest, OUT / "stl_check" / f"{biggest.toy_id}.stl")
    print(f"{biggest.toy_id}: {np.round(np.ptp(mesh.vertices, axis=0), 1)} mm -> scale yours {your_scale:.3f}, "
          f"library {report.scale:.3f}; your min z {yours[:, 2].min():.3g} mm")


# %% [markdown]
# ## 8. Gallery, 3-D page and the assets later chapters use
#
# `lego_min.toys.make_toy_assets` writes everything in one call (the same as `lego-min toys`):
# - `toys.json` — the specs (`lego_min.toys.load_toys` reads and validates them),
# - `stl/<toy_id>.stl` — print-ready, with `print_report.json` (scales, thin walls, PLA mass),
# - `meshes/<toy_id>.obj` — metres, toy frame: what chapter 2 loads into the simulator,
# - `properties.json` — mass, centre of mass, inertia (solid PLA, 1240 kg/m³) and bounds per toy, plus
#   `printed_mass`: the paper printed with 10% infill and two 0.62 mm walls, so a real toy weighs about a
#   quarter of the solid one,
# - `gallery.png` — toys grouped by number of primitives, and `scene.html` — a meshcat 3-D page that
#   opens offline in any browser (drag to orbit).
#
# In quick mode we write 30 toys (same code path); otherwise all 250.

# %%
if __name__ == "__main__":
    from lego_min.toys.assets import make_toy_assets

    toys = toy_set(n=30) if QUICK else paper
    started = time.perf_counter()
    paths = make_toy_assets(OUT / "toys", toys, gallery_max=6 if QUICK else 8, scene_max=15 if QUICK else 25)
    print(f"{len(toys)} toys written in {time.perf_counter() - started:.1f} s")
    for name, path in paths.items():
        print(f"  {name:<13} {path}")
    if in_notebook():
        from IPython.display import Image, display

        display(Image(filename=str(paths["gallery"])))

# %% [markdown]
# ## What you built, and what comes next
#
# You can now sample the paper's toys from a seed, check them, and make them printable. In chapter 2 the
# same specs become rigid bodies in ManiSkill (with their PLA mass and inertia), and a motion planner
# collects the grasp demonstrations the policy learns from.
#
# **Going further.** (a) Sample the *parent* proportionally to volume instead of uniformly: how do the toys
# change? (b) The paper reports that ablating spheres hurts most (appendix table "Primitive removed"):
# `toy_set(exclude_kind="sphere")` builds that training set. (c) Print one: `lego-min toys --set 5`.

# %% [markdown]
# ## Questions
#
# Answer each in a few sentences after *Your answer:* (in a notebook, double-click this cell to edit it).
# The reference answers are in `solutions/`.
#
# **Q1.** Why does drawing the radius uniformly (r = R * u) not give points uniform in a sphere's volume, and what
# does it do instead?
#
# ### BEGIN ANSWER
# The volume of a thin shell at radius r grows like r^2 dr, so a uniform point must land at large radii far more
# often than at small ones. With r = R * u half the points fall inside R/2, a ball that holds only 1/8 of the
# volume: the samples crowd the centre. Inverting the CDF r^3 / R^3 gives r = R * u^(1/3).
# ### END ANSWER
#
# **Q2.** What would change if each new primitive's centroid were placed on an earlier primitive's surface instead
# of inside it?
#
# ### BEGIN ANSWER
# Two primitives could then meet at a single point or a thin edge: the toy would be a set of parts that only
# touch, not one solid. Its union would not be connected in any useful sense, the printed toy would snap at the
# joint, and in simulation the grasp could hold one part while the rest hangs by an edge that is not physical.
# Inside the earlier primitive, the overlap is a volume, so the toy is one connected solid.
# ### END ANSWER
#
# **Q3.** Why does the paper fix the histogram of primitive counts instead of drawing each toy's count uniformly
# from 1 to 5?
#
# ### BEGIN ANSWER
# The set is a design choice the experiments depend on: how many single primitives (which teach the basic shapes)
# and how many composites (which teach handles, rims and boxes) the policy sees. Fixing the counts makes sets of
# different sizes comparable (exercise 1.6 keeps the proportions), and the paper's complexity ablation shows the
# mix matters for the zero-shot rate.
# ### END ANSWER
