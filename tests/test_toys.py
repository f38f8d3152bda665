"""Unit tests for lego_min.toys: sampling, sets, validation, JSON, meshes, STL export, pictures, CLI."""

from __future__ import annotations

import copy
import hashlib
import json
import math

import numpy as np
import pytest
import trimesh

from lego_min.errors import UserError

from lego_min.toys import (
    PAPER_COUNTS,
    PRIMITIVE_KINDS,
    PRIMITIVE_RANGES,
    TOY_COLORS,
    Primitive,
    Toy,
    count_groups,
    export_sim_mesh,
    export_stl,
    load_toys,
    paper_toy_set,
    primitive_mesh,
    primitive_volume,
    quaternion_to_matrix,
    random_quaternion,
    sample_point_local,
    sample_toy,
    save_toys,
    toy_bounds,
    toy_mass_properties,
    toy_mesh,
    toy_set,
)
from scipy.spatial import Delaunay

from lego_min.toys.meshes import stable_rest_transform


@pytest.fixture(scope="module")
def paper():
    return paper_toy_set()


def _valid_dict():
    return {
        "toy_id": "t",
        "seed": 3,
        "color": "red",
        "primitives": [
            {"kind": "cuboid", "size": {"length": 0.1, "width": 0.03, "height": 0.02},
             "position": [0, 0, 0], "quaternion": [1, 0, 0, 0]},
            {"kind": "sphere", "size": {"diameter": 0.04}, "position": [0.04, 0, 0], "quaternion": [1, 0, 0, 0]},
            {"kind": "ring", "size": {"outer_diameter": 0.1, "wall": 0.01, "height": 0.03},
             "position": [0.0, 0.01, 0.0], "quaternion": [0, 1, 0, 0]},
        ],
    }


# --- sampling -------------------------------------------------------------------------------------------


def test_sizes_stay_in_range_and_toys_are_connected_over_many_seeds():
    kinds_seen, n_seen, colors_seen = set(), set(), set()
    for seed in range(400):
        toy = sample_toy(seed)
        n_seen.add(toy.n_primitives)
        colors_seen.add(toy.color)
        assert toy.primitives[0].position == (0.0, 0.0, 0.0)
        for i, p in enumerate(toy.primitives):
            kinds_seen.add(p.kind)
            for name, (lo, hi) in PRIMITIVE_RANGES[p.kind].items():
                assert lo <= p.size[name] <= hi
            assert abs(np.linalg.norm(p.quaternion) - 1) < 1e-8
            if i:  # each later centroid inside an earlier primitive (micrometre rounding allowed)
                assert any(q.contains(p.position, 2e-6)[0] for q in toy.primitives[:i])
    assert kinds_seen == set(PRIMITIVE_KINDS) and n_seen == {1, 2, 3, 4, 5} and colors_seen == set(TOY_COLORS)


def test_paper_ranges_in_metres():
    assert PRIMITIVE_RANGES["cuboid"] == {"length": (0.02, 0.28), "width": (0.02, 0.072), "height": (0.01, 0.20)}
    assert PRIMITIVE_RANGES["sphere"] == {"diameter": (0.01, 0.08)}
    assert PRIMITIVE_RANGES["cylinder"] == {"diameter": (0.04, 0.07), "height": (0.04, 0.12)}
    assert PRIMITIVE_RANGES["ring"] == {"outer_diameter": (0.06, 0.20), "wall": (0.006, 0.018), "height": (0.02, 0.06)}


def test_same_seed_same_toy_and_fixed_colour_keeps_shape():
    a, b = sample_toy(123), sample_toy(123)
    assert a == b and a.to_dict() == b.to_dict()
    assert sample_toy(124) != a
    recoloured = sample_toy(123, color="yellow" if a.color != "yellow" else "red")
    assert recoloured.primitives == a.primitives and recoloured.color != a.color


def test_paper_set_is_pinned(paper):
    # Same seed -> same bytes on any machine (numpy PCG64, values rounded). If numpy ever changes its
    # Generator streams this fails loudly instead of silently changing the training set.
    digest = hashlib.sha256(json.dumps([t.to_dict() for t in paper]).encode()).hexdigest()
    assert digest == PAPER_SET_SHA256, digest


PAPER_SET_SHA256 = "0b8b71fccf2a926b15e7d7d18f6218b24b2d32299e8fe095a31de58c304e9102"


