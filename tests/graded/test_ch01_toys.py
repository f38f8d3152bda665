"""Graded tests for chapter 1: sampling inside primitives, rotations, composing toys, sets, validation, STL."""

import math

import numpy as np
import pytest

from lego_min.toys import (
    PAPER_COUNTS,
    PRIMITIVE_RANGES,
    Primitive,
    quaternion_to_matrix,
    random_quaternion,
    sample_point_local,
)

N = 5000
# Binomial(5000, 0.5) has a standard deviation of 0.0071: 0.025 is 3.5 sigma, while every wrong radius
# law used below misses 0.5 by 0.05 or more.
TOL = 0.025


@pytest.fixture(scope="module")
def ch(load_chapter):
    return load_chapter(1)


def _draw(fn, *args, seed=0, n=N):
    rng = np.random.default_rng(seed)
    points = np.array([np.asarray(fn(*args, rng), dtype=float) for _ in range(n)])
    assert points.shape == (n, 3), f"expected one point of shape (3,) per call, got {points.shape[1:]}"
    return points


# --- 1.1 sphere -----------------------------------------------------------------------------------------


@pytest.mark.ex1_1
@pytest.mark.points(1)
def test_sphere_points_stay_inside(ch):
    pts = _draw(ch.sample_point_in_sphere, 0.08)
    assert np.all(np.linalg.norm(pts, axis=1) <= 0.04 + 1e-12), "a point fell outside the ball"


@pytest.mark.ex1_1
@pytest.mark.points(1)
def test_sphere_points_uniform_in_volume(ch):
    pts = _draw(ch.sample_point_in_sphere, 0.08, seed=1)
    r = np.linalg.norm(pts, axis=1)
    # Half the ball's volume lies within R / 2^(1/3); a radius uniform in [0, R] puts 79% there.
    assert abs(np.mean(r < 0.04 / 2 ** (1 / 3)) - 0.5) < TOL, "radii are not distributed as R * u^(1/3)"
    assert abs(np.mean(r < 0.02) - 0.125) < 0.015  # an eighth of the volume within half the radius
    assert np.all(np.abs(pts.mean(axis=0)) < 0.0015), "points are not centred on the origin"
    for axis in range(3):  # isotropic: each half-space holds half the points
        assert abs(np.mean(pts[:, axis] > 0) - 0.5) < TOL


@pytest.mark.ex1_1
@pytest.mark.points(1)
def test_sphere_sampler_uses_the_rng(ch):
    a = _draw(ch.sample_point_in_sphere, 0.05, seed=7, n=20)
    b = _draw(ch.sample_point_in_sphere, 0.05, seed=7, n=20)
    assert np.array_equal(a, b), "same rng seed must give the same points: draw only from `rng`"
    assert len(np.unique(a.round(9), axis=0)) == 20


# --- 1.2 cylinder ---------------------------------------------------------------------------------------


@pytest.mark.ex1_2
@pytest.mark.points(2)
def test_cylinder_points_stay_inside(ch):
    pts = _draw(ch.sample_point_in_cylinder, 0.07, 0.12)
    assert np.all(np.linalg.norm(pts[:, :2], axis=1) <= 0.035 + 1e-12), "a point is outside the radius"
    assert np.all(np.abs(pts[:, 2]) <= 0.06 + 1e-12), "a point is beyond the caps (height is along z)"


@pytest.mark.ex1_2
@pytest.mark.points(1)
def test_cylinder_points_uniform_in_volume(ch):
    pts = _draw(ch.sample_point_in_cylinder, 0.07, 0.12, seed=2)
    r = np.linalg.norm(pts[:, :2], axis=1)
    assert abs(np.mean(r < 0.035 / math.sqrt(2)) - 0.5) < TOL, "radii are not distributed as R * sqrt(u)"
    assert abs(np.mean(np.abs(pts[:, 2]) < 0.03) - 0.5) < TOL, "z is not uniform along the axis"
    assert abs(np.mean(pts[:, 2] > 0) - 0.5) < TOL, "z must cover [-height/2, height/2] (centred cylinder)"
    angle = np.arctan2(pts[:, 1], pts[:, 0])
    assert abs(np.mean(angle > 0) - 0.5) < TOL and abs(np.mean(np.abs(angle) < np.pi / 2) - 0.5) < TOL


