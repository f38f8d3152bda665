"""What goes on the table: one `ObjectSpec` interface over three sources of objects.

- chapter-1 toys: collision built from the primitives themselves (boxes, spheres, cylinders; a ring is a
  closed polygon of boxes), drawn in the toy's colour, mass from PLA's density as printed (shell + 10% infill,
  the paper's slicer settings) or solid;
- the ycb16 evaluation set in `lego_min.paths.ycb_dir()` (convex-decomposed collision, visual mesh or colour,
  mass and scale from its manifest.json);
- ManiSkill's own YCB models, when a user downloaded them (`python -m mani_skill.utils.download_asset ycb`).

Each spec can build a SAPIEN actor (`build_actor`) and a trimesh of its collision geometry (`collision_mesh`,
used for stable resting poses and by grasp planning).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from lego_min.errors import DatasetError, MissingNameError, UserError
from lego_min.paths import ycb_dir

TOY_MASS_MODES = ("printed", "solid")
RING_SEGMENTS = 16  # boxes per ring: a closed 16-gon is within 2% of the circle's radius
SOURCES = ("toy", "ycb", "maniskill_ycb")
MANISKILL_YCB_HINT = "python -m mani_skill.utils.download_asset ycb"


@dataclass(frozen=True)
class ObjectSpec:
    """One object to put on the table. Build with `ObjectSpec.toy`, `.ycb` or `.maniskill_ycb`."""

    source: str  # one of SOURCES
    object_id: str  # toy_id, ycb16 id or ManiSkill YCB model id
    # Toy.to_dict() for toys. Part of equality (two toys that share an id but not their shape are different
    # objects), not of the hash (a dict is unhashable; equal specs still hash alike).
    toy_dict: dict | None = field(default=None, hash=False)
    root: str | None = None  # ycb16 folder override

    @classmethod
    def toy(cls, toy) -> "ObjectSpec":
        """A chapter-1 `lego_min.toys.Toy`."""
        return cls(source="toy", object_id=str(toy.toy_id), toy_dict=toy.to_dict())

    @classmethod
    def ycb(cls, object_id: str, root: str | Path | None = None) -> "ObjectSpec":
        """One of the ycb16 evaluation objects (see `ycb16_ids()`)."""
        spec = cls(source="ycb", object_id=object_id, root=None if root is None else str(root))
        ycb16_entry(object_id, spec.root)  # fail now, not deep inside env creation
        return spec

    @classmethod
    def maniskill_ycb(cls, model_id: str) -> "ObjectSpec":
        """A model of ManiSkill's downloaded YCB set (e.g. "011_banana")."""
        spec = cls(source="maniskill_ycb", object_id=model_id)
        maniskill_ycb_entry(model_id)
        return spec

    @property
    def name(self) -> str:
        return f"{self.source}:{self.object_id}"

    def to_dict(self) -> dict:
        return {"source": self.source, "object_id": self.object_id, "toy": self.toy_dict, "root": self.root}

    @classmethod
    def from_dict(cls, d: dict) -> "ObjectSpec":
        if not isinstance(d, dict) or d.get("source") not in SOURCES:
            raise UserError(f"an ObjectSpec dict needs 'source' in {SOURCES} and 'object_id'; got {d!r}")
        if d["source"] == "toy":
            from lego_min.toys import Toy

            return cls.toy(Toy.from_dict(d["toy"]))
        if d["source"] == "ycb":
            return cls.ycb(d["object_id"], d.get("root"))
        return cls.maniskill_ycb(d["object_id"])

    def get_toy(self):
        from lego_min.toys import Toy

        return Toy.from_dict(self.toy_dict)


# ---------------------------------------------------------------------------------------------------------
# ycb16 and ManiSkill YCB look-ups


def _ycb16_root(root: str | Path | None) -> Path:
    return Path(root).expanduser() if root is not None else ycb_dir()