def test_kinds_restrict_primitive_types():
    for seed in range(50):
        assert set(sample_toy(seed, kinds=("sphere", "ring")).kinds) <= {"sphere", "ring"}
    assert sample_toy(5, n_primitives=4).n_primitives == 4


def test_sample_toy_rejects_bad_arguments():
    with pytest.raises(ValueError, match="kinds"):
        sample_toy(0, kinds=("cone",))
    with pytest.raises(ValueError, match="n_primitives"):
        sample_toy(0, n_primitives=6)
    with pytest.raises(ValueError, match="color"):
        sample_toy(0, color="purple")
    with pytest.raises(ValueError, match="seed"):
        sample_toy(-1)


def test_ring_points_uniform_in_wall_volume():
    rng = np.random.default_rng(0)
    size = {"outer_diameter": 0.2, "wall": 0.018, "height": 0.04}
    pts = np.array([sample_point_local("ring", size, rng) for _ in range(5000)])
    r = np.linalg.norm(pts[:, :2], axis=1)
    outer, inner = 0.1, 0.082
    assert np.all((r >= inner - 1e-12) & (r <= outer + 1e-12)) and np.all(np.abs(pts[:, 2]) <= 0.02)
    median = math.sqrt((outer**2 + inner**2) / 2)  # splits the annulus area in half
    assert abs(np.mean(r < median) - 0.5) < 0.025


def test_random_rotations_uniform():
    rng = np.random.default_rng(1)
    mats = np.array([quaternion_to_matrix(random_quaternion(rng)) for _ in range(4000)])
    # For the Haar measure E[R] = 0 and the rotated z axis is uniform on the sphere (E[z_z^2] = 1/3).
    assert np.abs(mats.mean(axis=0)).max() < 0.05
    assert abs(np.mean(mats[:, 2, 2] ** 2) - 1 / 3) < 0.02


# --- sets -----------------------------------------------------------------------------------------------


def test_paper_set_histogram_and_ids(paper):
    assert len(paper) == 250
    assert count_groups(paper) == PAPER_COUNTS
    assert [t.toy_id for t in paper] == [f"toy_{i:03d}" for i in range(250)]
    assert len({t.seed for t in paper}) == 250
    assert len({t.color for t in paper}) == 4


def test_smaller_sets_are_nested_in_the_paper_set(paper):
    small = toy_set(n=50)
    assert len(small) == 50 and sum(count_groups(small).values()) == 50
    paper_shapes = {json.dumps([p.to_dict() for p in t.primitives]) for t in paper}
    assert all(json.dumps([p.to_dict() for p in t.primitives]) in paper_shapes for t in small)


def test_set_filters():
    no_rings = toy_set(exclude_kind="ring")
    assert len(no_rings) == 250 and all("ring" not in t.kinds for t in no_rings)
    pairs = toy_set(n=20, n_primitives=2)
    assert len(pairs) == 20 and all(t.n_primitives == 2 for t in pairs)
    red = toy_set(n=30, color="red")
    assert {t.color for t in red} == {"red"}
    assert [t.primitives for t in red] == [t.primitives for t in toy_set(n=30)]
    custom = toy_set(counts={"sphere": 3, 5: 2}, seed=7)
    assert count_groups(custom)["sphere"] == 3 and count_groups(custom)[5] == 2
    assert toy_set(counts={"sphere": 3, 5: 2}, seed=8) != custom
    with pytest.raises(ValueError, match="exclude_kind"):
        toy_set(exclude_kind="cone")
    with pytest.raises(ValueError, match="unknown group"):
        toy_set(counts={"cone": 3})
    with pytest.raises(ValueError, match="all zero"):
        toy_set(n=5, counts={"ring": 4}, exclude_kind="ring")


def test_json_round_trip(tmp_path, paper):
    path = save_toys(paper[::25], tmp_path / "toys.json")
    back = load_toys(path)
    assert back == paper[::25]
    assert Toy.from_dict(json.loads(json.dumps(paper[240].to_dict()))) == paper[240]