# --- 1.3 ring -------------------------------------------------------------------------------------------


@pytest.mark.ex1_3
@pytest.mark.points(2)
def test_ring_points_stay_inside_the_wall(ch):
    pts = _draw(ch.sample_point_in_ring, 0.2, 0.006, 0.06)
    r = np.linalg.norm(pts[:, :2], axis=1)
    assert np.all(r <= 0.1 + 1e-12), "a point is outside the ring"
    assert np.all(r >= 0.094 - 1e-12), "a point is in the hole: sample the wall, not the bounding box"
    assert np.all(np.abs(pts[:, 2]) <= 0.03 + 1e-12)


@pytest.mark.ex1_3
@pytest.mark.points(1)
def test_ring_points_uniform_in_the_wall(ch):
    # A thick ring (outer radius 3 cm, wall 1.8 cm) makes a wrong radius law obvious: drawing r uniformly
    # in [inner, outer] leaves 60% of the points below the half-area radius instead of 50%.
    outer, wall = 0.03, 0.018
    inner = outer - wall
    pts = _draw(ch.sample_point_in_ring, 2 * outer, wall, 0.04, seed=3)
    r = np.linalg.norm(pts[:, :2], axis=1)
    assert np.all((r >= inner - 1e-12) & (r <= outer + 1e-12)), "points must lie inside the wall"
    median = math.sqrt((outer**2 + inner**2) / 2)  # splits the wall's area in half
    assert abs(np.mean(r < median) - 0.5) < TOL, "radii are not uniform in area: invert (r² - r0²)/(R² - r0²)"
    assert abs(np.mean(np.abs(pts[:, 2]) < 0.01) - 0.5) < TOL and abs(np.mean(pts[:, 2] > 0) - 0.5) < TOL
    angle = np.arctan2(pts[:, 1], pts[:, 0])
    assert abs(np.mean(angle > 0) - 0.5) < TOL


# --- 1.4 rotations --------------------------------------------------------------------------------------


@pytest.mark.ex1_4
@pytest.mark.points(2)
def test_rotation_is_a_canonical_unit_quaternion(ch):
    rng = np.random.default_rng(4)
    qs = np.array([np.asarray(ch.random_rotation_quaternion(rng), dtype=float) for _ in range(500)])
    assert qs.shape == (500, 4)
    assert np.allclose(np.linalg.norm(qs, axis=1), 1.0, atol=1e-9), "quaternions must have norm 1"
    assert np.all(qs[:, 0] >= 0), "keep w >= 0 (q and -q are the same rotation)"


@pytest.mark.ex1_4
@pytest.mark.points(1)
def test_rotations_are_uniform_over_so3(ch):
    rng = np.random.default_rng(5)
    mats = np.array([quaternion_to_matrix(ch.random_rotation_quaternion(rng)) for _ in range(N)])
    # Haar measure: the mean rotation matrix is 0, and the rotated z axis is uniform on the sphere, so its
    # z component is uniform on [-1, 1] (Archimedes). Uniform Euler angles fail the second check.
    assert np.abs(mats.mean(axis=0)).max() < 0.04, "rotations are biased towards some orientation"
    z = mats[:, 2, 2]
    assert abs(np.mean((z >= 0) & (z <= 0.5)) - 0.25) < 0.02
    assert abs(np.mean(np.abs(z) > 0.9) - 0.1) < 0.015, "rotated z axes crowd the poles"
    x = mats[:, 0, 0]
    assert abs(np.mean(np.abs(x) < 0.5) - 0.5) < TOL


# --- 1.5 composing a toy --------------------------------------------------------------------------------


def _as_primitives(parts):
    return [Primitive(p["kind"], p["size"], tuple(np.asarray(p["position"], float)),
                      tuple(np.asarray(p["quaternion"], float))) for p in parts]