@lru_cache(maxsize=8)
def _ycb16_manifest(root: str) -> dict[str, dict]:
    manifest = Path(root) / "manifest.json"
    if not manifest.is_file():
        raise FileNotFoundError(
            f"ycb16 manifest not found: looked for {manifest}. Point LEGO_YCB at the folder holding the ycb16 "
            "objects and their manifest.json (default: <repo>/../shared/assets/ycb16)."
        )
    return {entry["id"]: entry for entry in json.loads(manifest.read_text())["objects"]}


def ycb16_ids(root: str | Path | None = None) -> list[str]:
    """The ids of the 16 YCB evaluation objects, in manifest order."""
    return list(_ycb16_manifest(str(_ycb16_root(root))))


def ycb16_entry(object_id: str, root: str | Path | None = None) -> dict:
    """The manifest entry of one ycb16 object, with absolute `collision_path`/`visual_path`."""
    folder = _ycb16_root(root)
    manifest = _ycb16_manifest(str(folder))
    if object_id not in manifest:
        raise MissingNameError(f"{object_id!r} is not a ycb16 object in {folder}/manifest.json; choose one of {list(manifest)}")
    entry = dict(manifest[object_id])
    entry["collision_path"] = folder / object_id / entry["collision"]
    entry["visual_path"] = folder / object_id / entry["visual"] if entry.get("visual") else None
    if not entry["collision_path"].is_file():
        raise FileNotFoundError(
            f"ycb16 object {object_id!r}: collision mesh missing, looked for {entry['collision_path']}. "
            "Restore the ycb16 folder (or point LEGO_YCB at a complete copy)."
        )
    return entry


def maniskill_ycb_dir() -> Path:
    from mani_skill import ASSET_DIR

    return Path(ASSET_DIR) / "assets" / "mani_skill2_ycb"


def maniskill_ycb_entry(model_id: str) -> dict:
    """ManiSkill's metadata for one downloaded YCB model, with its `model_dir`."""
    folder = maniskill_ycb_dir()
    info = folder / "info_pick_v0.json"
    if not info.is_file():
        raise FileNotFoundError(
            f"ManiSkill's YCB assets are not downloaded: looked for {info} (ManiSkill's ASSET_DIR, set "
            f"MS_ASSET_DIR to move it). Get them with `{MANISKILL_YCB_HINT}`, or use ObjectSpec.ycb(...) for the "
            "ycb16 set that ships with the course."
        )
    models = json.loads(info.read_text())
    if model_id not in models:
        raise MissingNameError(f"{model_id!r} is not in {info}; choose one of {sorted(models)[:8]} ...")
    entry = dict(models[model_id])
    entry["model_dir"] = folder / "models" / model_id
    if not (entry["model_dir"] / "collision.ply").is_file():
        raise FileNotFoundError(
            f"ManiSkill YCB model {model_id!r} is incomplete: looked for {entry['model_dir'] / 'collision.ply'}. "
            f"Re-download with `{MANISKILL_YCB_HINT}`."
        )
    return entry


# ---------------------------------------------------------------------------------------------------------
# Toy geometry: the same shapes feed the physics (SAPIEN primitives) and the meshes (trimesh)


def _quat_wxyz_to_matrix(q) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _matrix(position, quaternion) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _quat_wxyz_to_matrix(quaternion)
    m[:3, 3] = position
    return m