# --- validation -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["primitives"][1].update(kind="cone"), r"primitives\[1\]\.kind must be one of"),
        (lambda d: d["primitives"][1].update(kind=["sphere"]), r"primitives\[1\]\.kind must be one of"),
        (lambda d: d["primitives"][2]["size"].update(wall=0.03), r"primitives\[2\]\.size\.wall = 0\.03 m is out of range; allowed \[0\.006, 0\.018\]"),
        (lambda d: d["primitives"][0]["size"].update(length=12.0), r"metres, not centimetres"),
        (lambda d: d["primitives"][1]["size"].update(diameter=float("nan")), r"primitives\[1\]\.size\.diameter must be finite"),
        (lambda d: d["primitives"][2]["size"].pop("height"), r"primitives\[2\]\.size\.height is missing"),
        (lambda d: d["primitives"][1]["size"].update(radius=0.02), r"primitives\[1\]\.size has unknown field"),
        (lambda d: d["primitives"][1].update(position=[0, float("nan"), 0]), r"primitives\[1\]\.position must be finite"),
        (lambda d: d["primitives"][1].update(position=[0, 0]), r"primitives\[1\]\.position must be a list of 3"),
        (lambda d: d["primitives"][2].update(quaternion=[1, 1, 0, 0]), r"primitives\[2\]\.quaternion must be a unit quaternion"),
        (lambda d: d["primitives"][2].update(quaternion=[1, 0, 0]), r"primitives\[2\]\.quaternion must be a list of 4"),
        (lambda d: d["primitives"][1].update(position=[0.5, 0, 0]), r"primitives\[1\]\.position .* not inside any earlier"),
        (lambda d: d.update(primitives=[]), r"primitives must hold 1 to 5"),
        (lambda d: d.update(primitives=d["primitives"] * 2), r"primitives must hold 1 to 5"),
        (lambda d: d.update(color="purple"), r"color must be one of \['red', 'green', 'blue', 'yellow'\]"),
        (lambda d: d.update(seed=-2), r"seed must be a non-negative integer"),
        (lambda d: d.pop("color"), r"missing field"),
        (lambda d: d.update(scale=2), r"unknown field"),
    ],
)
def test_validation_errors_name_the_field(edit, message):
    d = copy.deepcopy(_valid_dict())
    Toy.from_dict(copy.deepcopy(d))  # the unedited spec is valid
    edit(d)
    with pytest.raises(ValueError, match=message):
        Toy.from_dict(d)


def test_load_toys_names_the_bad_toy(tmp_path):
    good = _valid_dict()
    bad = copy.deepcopy(good)
    bad["toy_id"] = "u"
    bad["primitives"][0]["size"]["width"] = 1.0
    path = tmp_path / "toys.json"
    path.write_text(json.dumps([good, bad]))
    with pytest.raises(ValueError, match=r"toys\[1\]: primitives\[0\]\.size\.width"):
        load_toys(path)
    with pytest.raises(FileNotFoundError, match="lego-min toys"):
        load_toys(tmp_path / "missing.json")


# --- meshes and printing --------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", PRIMITIVE_KINDS)
def test_primitive_meshes_are_watertight_with_the_right_volume(kind):
    p = sample_toy(11, n_primitives=1, kinds=(kind,)).primitives[0]
    mesh = primitive_mesh(p)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(primitive_volume(kind, p.size), rel=0.02)  # faceting loses < 2%
    local = primitive_mesh(p, posed=False)
    assert np.allclose(local.bounds.mean(axis=0), 0, atol=1e-9)  # centred on its centroid


def test_toy_mesh_is_one_watertight_solid(paper):
    toy = paper[-1]  # five primitives
    mesh = toy_mesh(toy)
    assert mesh.is_watertight
    volumes = [primitive_mesh(p).volume for p in toy.primitives]
    assert max(volumes) - 1e-9 <= mesh.volume <= sum(volumes) + 1e-9


def test_mass_properties_of_a_cuboid():
    toy = Toy("c", 0, "blue", [Primitive("cuboid", {"length": 0.2, "width": 0.05, "height": 0.1})])
    props = toy_mass_properties(toy)
    assert props.mass == pytest.approx(1240 * 0.2 * 0.05 * 0.1, rel=1e-6)
    assert np.allclose(props.center_of_mass, 0, atol=1e-9)
    assert props.inertia[0][0] == pytest.approx(props.mass * (0.05**2 + 0.1**2) / 12, rel=1e-6)
    assert np.allclose(props.extents, (0.2, 0.05, 0.1))
    # Printed with a 1.24 mm shell and 10% infill: shell ~ area * 1.24 mm, the rest at a tenth.
    area = 2 * (0.2 * 0.05 + 0.2 * 0.1 + 0.05 * 0.1)
    shell = area * 1.24e-3
    assert props.printed_mass == pytest.approx(1240 * (shell + 0.1 * (0.001 - shell)), rel=1e-6)
    assert props.printed_mass < 0.3 * props.mass