@pytest.mark.ex1_5
@pytest.mark.points(1)
def test_compose_first_at_origin_each_centroid_inside_its_parent(ch):
    rng = np.random.default_rng(6)
    kinds_cycle = [["cuboid"] * 5, ["ring", "cuboid", "sphere", "ring", "cylinder"], ["sphere", "ring", "ring"]]
    for trial in range(300):
        kinds = kinds_cycle[trial % 3]
        parts, parents = ch.compose_toy(kinds, rng, sample_point=sample_point_local, random_rotation=random_quaternion)
        assert [p["kind"] for p in parts] == kinds and len(parents) == len(kinds)
        assert parents[0] is None and np.allclose(parts[0]["position"], 0.0), "the first primitive sits at the origin"
        prims = _as_primitives(parts)
        for i in range(1, len(kinds)):
            assert isinstance(parents[i], int) and 0 <= parents[i] < i, "a parent must be an earlier primitive"
            inside = prims[parents[i]].contains(prims[i].position, tolerance=1e-9)[0]
            assert inside, (
                f"primitive {i}'s centroid is not inside its parent {parents[i]}: map the local point with the "
                "parent's rotation and position"
            )
        for p in parts:
            for name, (lo, hi) in PRIMITIVE_RANGES[p["kind"]].items():
                assert lo <= p["size"][name] <= hi


@pytest.mark.ex1_5
@pytest.mark.points(1)
def test_compose_parents_uniform_and_rotations_random(ch):
    rng = np.random.default_rng(7)
    last_parent, quats = [], []
    for _ in range(1200):
        parts, parents = ch.compose_toy(["cuboid"] * 5, rng, sample_point=sample_point_local,
                                        random_rotation=random_quaternion)
        last_parent.append(parents[4])
        quats += [np.asarray(p["quaternion"], float) for p in parts]
    counts = np.bincount(last_parent, minlength=4)
    assert np.all(np.abs(counts / 1200 - 0.25) < 0.05), f"the 5th primitive's parent is not uniform over 0-3: {counts}"
    quats = np.array(quats)
    assert np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-6)
    assert len(np.unique(quats.round(6), axis=0)) == len(quats), "every primitive needs its own random rotation"


@pytest.mark.ex1_5
@pytest.mark.points(1)
def test_compose_uses_the_given_samplers(ch):
    calls = {"point": 0, "rotation": 0}

    def point(kind, size, rng):
        calls["point"] += 1
        return sample_point_local(kind, size, rng)

    def rotation(rng):
        calls["rotation"] += 1
        return random_quaternion(rng)

    ch.compose_toy(["sphere", "cuboid", "ring"], np.random.default_rng(8), sample_point=point, random_rotation=rotation)
    assert calls == {"point": 2, "rotation": 3}, f"expected 2 centroid draws and 3 rotations, got {calls}"


# --- 1.6 the paper's histogram --------------------------------------------------------------------------


@pytest.mark.ex1_6
@pytest.mark.points(2)
def test_scale_counts_keeps_the_paper_set(ch):
    assert ch.scale_counts(PAPER_COUNTS, 250) == PAPER_COUNTS
    doubled = ch.scale_counts(PAPER_COUNTS, 500)
    assert doubled == {k: 2 * v for k, v in PAPER_COUNTS.items()}


@pytest.mark.ex1_6
@pytest.mark.points(1)
def test_scale_counts_largest_remainder(ch):
    # n = 100: exact shares 18.4, 7.2, 8.0, 7.6, 10.8, 14.0, 15.2, 18.8 -> floors sum to 97; the three
    # largest remainders (.8 for 2 and 5, .6 for ring) get one more each.
    assert ch.scale_counts(PAPER_COUNTS, 100) == {
        "cuboid": 18, "sphere": 7, "cylinder": 8, "ring": 8, 2: 11, 3: 14, 4: 15, 5: 19
    }
    assert ch.scale_counts({"a": 1, "b": 1, "c": 1}, 2) == {"a": 1, "b": 1, "c": 0}  # ties: earlier key
    for n in (0, 1, 7, 15, 33, 249, 1000):
        out = ch.scale_counts(PAPER_COUNTS, n)
        assert sum(out.values()) == n and list(out) == list(PAPER_COUNTS)
        for k, c in PAPER_COUNTS.items():
            assert math.floor(n * c / 250) <= out[k] <= math.ceil(n * c / 250)


