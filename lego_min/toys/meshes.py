"""Triangle meshes of primitives and toys (trimesh, metres, toy frame), mass properties, and print-ready STL.

The toy mesh is the boolean union of its primitives when trimesh's `manifold` engine (the manifold3d
package) is installed: one watertight shell with the true volume. Without it the primitives are
concatenated; slicers merge overlapping shells when printing, but the volume then double-counts overlaps.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from lego_min.errors import UserError
from lego_min.toys.primitives import Primitive
from lego_min.toys.toy import Toy

PLA_DENSITY = 1240.0  # kg/m^3
BED_SIZE_MM = 256.0  # Bambu P1P build volume, 256 mm cube (paper, Appendix "Toy Manufacturing")
MIN_WALL_MM = 1.2  # thinner ring walls snapped when taken off the bed (the paper thickened them)
# The paper's slicer settings (appendix tables): 10% sparse infill, 2 wall loops of 0.62 mm lines.
PRINT_INFILL = 0.10
PRINT_SHELL_M = 2 * 0.62e-3


@dataclass(frozen=True)
class MeshResolution:
    """Segment counts: `fine` for STL / simulation, `coarse` for pictures."""

    sections: int = 64  # around a cylinder or ring
    sphere_subdivisions: int = 3  # icosphere: 3 -> 1280 faces


FINE = MeshResolution()
COARSE = MeshResolution(sections=28, sphere_subdivisions=2)


def primitive_mesh(p: Primitive, resolution: MeshResolution = FINE, posed: bool = True) -> trimesh.Trimesh:
    """Mesh of one primitive, in the toy frame (or its local frame with posed=False)."""
    s = p.size
    if p.kind == "cuboid":
        mesh = trimesh.creation.box(extents=(s["length"], s["width"], s["height"]))
    elif p.kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=resolution.sphere_subdivisions, radius=s["diameter"] / 2)
    elif p.kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=s["diameter"] / 2, height=s["height"], sections=resolution.sections)
    elif p.kind == "ring":
        outer = s["outer_diameter"] / 2
        mesh = trimesh.creation.annulus(
            r_min=outer - s["wall"], r_max=outer, height=s["height"], sections=resolution.sections
        )
    else:  # Primitive validates its kind, so this is a programming error
        raise UserError(f"unknown primitive kind {p.kind!r}")
    if posed:
        mesh.apply_transform(p.transform())
    return mesh


def boolean_union_available() -> bool:
    try:
        return "manifold" in trimesh.boolean.engines_available
    except AttributeError:  # older trimesh
        return False


def toy_mesh(toy: Toy, resolution: MeshResolution = FINE, union: bool = True) -> trimesh.Trimesh:
    """One mesh of the whole toy in its frame: the union of the primitives (or their concatenation)."""
    parts = [primitive_mesh(p, resolution) for p in toy.primitives]
    if len(parts) == 1:
        return parts[0]
    if union and boolean_union_available():
        return trimesh.boolean.union(parts, engine="manifold")
    return trimesh.util.concatenate(parts)


@dataclass
class MassProperties:
    """Rigid-body properties of a solid PLA toy, in the toy frame (SI units)."""

    mass: float  # kg
    volume: float  # m^3
    center_of_mass: tuple[float, float, float]  # m
    inertia: list[list[float]]  # kg m^2, about the centre of mass, toy axes
    bounds: list[list[float]]  # [[xmin, ymin, zmin], [xmax, ymax, zmax]] m
    extents: tuple[float, float, float]  # m
    printed_mass: float  # kg, estimate for the paper's prints (solid shell + 10% infill), see printed_mass()


def printed_mass(volume: float, area: float, density: float = PLA_DENSITY, infill: float = PRINT_INFILL,
                 shell: float = PRINT_SHELL_M) -> float:
    """Rough mass (kg) of a print: a solid shell of thickness `shell` (m) over the surface, sparse infill inside."""
    shell_volume = min(volume, area * shell)
    return density * (shell_volume + infill * (volume - shell_volume))


def toy_mass_properties(toy: Toy, density: float = PLA_DENSITY, mesh: trimesh.Trimesh | None = None) -> MassProperties:
    """Mass, centre of mass and inertia of the solid toy (needs the union for overlaps to count once)."""
    if mesh is None and toy.n_primitives > 1 and not boolean_union_available():
        warnings.warn(
            "trimesh has no boolean engine (pip install manifold3d): overlapping primitives are counted twice "
            "in the mass", stacklevel=2,
        )
    mesh = (toy_mesh(toy) if mesh is None else mesh).copy()
    mesh.density = density
    return MassProperties(
        mass=float(mesh.mass),
        volume=float(mesh.volume),
        center_of_mass=tuple(float(x) for x in mesh.center_mass),
        inertia=mesh.moment_inertia.tolist(),
        bounds=mesh.bounds.tolist(),
        extents=tuple(float(x) for x in mesh.extents),
        printed_mass=printed_mass(float(mesh.volume), float(mesh.area), density),
    )


def toy_bounds(toy: Toy) -> np.ndarray:
    """Axis-aligned bounding box of the toy in its frame, (2, 3) metres."""
    return toy_mesh(toy, COARSE, union=False).bounds


# ---------------------------------------------------------------------------------------------------------
# 3-D printing


@dataclass
class PrintReport:
    """What `export_stl` did to make a toy printable, and what to watch out for."""

    toy_id: str
    path: str
    scale: float  # 1.0 = true size; < 1 when shrunk to fit the bed
    extents_mm: tuple[float, float, float]
    volume_cm3: float
    mass_g: float  # solid PLA
    printed_mass_g: float  # estimate with the paper's 10% infill and 2 walls
    watertight: bool
    thin_walls: list[dict] = field(default_factory=list)  # ring walls below min_wall_mm after scaling

    def to_dict(self) -> dict:
        return asdict(self)


def stable_rest_transform(mesh: trimesh.Trimesh) -> np.ndarray:
    """Rotation that rests the mesh on its lowest stable face, then the yaw that best fits a square bed.

    The convex-hull face whose plane is nearest the centre of mass is always a stable resting face (the
    foot of the perpendicular from the centre of mass lies inside it), and it is the one with the lowest
    centre of mass: a steady pose for printing, found in milliseconds instead of trimesh's pose search.
    """
    hull = mesh.convex_hull
    center = mesh.center_mass if mesh.is_watertight else hull.center_mass
    distances = np.einsum("ij,ij->i", hull.face_normals, hull.triangles[:, 0] - center)
    down = hull.face_normals[int(np.argmin(distances))]
    rotation = trimesh.geometry.align_vectors(down, [0.0, 0.0, -1.0])
    points = trimesh.transform_points(hull.vertices, rotation)[:, :2]
    # The bed is a square: spin about z to the angle with the smallest square footprint.
    angles = np.deg2rad(np.arange(0.0, 90.0, 3.0))
    c, s = np.cos(angles), np.sin(angles)
    x = points[:, None, 0] * c - points[:, None, 1] * s
    y = points[:, None, 0] * s + points[:, None, 1] * c
    side = np.maximum(x.max(0) - x.min(0), y.max(0) - y.min(0))
    yaw = trimesh.transformations.rotation_matrix(angles[int(np.argmin(side))], [0.0, 0.0, 1.0])
    return yaw @ rotation


def print_ready_mesh(
    toy: Toy,
    bed_mm: float = BED_SIZE_MM,
    stable_pose: bool = True,
    mesh: trimesh.Trimesh | None = None,
) -> tuple[trimesh.Trimesh, float]:
    """The toy in millimetres, resting on the bed (min z = 0, centred in x, y), shrunk if it exceeds the bed."""
    mesh = (toy_mesh(toy) if mesh is None else mesh).copy()
    mesh.apply_scale(1000.0)  # metres -> millimetres: slicers read STL in mm
    if stable_pose:
        mesh.apply_transform(stable_rest_transform(mesh))
    scale = min(1.0, bed_mm / float(np.max(mesh.extents)))
    if scale < 1.0:
        mesh.apply_scale(scale)
    low, high = mesh.bounds
    mesh.apply_translation([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, -low[2]])
    return mesh, scale


def thin_ring_walls(toy: Toy, scale: float = 1.0, min_wall_mm: float = MIN_WALL_MM) -> list[dict]:
    """Rings whose wall, after scaling, is thinner than `min_wall_mm`."""
    out = []
    for i, p in enumerate(toy.primitives):
        if p.kind == "ring":
            wall_mm = p.size["wall"] * 1000.0 * scale
            if wall_mm < min_wall_mm:
                out.append({"primitive": i, "wall_mm": round(wall_mm, 3), "min_wall_mm": min_wall_mm})
    return out


def export_stl(
    toy: Toy,
    path,
    bed_mm: float = BED_SIZE_MM,
    min_wall_mm: float = MIN_WALL_MM,
    stable_pose: bool = True,
    mesh: trimesh.Trimesh | None = None,
) -> PrintReport:
    """Write a print-ready binary STL (mm, on the bed, fits a `bed_mm` cube) and report what was done."""
    if not (bed_mm > 0 and math.isfinite(bed_mm)):
        raise UserError(f"bed_mm must be a positive number of millimetres, got {bed_mm!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    solid = toy_mesh(toy) if mesh is None else mesh
    printable, scale = print_ready_mesh(toy, bed_mm=bed_mm, stable_pose=stable_pose, mesh=solid)
    printable.export(path, file_type="stl")
    volume_cm3 = float(printable.volume) / 1000.0
    return PrintReport(
        toy_id=toy.toy_id,
        path=str(path),
        scale=round(scale, 4),
        extents_mm=tuple(round(float(x), 2) for x in printable.extents),
        volume_cm3=round(volume_cm3, 3),
        mass_g=round(volume_cm3 * PLA_DENSITY / 1000.0, 2),  # 1240 kg/m^3 = 1.24 g/cm^3
        printed_mass_g=round(1000.0 * printed_mass(float(printable.volume) * 1e-9, float(printable.area) * 1e-6), 2),
        watertight=bool(printable.is_watertight),
        thin_walls=thin_ring_walls(toy, scale, min_wall_mm),
    )


def export_sim_mesh(toy: Toy, path, mesh: trimesh.Trimesh | None = None) -> Path:
    """Write the toy mesh for the simulator: Wavefront OBJ, metres, toy frame (the pose a spec describes)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    (toy_mesh(toy) if mesh is None else mesh).export(path, file_type="obj", include_normals=False)
    return path