def toy_shapes(toy_dict: dict) -> list[tuple[str, np.ndarray, dict]]:
    """The toy as convex shapes: (kind in box/sphere/cylinder, 4x4 pose in the toy frame, size).

    Cylinder shapes have their axis along local z (our convention); a ring becomes RING_SEGMENTS boxes
    whose outer faces circumscribe its outer circle.
    """
    shapes = []
    for p in toy_dict["primitives"]:
        pose = _matrix(p["position"], p["quaternion"])
        s = p["size"]
        if p["kind"] == "cuboid":
            shapes.append(("box", pose, {"half_size": (s["length"] / 2, s["width"] / 2, s["height"] / 2)}))
        elif p["kind"] == "sphere":
            shapes.append(("sphere", pose, {"radius": s["diameter"] / 2}))
        elif p["kind"] == "cylinder":
            shapes.append(("cylinder", pose, {"radius": s["diameter"] / 2, "half_length": s["height"] / 2}))
        elif p["kind"] == "ring":
            outer = s["outer_diameter"] / 2
            tangential = outer * math.tan(math.pi / RING_SEGMENTS)  # half-length of a side of the 16-gon
            half_size = (s["wall"] / 2, tangential, s["height"] / 2)  # radial, tangential, axial
            for k in range(RING_SEGMENTS):
                angle = 2 * math.pi * k / RING_SEGMENTS
                local = np.eye(4)
                local[:3, :3] = trimesh.transformations.rotation_matrix(angle, [0, 0, 1])[:3, :3]
                local[:3, 3] = [(outer - s["wall"] / 2) * math.cos(angle), (outer - s["wall"] / 2) * math.sin(angle), 0]
                shapes.append(("box", pose @ local, {"half_size": half_size}))
        else:
            raise UserError(f"unknown primitive kind {p['kind']!r} in toy {toy_dict.get('toy_id')!r}")
    return shapes


def _shape_mesh(kind: str, pose: np.ndarray, size: dict) -> trimesh.Trimesh:
    if kind == "box":
        mesh = trimesh.creation.box(extents=2 * np.asarray(size["half_size"]))
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size["radius"])
    else:
        mesh = trimesh.creation.cylinder(radius=size["radius"], height=2 * size["half_length"], sections=24)
    mesh.apply_transform(pose)
    return mesh


# ---------------------------------------------------------------------------------------------------------
# Collision meshes (trimesh, object frame) and their mass


@dataclass
class ObjectGeometry:
    """The collision geometry of an object in its own frame: convex pieces, their union and centre of mass."""

    pieces: list[trimesh.Trimesh]
    mass: float  # kg (a toy's as solid PLA; the simulated toy weighs `toy_mass(.., SceneConfig.toy_mass)`)

    @property
    def mesh(self) -> trimesh.Trimesh:
        return trimesh.util.concatenate(self.pieces)

    @property
    def center_mass(self) -> np.ndarray:
        volumes = np.array([max(p.volume, 1e-12) for p in self.pieces])
        centres = np.array([p.center_mass if p.is_volume else p.centroid for p in self.pieces])
        return (volumes[:, None] * centres).sum(0) / volumes.sum()


def _convex_pieces_from_file(path: Path, scale) -> list[trimesh.Trimesh]:
    try:
        loaded = trimesh.load(str(path), force="scene", split_object=True, group_material=False, process=False)
        pieces = []
        for geom in loaded.dump():
            geom = trimesh.Trimesh(np.asarray(geom.vertices) * np.asarray(scale), geom.faces)
            # an .obj names its convex pieces ('o'); a .ply (ManiSkill's YCB) holds them as separate components
            parts = geom.split(only_watertight=False) if path.suffix == ".ply" else [geom]
            pieces.extend(part.convex_hull for part in parts if len(part.faces) >= 4)
    except (ValueError, IndexError, AttributeError) as error:  # what trimesh raises for a cut or garbled file
        raise DatasetError(f"{path} cannot be read as a mesh ({type(error).__name__}: {error}): the file is truncated "
                           "or corrupt; copy the object set again") from None
    if not pieces:
        raise UserError(f"no meshes found in {path}")
    return pieces


def object_geometry(spec: ObjectSpec) -> ObjectGeometry:
    """Collision pieces and mass of an object (cached per spec)."""
    return _object_geometry(spec.source, spec.object_id, json.dumps(spec.toy_dict, sort_keys=True), spec.root)


