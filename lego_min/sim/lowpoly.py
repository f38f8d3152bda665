"""A low-poly Panda for the cameras: same links, joints and collisions, decimated visual meshes.

On a CPU renderer (lavapipe) ManiSkill's Panda visuals (~135k triangles) cost most of a camera frame. At
128x128 a pixel spans ~4 mm on the robot, so meshes clustered on a few-millimetre grid look the same.
The decimated meshes are made once from ManiSkill's own visual meshes (vertex clustering, numpy only) and
cached with a URDF that points at them; the agent "panda_lowpoly" loads that URDF.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import trimesh

from lego_min.rendering import configure_vulkan

configure_vulkan()

from mani_skill import PACKAGE_ASSET_DIR  # noqa: E402
from mani_skill.agents.registration import register_agent  # noqa: E402
from mani_skill.agents.robots.panda.panda import Panda  # noqa: E402

from lego_min.paths import data_dir  # noqa: E402

CELL_SIZE = 0.006  # m, vertex-clustering grid; a camera pixel at 128 px covers ~4 mm at the robot
KEEP_BELOW_FACES = 150  # tiny parts (LEDs, logos) are kept as they are
CACHE_VERSION = "v1"
PANDA_DIR = Path(PACKAGE_ASSET_DIR) / "robots" / "panda"
SOURCE_URDF = PANDA_DIR / "panda_v2.urdf"


def cache_dir() -> Path:
    return data_dir() / "cache" / f"panda_lowpoly_{CACHE_VERSION}_{int(CELL_SIZE * 1e4)}"


def lowpoly_urdf_path() -> Path:
    return cache_dir() / "panda_lowpoly.urdf"


def cluster_decimate(mesh: trimesh.Trimesh, cell: float) -> trimesh.Trimesh:
    """Vertex clustering: snap vertices to a grid of `cell` metres, average each cell, drop collapsed faces."""
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)  # merges duplicated vertices
    keys = np.floor(mesh.vertices / cell).astype(np.int64)
    _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, cluster, mesh.vertices)
    vertices = sums / counts[:, None]
    faces = cluster[mesh.faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[keep]
    _, unique = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)  # a face and its twin collapse too
    out = trimesh.Trimesh(vertices, faces[np.sort(unique)], process=True)
    out.remove_unreferenced_vertices()
    return out


def decimate_glb(source: Path, target: Path, cell: float = CELL_SIZE) -> tuple[int, int]:
    """Decimate every coloured part of a glb, keep its colour; returns (faces before, faces after)."""
    scene = trimesh.load(str(source), force="scene")
    parts = []
    before = after = 0
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geom = scene.geometry[name]
        material = geom.visual.material
        color = getattr(material, "baseColorFactor", None)
        color = np.asarray([200, 200, 200, 255] if color is None else color, dtype=np.uint8)
        mesh = trimesh.Trimesh(geom.vertices, geom.faces, process=False).apply_transform(transform)
        before += len(mesh.faces)
        small = cluster_decimate(mesh, cell) if len(mesh.faces) >= KEEP_BELOW_FACES else mesh
        if len(small.faces) == 0:
            continue
        small.visual = trimesh.visual.TextureVisuals(
            material=trimesh.visual.material.PBRMaterial(
                baseColorFactor=color,
                metallicFactor=float(getattr(material, "metallicFactor", 0.0) or 0.0),
                roughnessFactor=float(getattr(material, "roughnessFactor", 0.5) or 0.5),
            )
        )
        after += len(small.faces)
        parts.append(small)
    tmp = target.with_name(f"{target.name}.{os.getpid()}.tmp")
    tmp.write_bytes(trimesh.exchange.gltf.export_glb(trimesh.Scene(parts), include_normals=True))
    tmp.replace(target)  # atomic, so parallel workers never read half a file
    return before, after


def ensure_lowpoly_panda(verbose: bool = False) -> Path:
    """Make (once) the decimated Panda visuals and their URDF; return the URDF's path."""
    urdf = lowpoly_urdf_path()
    PandaLowPoly.urdf_path = str(urdf)  # LEGO_DATA may have moved since import
    if urdf.is_file() and str(PANDA_DIR) in urdf.read_text():  # (a moved venv leaves stale collision paths)
        return urdf
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    text = SOURCE_URDF.read_text()

    def visual(match: re.Match) -> str:
        name = match.group(1)
        target = folder / f"{name}.glb"
        if not target.is_file():
            before, after = decimate_glb(PANDA_DIR / "franka_description/meshes/visual" / f"{name}.glb", target)
            if verbose:
                print(f"{name}: {before} -> {after} triangles")
        return f'filename="{target}"'

    text = re.sub(r'filename="franka_description/meshes/visual/(\w+)\.glb"', visual, text)
    # collisions stay ManiSkill's own: same physics as "panda"
    text = text.replace('filename="franka_description/', f'filename="{PANDA_DIR}/franka_description/')
    tmp = urdf.with_name(f"{urdf.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(urdf)  # atomic: a half-written URDF is never picked up
    return urdf


@register_agent()
class PandaLowPoly(Panda):
    """ManiSkill's Panda with decimated visual meshes (call ensure_lowpoly_panda() before loading it)."""

    uid = "panda_lowpoly"
    urdf_path = str(lowpoly_urdf_path())