def test_stl_export_fits_the_bed_and_rests_on_it(tmp_path, paper):
    big = max(paper[-47:], key=lambda t: float(np.ptp(toy_bounds(t), axis=0).max()))
    report = export_stl(big, tmp_path / "big.stl")
    mesh = trimesh.load(tmp_path / "big.stl")
    assert mesh.is_watertight and report.watertight
    assert report.scale < 1.0
    assert np.max(mesh.extents) <= 256.0 + 1e-3 and mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-4)
    small = paper[50]  # a sphere: true size, in millimetres
    report = export_stl(small, tmp_path / "small.stl")
    diameter_mm = small.primitives[0].size["diameter"] * 1000
    assert report.scale == 1.0
    assert np.allclose(trimesh.load(tmp_path / "small.stl").extents, diameter_mm, rtol=0.02)


def test_thin_ring_walls_are_reported(tmp_path):
    ring = Toy("r", 0, "green", [Primitive("ring", {"outer_diameter": 0.2, "wall": 0.006, "height": 0.02})])
    assert export_stl(ring, tmp_path / "r.stl").thin_walls == []
    report = export_stl(ring, tmp_path / "r.stl", bed_mm=30.0)  # shrink 200 mm -> 30 mm: wall 6 mm -> 0.9 mm
    assert report.scale == pytest.approx(0.15, rel=5e-3)
    assert report.thin_walls and report.thin_walls[0]["primitive"] == 0
    assert report.thin_walls[0]["wall_mm"] == pytest.approx(0.9, rel=5e-3)
    with pytest.raises(ValueError, match="bed_mm"):
        export_stl(ring, tmp_path / "r.stl", bed_mm=0)


def test_rest_pose_is_stable(paper):
    for toy in paper[::31]:
        mesh = toy_mesh(toy)
        mesh.apply_transform(stable_rest_transform(mesh))
        mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
        contact = mesh.vertices[mesh.vertices[:, 2] < 1e-7][:, :2]
        assert len(contact) >= 3
        # The centre of mass projects inside the footprint: the toy does not tip over.
        assert Delaunay(contact).find_simplex(mesh.center_mass[:2]) >= 0


def test_sim_mesh_is_in_metres_and_toy_frame(tmp_path, paper):
    toy = paper[120]
    path = export_sim_mesh(toy, tmp_path / "t.obj")
    mesh = trimesh.load(path, force="mesh")
    assert np.allclose(mesh.bounds, toy_mesh(toy).bounds, atol=1e-6)


# --- assets, pictures, CLI ------------------------------------------------------------------------------


def test_make_toy_assets_and_cli(tmp_path):
    from lego_min.toys.cli import run

    assert run(["--out", str(tmp_path), "--set", "12", "--seed", "3", "--scene-max", "10"], prog="lego-min toys") == 0
    toys = load_toys(tmp_path / "toys.json")
    assert len(toys) == 12
    assert sorted(p.stem for p in (tmp_path / "stl").glob("*.stl")) == [t.toy_id for t in toys]
    assert len(list((tmp_path / "meshes").glob("*.obj"))) == 12
    report = json.loads((tmp_path / "print_report.json").read_text())
    assert report["summary"]["n_toys"] == 12 and len(report["toys"]) == 12
    props = json.loads((tmp_path / "properties.json").read_text())
    assert set(props) == {t.toy_id for t in toys} and all(p["mass"] > 0 for p in props.values())
    import matplotlib.image

    image = matplotlib.image.imread(tmp_path / "gallery.png")
    assert image.shape[0] > 200 and image.shape[1] > 400 and image[..., :3].std() > 0.05  # not blank
    html = (tmp_path / "scene.html").read_text()
    assert "new MeshCat.Viewer" in html and "handle_command_bytearray" in html
    assert "<script src=" not in html  # the viewer is embedded: the page opens offline
    with pytest.raises(UserError, match="--set must be 'paper' or a positive number"):  # printed by the CLI, exit 2
        run(["--out", str(tmp_path), "--set", "many"], prog="lego-min toys")
    from lego_min.toys.assets import make_toy_assets

    with pytest.raises(ValueError, match="bed_mm"):
        make_toy_assets(tmp_path / "bad", toys, bed_mm=-1.0)
    assert not (tmp_path / "bad").exists()  # checked before anything is written
