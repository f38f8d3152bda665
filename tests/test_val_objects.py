"""The validation objects (lego_min.sim.val_objects): written in ycb16's format from a pybullet_data folder, found
by `--objects val-objects`, loaded by the simulator's own ycb16 code. The tests make their own small meshes."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from lego_min.errors import UserError
from lego_min.sim.val_objects import EVERYDAY_OBJECTS, prepare_val_objects

TWO_TETRAHEDRA = """o piece_a
v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
f 1 2 3
f 1 2 4
f 1 3 4
f 2 3 4
o piece_b
v 2 0 0
v 3 0 0
v 2 1 0
v 2 0 1
f 5 6 7
f 5 6 8
f 5 7 8
f 6 7 8
"""


@pytest.fixture
def pybullet_data(tmp_path):
    """A stand-in pybullet_data folder: every file the set needs, each two convex pieces (a V-HACD file's form)."""
    folder = tmp_path / "pybullet_data"
    for obj in EVERYDAY_OBJECTS:
        for name in (obj.collision, obj.visual):
            path = folder / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text("mtllib missing.mtl\n" + TWO_TETRAHEDRA)
    return folder


def test_writes_ycb16s_format_and_the_simulator_reads_every_piece(pybullet_data, tmp_path, monkeypatch):
    out = tmp_path / "val-objects"
    manifest_path = prepare_val_objects(out, source=pybullet_data)
    manifest = json.loads(manifest_path.read_text())
    assert [o["id"] for o in manifest["objects"]] == [o.object_id for o in EVERYDAY_OBJECTS]
    for entry in manifest["objects"]:
        assert set(entry) >= {"id", "mass_kg", "scale", "collision", "visual", "texture", "rgba"}
        assert (out / entry["id"] / entry["collision"]).is_file()
        assert "mtllib" not in (out / entry["id"] / entry["collision"]).read_text()  # the .mtl is not copied

    monkeypatch.setenv("LEGO_VAL_OBJECTS", str(out))
    from lego_min.policy.evaluation import object_spec, resolve_objects
    from lego_min.sim.objects import object_geometry

    ids = resolve_objects(["val-objects"])
    assert ids == [f"val:{o.object_id}" for o in EVERYDAY_OBJECTS]
    assert resolve_objects(["val:duck", "val-toys"])[0] == "val:duck"
    spec = object_spec("val:duck")
    assert spec.source == "ycb" and spec.root == str(out)
    geometry = object_geometry(spec)
    assert len(geometry.pieces) == 2  # each 'o' group its own convex piece, as in ycb16's files
    duck = next(o for o in EVERYDAY_OBJECTS if o.object_id == "duck")
    np.testing.assert_allclose(geometry.mesh.bounds[1] - geometry.mesh.bounds[0], [3 * duck.scale, duck.scale, duck.scale], atol=1e-9)
    assert geometry.mass == pytest.approx(duck.mass_kg)


def test_reads_the_same_files_from_a_wheel(pybullet_data, tmp_path):
    wheel = tmp_path / "pybullet-3.2.7-cp311-cp311-linux_x86_64.whl"
    with zipfile.ZipFile(wheel, "w") as archive:
        for path in pybullet_data.rglob("*.obj"):
            archive.write(path, f"pybullet_data/{path.relative_to(pybullet_data)}")
    from_wheel = prepare_val_objects(tmp_path / "a", wheel=wheel).parent
    from_folder = prepare_val_objects(tmp_path / "b", source=pybullet_data).parent
    for obj in EVERYDAY_OBJECTS:
        assert (from_wheel / obj.object_id / "collision.obj").read_bytes() == (from_folder / obj.object_id / "collision.obj").read_bytes()


def test_missing_files_and_foreign_folders_are_refused_and_left_as_they_are(pybullet_data, tmp_path, monkeypatch):
    duck = (pybullet_data / "duck.obj").read_text()
    (pybullet_data / "duck.obj").unlink()
    with pytest.raises(UserError, match="lacks.*duck.obj"):
        prepare_val_objects(tmp_path / "out", source=pybullet_data)
    assert not (tmp_path / "out").exists()
    (pybullet_data / "duck.obj").write_text(duck)

    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(UserError, match="not a validation-object folder"):
        prepare_val_objects(foreign, source=pybullet_data)
    (foreign / "manifest.json").write_text(json.dumps({"name": "something else", "objects": []}))
    with pytest.raises(UserError, match="not written by prepare_val_objects"):
        prepare_val_objects(foreign, source=pybullet_data, overwrite=True)
    assert (foreign / "notes.txt").read_text() == "keep me"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".val-objects-")] == []  # no staging left behind


def test_an_unprepared_set_names_the_script(tmp_path, monkeypatch):
    monkeypatch.setenv("LEGO_VAL_OBJECTS", str(tmp_path / "absent"))
    from lego_min.policy.evaluation import resolve_objects

    with pytest.raises(FileNotFoundError, match="scripts/prepare_val_objects.py"):
        resolve_objects(["val-objects"])


def test_a_prepared_set_is_kept_unless_overwrite(pybullet_data, tmp_path):
    out = tmp_path / "val-objects"
    prepare_val_objects(out, source=pybullet_data)
    (out / "duck" / "collision.obj").write_text("edited")
    prepare_val_objects(out, source=pybullet_data)
    assert (out / "duck" / "collision.obj").read_text() == "edited"
    prepare_val_objects(out, source=pybullet_data, overwrite=True)
    assert "piece_a" in (out / "duck" / "collision.obj").read_text()


def test_the_script_names_a_missing_or_broken_wheel_in_one_line(tmp_path, capsys):
    """Issue 40 §6: a missing --wheel and a file that is not a zip ended in tracebacks."""
    import importlib.util

    from lego_min.paths import REPO_ROOT

    spec = importlib.util.spec_from_file_location("prepare_val_objects", REPO_ROOT / "scripts" / "prepare_val_objects.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    not_a_zip = tmp_path / "pybullet.whl"
    not_a_zip.write_text("not a wheel")
    for args, expect in ((["--wheel", str(tmp_path / "missing.whl")], "no such file"),
                         (["--wheel", str(not_a_zip)], "is not a wheel"),
                         (["--source", str(tmp_path / "nowhere")], "no such folder")):
        assert script.main([*args, "--out", str(tmp_path / "objects")]) == 2
        err = capsys.readouterr().err.strip()
        assert expect in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
        assert not (tmp_path / "objects").exists()