# --- 1.7 validation -------------------------------------------------------------------------------------


@pytest.mark.ex1_7
@pytest.mark.points(2)
def test_valid_sizes_pass_and_come_back_as_floats(ch):
    out = ch.check_primitive_size("ring", {"outer_diameter": 0.1, "wall": 0.01, "height": 0.03})
    assert out == {"outer_diameter": 0.1, "wall": 0.01, "height": 0.03}
    out = ch.check_primitive_size("sphere", {"diameter": np.float32(0.05)})
    assert type(out["diameter"]) is float
    assert ch.check_primitive_size("cuboid", {"length": 0.28, "width": 0.02, "height": 0.01})  # bounds inclusive


BAD_SIZES = [  # (kind, size, what the error must name)
    ("ring", {"outer_diameter": 0.1, "wall": 0.03, "height": 0.03}, r"primitives\[2\]\.size\.wall.*0\.006.*0\.018"),
    ("ring", {"outer_diameter": 0.1, "wall": float("nan"), "height": 0.03}, r"primitives\[2\]\.size\.wall"),
    ("ring", {"outer_diameter": 0.1, "height": 0.03}, r"primitives\[2\]\.size\.wall"),
    ("sphere", {"diameter": 0.05, "radius": 0.02}, r"primitives\[2\]\.size.*radius"),
    ("sphere", {"diameter": "5cm"}, r"primitives\[2\]\.size\.diameter"),
    ("sphere", {"diameter": True}, r"primitives\[2\]\.size\.diameter"),
    ("cylinder", {"diameter": 0.05, "height": float("inf")}, r"primitives\[2\]\.size\.height"),
    ("cuboid", {"length": 12.0, "width": 0.03, "height": 0.02}, r"primitives\[2\]\.size\.length.*0\.02.*0\.28"),
    ("cone", {"diameter": 0.05}, r"primitives\[2\]\.kind.*cuboid.*sphere.*cylinder.*ring"),
]


@pytest.mark.ex1_7
@pytest.mark.points(1)
def test_bad_sizes_raise_errors_naming_the_field(ch):
    """Nine bad inputs, one test: the first case that is not refused as asked is the one reported."""
    for kind, size, pattern in BAD_SIZES:
        try:
            with pytest.raises(ValueError, match=pattern):
                ch.check_primitive_size(kind, size, where="primitives[2]")
        except (AssertionError, pytest.fail.Exception) as error:
            pytest.fail(f"check_primitive_size({kind!r}, {size!r}, where='primitives[2]'): {error}")


# --- 1.8 fit to bed -------------------------------------------------------------------------------------


@pytest.mark.ex1_8
@pytest.mark.points(2)
def test_fit_to_bed_shrinks_big_meshes_and_rests_them(ch):
    rng = np.random.default_rng(9)
    v = rng.uniform([-30, 10, 40], [290, 90, 120], size=(200, 3))  # 320 mm long, floating above the bed
    out, scale = ch.fit_to_bed(v, bed_mm=256.0)
    out = np.asarray(out)
    extent = np.ptp(v, axis=0)
    assert scale == pytest.approx(256.0 / extent.max())
    assert np.ptp(out, axis=0) == pytest.approx(extent * scale)  # uniform scaling, no distortion
    assert out[:, 2].min() == pytest.approx(0.0, abs=1e-9), "the lowest point must touch the bed (z = 0)"
    assert (out[:, :2].min(0) + out[:, :2].max(0)) == pytest.approx([0.0, 0.0], abs=1e-9), "centre it in x, y"


@pytest.mark.ex1_8
@pytest.mark.points(1)
def test_fit_to_bed_never_enlarges(ch):
    v = np.array([[0, 0, 5.0], [30, 20, 15], [10, 5, 25]])
    out, scale = ch.fit_to_bed(v, bed_mm=256.0)
    assert scale == 1.0
    assert np.ptp(np.asarray(out), axis=0) == pytest.approx(np.ptp(v, axis=0))
    assert np.asarray(out)[:, 2].min() == pytest.approx(0.0)