@lru_cache(maxsize=64)
def _object_geometry(source: str, object_id: str, toy_json: str, root: str | None) -> ObjectGeometry:
    if source == "toy":
        pieces = [_shape_mesh(*shape) for shape in toy_shapes(json.loads(toy_json))]
        return ObjectGeometry(pieces, mass=toy_mass(json.loads(toy_json), "solid"))
    if source == "ycb":
        entry = ycb16_entry(object_id, root)
        pieces = _convex_pieces_from_file(entry["collision_path"], entry["scale"])
        return ObjectGeometry(pieces, mass=float(entry["mass_kg"]))
    entry = maniskill_ycb_entry(object_id)
    scale = entry.get("scales", [1.0])[0]
    pieces = _convex_pieces_from_file(entry["model_dir"] / "collision.ply", [scale] * 3)
    density = entry.get("density", 1000)
    return ObjectGeometry(pieces, mass=density * sum(p.volume for p in pieces))


def collision_mesh(spec: ObjectSpec) -> trimesh.Trimesh:
    """The object's collision geometry as one trimesh in its own frame (metres)."""
    return object_geometry(spec).mesh


def tipping_angle(hull: trimesh.Trimesh, center_mass: np.ndarray, transform: np.ndarray, tol: float = 5e-4) -> float:
    """How far (rad) the object resting in `transform` must tilt before its centre of mass leaves the support."""
    from scipy.spatial import ConvexHull, QhullError

    vertices = trimesh.transform_points(hull.vertices, transform)
    com = trimesh.transform_points(center_mass[None], transform)[0]
    support = vertices[vertices[:, 2] < vertices[:, 2].min() + tol, :2]
    if len(support) < 3:
        return 0.0
    try:
        edges = ConvexHull(support).equations  # rows (nx, ny, offset): n . x + offset <= 0 inside
    except QhullError:  # collinear support: a line contact
        return 0.0
    margin = float(np.min(-(edges[:, :2] @ com[:2] + edges[:, 2])))
    return math.atan2(max(margin, 0.0), max(com[2] - vertices[:, 2].min(), 1e-6))


