"""The validation objects: everyday things that are neither toys nor ycb16, to tune on beside the validation toys.

The validation toys alone are a poor guide to ycb16 (issue 20: 10 against 100 training epochs changed nothing
on the toys and doubled a ycb16 transversal). These objects come from the data files that ship inside the
pybullet wheel on PyPI (`pybullet_data`: a rubber duck, a teddy bear, a mug, a Lego brick, the Stanford bunny,
a pebble), scaled to the Panda's grip, and are written in ycb16's own format (a folder per object with its
convex-decomposed collision mesh and a visual mesh, and `manifest.json`), so the simulator loads them with the
same code as ycb16 (`ObjectSpec.ycb(id, root=...)`). Nothing is trained on them, and nothing is committed: run
`python scripts/prepare_val_objects.py`, which writes `lego_min.paths.val_objects_dir()`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from lego_min.errors import UserError

PYBULLET_WHEEL = "pybullet==3.2.7"  # the wheel whose pybullet_data these paths and sizes were checked on


@dataclass(frozen=True)
class EverydayObject:
    """One object: where its meshes lie inside pybullet_data and how it is put on the table."""

    object_id: str
    collision: str  # an .obj whose 'o' groups are its convex pieces (V-HACD), or one mesh (its hull is used)
    visual: str
    scale: float  # metres per mesh unit (the URDF's own scale times ours, so it fits the 8 cm gripper)
    mass_kg: float
    rgba: tuple[float, float, float, float]


EVERYDAY_OBJECTS: tuple[EverydayObject, ...] = (
    EverydayObject("duck", "duck_vhacd.obj", "duck.obj", 0.04, 0.08, (0.95, 0.85, 0.2, 1)),  # 6.6 x 6.2 x 4.6 cm
    EverydayObject("teddy", "teddy2_VHACD_CHs.obj", "teddy2_VHACD_CHs.obj", 0.08, 0.1, (0.55, 0.35, 0.2, 1)),  # 6.1 x 7.4 x 5.0
    EverydayObject("mug", "objects/mug_col.obj", "objects/mug.obj", 0.7, 0.25, (0.9, 0.9, 0.85, 1)),  # 5.7 x 8.5 x 7.0
    EverydayObject("lego_brick", "lego/lego_vhacd.obj", "lego/lego.obj", 0.15, 0.05, (0.8, 0.1, 0.1, 1)),  # 4.8 x 3.5 x 4.8
    EverydayObject("bunny", "bunny.obj", "bunny.obj", 0.04, 0.1, (0.75, 0.65, 0.6, 1)),  # 3.7 x 5.8 x 7.9
    EverydayObject("pebble", "stone.obj", "stone.obj", 0.12, 0.15, (0.45, 0.45, 0.5, 1)),  # 6.0 x 6.0 x 2.1
)


def _files_needed() -> set[str]:
    return {name for o in EVERYDAY_OBJECTS for name in (o.collision, o.visual)}


def installed_pybullet_data() -> Path | None:
    """The pybullet_data folder of an installed pybullet, if there is one."""
    import importlib.util

    spec = importlib.util.find_spec("pybullet_data")
    return Path(spec.submodule_search_locations[0]) if spec and spec.submodule_search_locations else None


def download_wheel(folder: Path) -> Path:
    """Fetch the pybullet wheel from the package index with pip (no install); returns its path."""
    command = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:", "-d", str(folder), PYBULLET_WHEEL]
    result = subprocess.run(command, capture_output=True, text=True)
    wheels = sorted(folder.glob("pybullet-*.whl"))
    if result.returncode != 0 or not wheels:
        raise UserError(f"could not download {PYBULLET_WHEEL} ({' '.join(command)}): {result.stderr.strip()[-400:]}; "
                        "pass --source PYBULLET_DATA_DIR or --wheel PYBULLET_WHEEL instead.")
    return wheels[0]


def _read_from(source: Path | None, wheel: Path | None):
    """A function name -> bytes reading pybullet_data files from a folder or from a wheel."""
    if source is not None:
        source = Path(source)
        if not source.is_dir():
            raise UserError(f"--source {source}: no such folder; pass a pybullet_data folder (an installed pybullet's, "
                            "e.g. `python -c 'import pybullet_data; print(pybullet_data.getDataPath())'`)")
        missing = sorted(n for n in _files_needed() if not (source / n).is_file())
        if missing:
            raise UserError(f"{source} is not a pybullet_data folder: it lacks {missing}.")
        return lambda name: (source / name).read_bytes()
    wheel = Path(wheel)
    if not wheel.is_file():
        raise UserError(f"--wheel {wheel}: no such file; pass the path of a downloaded {PYBULLET_WHEEL} (or leave "
                        "--wheel out to use an installed pybullet, or let pip download it)")
    try:
        archive = zipfile.ZipFile(wheel)
    except zipfile.BadZipFile:
        raise UserError(f"--wheel {wheel} is not a wheel (not a zip archive): download {PYBULLET_WHEEL} again "
                        "and pass that file") from None
    names = set(archive.namelist())
    missing = sorted(n for n in _files_needed() if f"pybullet_data/{n}" not in names)
    if missing:
        raise UserError(f"{wheel} holds no pybullet_data/{missing[0]} (and {len(missing) - 1} more): use {PYBULLET_WHEEL}.")
    return lambda name: archive.read(f"pybullet_data/{name}")


def prepare_val_objects(out: Path, source: Path | None = None, wheel: Path | None = None, overwrite: bool = False) -> Path:
    """Write the validation objects to `out` (a folder per object + manifest.json); returns the manifest path.

    The meshes come from `source` (a pybullet_data folder), else `wheel` (a pybullet wheel), else an installed
    pybullet, else a wheel pip downloads. The set is written to a hidden staging folder beside `out` and renamed
    into place at the end, so a kill never leaves a half-written set under `out`.
    """
    out = Path(out)
    manifest_path = out / "manifest.json"
    if out.exists():  # only a folder this function wrote (its manifest is 'val-objects') is reused or replaced
        if not manifest_path.is_file():
            raise UserError(f"{out} exists and is not a validation-object folder (no manifest.json); it is left as "
                            "it is: move it, or pass another --out.")
        if json.loads(manifest_path.read_text()).get("name") != "val-objects":
            raise UserError(f"{out} was not written by prepare_val_objects (its manifest is not 'val-objects'); "
                            "it is left as it is: pass another --out.")
        if not overwrite:
            return manifest_path
    if source is None and wheel is None:
        source = installed_pybullet_data()
    with tempfile.TemporaryDirectory(prefix="pybullet-wheel-") as download:
        if source is None and wheel is None:
            wheel = download_wheel(Path(download))
        read = _read_from(source, wheel)
        out.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".val-objects-", dir=out.parent))
        try:
            _write_set(staging, read)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        if out.exists():  # --overwrite of a set written here before (checked above)
            shutil.rmtree(out)
        os.replace(staging, out)
    return manifest_path


def _write_set(staging: Path, read) -> None:
    """Every object's meshes and the manifest into `staging`."""
    entries = []
    for obj in EVERYDAY_OBJECTS:
        folder = staging / obj.object_id
        folder.mkdir()
        (folder / "collision.obj").write_bytes(_one_material_per_piece(read(obj.collision)))
        visual = None
        if obj.visual != obj.collision:
            (folder / "visual.obj").write_bytes(_without_material(read(obj.visual)))
            visual = "visual.obj"
        entries.append({"id": obj.object_id, "mass_kg": obj.mass_kg, "scale": [obj.scale] * 3,
                        "collision": "collision.obj", "visual": visual, "texture": None, "rgba": list(obj.rgba),
                        "source": f"pybullet_data/{obj.collision}"})
    manifest = {
        "name": "val-objects",
        "description": "Everyday validation objects (neither toys nor ycb16) from the data files of the pybullet "
                       f"wheel ({PYBULLET_WHEEL}), in ycb16's manifest format; written by "
                       "scripts/prepare_val_objects.py. Tune on these and the validation toys, never on ycb16.",
        "license": "as shipped in pybullet_data (Bullet Physics, zlib licence; each model under its own terms)",
        "objects": entries,
    }
    (staging / "manifest.json").write_text(json.dumps(manifest, indent=1))


def _one_material_per_piece(obj_bytes: bytes) -> bytes:
    """A V-HACD .obj with a `usemtl` line after each `o` line: trimesh (lego_min.sim.objects) splits an .obj into
    its convex pieces only where the material changes, as it does for ycb16's files; without this the duck's
    five pieces load as one hull."""
    lines = _without_material(obj_bytes).decode().splitlines()
    out = []
    for line in lines:
        out.append(line)
        if line.startswith("o "):
            out.append("usemtl " + line[2:].strip())
    return "\n".join(out).encode() + b"\n"


def _without_material(obj_bytes: bytes) -> bytes:
    """An .obj without its material lines: the manifest's rgba colours it (the .mtl and textures are not copied)."""
    lines = obj_bytes.decode("utf-8", errors="replace").splitlines()
    return "\n".join(line for line in lines if not line.startswith(("mtllib", "usemtl"))).encode() + b"\n"