def stable_poses(spec: ObjectSpec, max_poses: int = 8, min_tipping_deg: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Resting poses on a plane: (n, 4, 4) transforms putting the object on z=0, and their probabilities.

    trimesh's quasi-static probabilities come from the convex hull; a can lying on its side splits its
    probability over the thin facets of its hull and rolls off any of them at a touch. So only poses that
    must tilt by `min_tipping_deg` to topple are kept (the steadiest one when none is that steady: balls).
    """
    geometry = object_geometry(spec)
    hull = geometry.mesh.convex_hull
    center_mass = geometry.center_mass
    transforms, probs = trimesh.poses.compute_stable_poses(hull, center_mass=center_mass)
    if len(transforms) == 0:  # degenerate hull: keep the object as it is, bottom on the plane
        transforms = np.eye(4)[None].copy()
        transforms[0, 2, 3] = -hull.bounds[0, 2]
        probs = np.ones(1)
    angles = np.array([tipping_angle(hull, center_mass, t) for t in transforms])
    steady = angles >= math.radians(min_tipping_deg)
    if not steady.any():
        steady = angles == angles.max()
    transforms, probs = transforms[steady].copy(), probs[steady]
    for t in transforms:  # centre of mass over the origin: a placement's x, y is where the object's mass is
        t[:2, 3] -= trimesh.transform_points(center_mass[None], t)[0, :2]
    order = np.argsort(-probs, kind="stable")[:max_poses]
    probs = probs[order] / probs[order].sum()
    return transforms[order], probs


# ---------------------------------------------------------------------------------------------------------
# SAPIEN actors


def _sapien_pose(matrix: np.ndarray):
    import sapien

    return sapien.Pose(matrix)


# SAPIEN's cylinders lie along their local x; ours along z. This rotation takes x to z (about y by -90 deg).
_X_TO_Z = np.array([[0.0, 0, -1, 0], [0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]])


def toy_mass(toy_dict: dict, mode: str = "printed") -> float:
    """A toy's mass (kg) from PLA's density: "solid", or "printed" as the paper's prints (shell + 10% infill)."""
    from lego_min.toys import Toy, toy_mass_properties

    if mode not in TOY_MASS_MODES:
        raise UserError(f"toy mass mode must be one of {TOY_MASS_MODES}, got {mode!r}")
    properties = toy_mass_properties(Toy.from_dict(toy_dict))
    return properties.printed_mass if mode == "printed" else properties.mass


def _add_toy(builder, toy_dict: dict, color=None, mass_mode: str = "printed") -> None:
    import sapien

    from lego_min.toys import TOY_COLORS

    rgba = color if color is not None else TOY_COLORS[toy_dict["color"]]
    material = sapien.render.RenderMaterial(base_color=list(rgba), roughness=0.6)
    shapes = toy_shapes(toy_dict)
    # one uniform density over the shapes (which overlap) so that the whole weighs what the toy does
    density = toy_mass(toy_dict, mass_mode) / sum(_shape_mesh(*shape).volume for shape in shapes)
    for kind, pose, size in shapes:
        if kind == "box":
            builder.add_box_collision(_sapien_pose(pose), half_size=size["half_size"], density=density)
            builder.add_box_visual(_sapien_pose(pose), half_size=size["half_size"], material=material)
        elif kind == "sphere":
            builder.add_sphere_collision(_sapien_pose(pose), radius=size["radius"], density=density)
            builder.add_sphere_visual(_sapien_pose(pose), radius=size["radius"], material=material)
        else:
            p = _sapien_pose(pose @ _X_TO_Z)  # SAPIEN's x axis onto the cylinder's axis
            builder.add_cylinder_collision(p, radius=size["radius"], half_length=size["half_length"], density=density)
            builder.add_cylinder_visual(p, radius=size["radius"], half_length=size["half_length"], material=material)


def _add_ycb16(builder, entry: dict, mass: float, volume: float) -> None:
    import sapien

    density = mass / max(volume, 1e-9)  # so the convex pieces weigh what the manifest says
    scale = list(entry["scale"])
    builder.add_multiple_convex_collisions_from_file(str(entry["collision_path"]), scale=scale, density=density)
    if entry["visual_path"] is not None and entry.get("texture"):
        builder.add_visual_from_file(str(entry["visual_path"]), scale=scale)  # textured: keep its own material
    else:
        material = sapien.render.RenderMaterial(base_color=list(entry["rgba"]), roughness=0.7)
        visual = entry["visual_path"] or entry["collision_path"]
        builder.add_visual_from_file(str(visual), scale=scale, material=material)


def build_actor(scene, spec: ObjectSpec, name: str, color=None, initial_pose=None, toy_mass_mode: str = "printed"):
    """Build `spec` in a ManiSkillScene as a dynamic actor named `name` (with `color` overriding a toy's)."""
    import sapien

    builder = scene.create_actor_builder()
    if spec.source == "toy":
        _add_toy(builder, spec.toy_dict, color, toy_mass_mode)
    elif spec.source == "ycb":
        geometry = object_geometry(spec)
        _add_ycb16(builder, ycb16_entry(spec.object_id, spec.root), geometry.mass, sum(p.volume for p in geometry.pieces))
    elif spec.source == "maniskill_ycb":
        maniskill_ycb_entry(spec.object_id)  # clear error when missing
        from mani_skill.utils.building.actors.ycb import get_ycb_builder

        builder = get_ycb_builder(scene, spec.object_id)
    else:
        raise UserError(f"ObjectSpec.source must be one of {SOURCES}, got {spec.source!r}")
    builder.initial_pose = initial_pose if initial_pose is not None else sapien.Pose(p=[0, 0, 0.5])
    return builder.build(name=name)
