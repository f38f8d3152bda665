"""Pictures of toys: a matplotlib gallery PNG grouped by number of primitives, and an offline meshcat page."""

from __future__ import annotations

import base64
import warnings
from pathlib import Path

import numpy as np
import trimesh

from lego_min.errors import UserError
from lego_min.toys.meshes import COARSE, stable_rest_transform, toy_mesh
from lego_min.toys.toy import MAX_PRIMITIVES, Toy

LIGHT = np.array([-0.4, -0.6, 0.7]) / np.linalg.norm([-0.4, -0.6, 0.7])


def _pick_per_group(toys: list[Toy], per_group: int) -> dict[int, list[Toy]]:
    """Up to `per_group` toys for each number of primitives; singles spread evenly over the kinds."""
    groups: dict[int, list[Toy]] = {n: [] for n in range(1, MAX_PRIMITIVES + 1)}
    for toy in toys:
        groups[toy.n_primitives].append(toy)
    # Round-robin over kinds so the single-primitive row shows cuboids, spheres, cylinders and rings.
    by_kind: dict[str, list[Toy]] = {}
    for toy in groups[1]:
        by_kind.setdefault(toy.primitives[0].kind, []).append(toy)
    singles, queues = [], list(by_kind.values())
    while queues and len(singles) < per_group:
        for queue in list(queues):
            if queue and len(singles) < per_group:
                singles.append(queue.pop(0))
        queues = [q for q in queues if q]
    groups[1] = singles
    return {n: g[:per_group] for n, g in groups.items() if g}


def shaded_faces(mesh: trimesh.Trimesh, rgba) -> np.ndarray:
    """Per-face colours under one directional light plus ambient (matplotlib has no lighting of its own)."""
    diffuse = np.clip(mesh.face_normals @ LIGHT, 0.0, 1.0)
    shade = 0.35 + 0.65 * diffuse
    colors = np.tile(np.asarray(rgba, dtype=float), (len(mesh.faces), 1))
    colors[:, :3] = np.clip(colors[:, :3] * shade[:, None], 0.0, 1.0)
    return colors


def draw_toy(ax, toy: Toy, mesh: trimesh.Trimesh | None = None, label: bool = True) -> None:
    """Draw one toy into a matplotlib 3-D axes, resting on its stable face, at its own scale."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    mesh = (toy_mesh(toy, COARSE) if mesh is None else mesh).copy()
    mesh.apply_transform(stable_rest_transform(mesh))
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    elev, azim = np.deg2rad(22.0), np.deg2rad(-58.0)
    eye = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    # Back-face culling: matplotlib sorts polygons by depth only, so hidden faces can poke through; a
    # closed mesh never shows faces turned away from the camera.
    front = mesh.face_normals @ eye > 0
    colors = shaded_faces(mesh, toy.rgba)[front]
    # Edges drawn in the face colour hide the hairline seams between triangles.
    ax.add_collection3d(Poly3DCollection(mesh.triangles[front], facecolors=colors, edgecolors=colors, linewidths=0.6))
    half = float(np.max(mesh.extents)) / 2 * 0.85
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_zlim(-half, half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=22.0, azim=-58.0)
    ax.set_axis_off()
    if label:
        size_cm = float(np.max(mesh.extents)) * 100
        ax.set_title(f"{toy.toy_id} · {size_cm:.0f} cm", fontsize=7, pad=-6, color="0.25")


def gallery(toys: list[Toy], path, per_group: int = 8, title: str | None = None, dpi: int = 110) -> Path:
    """PNG of up to `per_group` toys in each row, one row per number of primitives, in their colours."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if not toys:
        raise UserError("gallery needs at least one toy")
    if per_group < 1:
        raise UserError(f"per_group must be at least 1, got {per_group}")
    groups = _pick_per_group(toys, per_group)
    n_rows, n_cols = len(groups), max(len(g) for g in groups.values())
    cell = 1.55
    fig = plt.figure(figsize=(cell * n_cols + 0.9, cell * n_rows + 0.5), facecolor="white")
    first_axes = {}
    for row, (n, row_toys) in enumerate(groups.items()):
        for col, toy in enumerate(row_toys):
            ax = fig.add_subplot(n_rows, n_cols, row * n_cols + col + 1, projection="3d")
            ax.set_facecolor("white")
            draw_toy(ax, toy)
            first_axes.setdefault(n, ax)
    fig.suptitle(title or f"Cézanne toys ({len(toys)} in the set)", fontsize=12, y=0.995)
    top = 1 - 0.45 / fig.get_figheight()
    fig.subplots_adjust(left=0.9 / fig.get_figwidth(), right=0.995, bottom=0.0, top=top, wspace=0.0, hspace=0.08)
    for n, ax in first_axes.items():
        box = ax.get_position()
        label = f"{n} primitive{'s' if n > 1 else ''}"
        fig.text(0.45 / fig.get_figwidth(), (box.y0 + box.y1) / 2, label, rotation=90, va="center", ha="center", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, facecolor="white")
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------------------
# meshcat: the page is built here, without meshcat's zmq/websocket server. We pack the same msgpack
# commands the server would store and embed meshcat's bundled three.js viewer, so the HTML opens offline.


def _meshcat_command_js(command) -> str:
    import umsgpack

    data = base64.b64encode(umsgpack.packb(command.lower())).decode("ascii")
    return (
        f'fetch("data:application/octet-binary;base64,{data}").then(r => r.arrayBuffer())'
        ".then(b => viewer.handle_command_bytearray(new Uint8Array(b)));\n"
    )


def scene_html(toys: list[Toy], path, max_toys: int = 25, spacing: float = 0.05) -> Path:
    """Static HTML page (meshcat viewer, opens offline) with toys resting on the floor grid at true size.

    One row per number of primitives, about max_toys / 5 toys a row.
    """
    with warnings.catch_warnings():  # importing meshcat imports its zmq server, which warns about tornado
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        from meshcat import commands, geometry
        from meshcat.path import Path as SceneryPath

    if not toys:
        raise UserError("scene_html needs at least one toy")
    groups = _pick_per_group(toys, max(1, max_toys // MAX_PRIMITIVES))
    rows = [[] for _ in groups]
    row_names = [f"{n}_primitive{'s' if n > 1 else ''}" for n in groups]
    for row, row_toys in enumerate(groups.values()):
        for toy in row_toys:
            mesh = toy_mesh(toy, COARSE)
            mesh.apply_transform(stable_rest_transform(mesh))
            mesh.apply_translation([-mesh.bounds[:, 0].mean(), -mesh.bounds[:, 1].mean(), -mesh.bounds[0, 2]])
            rows[row].append((toy, mesh))
    shown = [toy for row in rows for toy, _ in row]
    pitch = max(float(np.max(mesh.extents[:2])) for row in rows for _, mesh in row) + spacing
    js = ""
    for row, items in enumerate(rows):
        for col, (toy, mesh) in enumerate(items):
            flat = mesh.copy()
            flat.unmerge_vertices()  # one vertex per face corner: the viewer then shades faces flat
            r, g, b, _ = toy.rgba
            material = geometry.MeshLambertMaterial(color=int(r * 255) << 16 | int(g * 255) << 8 | int(b * 255))
            node = SceneryPath(("meshcat", "toys", row_names[row], toy.toy_id))
            js += _meshcat_command_js(
                commands.SetObject(geometry.TriangularMeshGeometry(flat.vertices, flat.faces), material, node)
            )
            offset = np.eye(4)
            offset[:2, 3] = [col * pitch, -row * pitch]
            js += _meshcat_command_js(commands.SetTransform(offset, node))
    viewer_js = (Path(meshcat.viewer_assets_path()) / "dist" / "main.min.js").read_text()
    html = f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>Cézanne toys ({len(shown)} of {len(toys)})</title>
<style>body {{margin: 0;}} #meshcat-pane {{width: 100vw; height: 100vh; overflow: hidden;}}</style></head>
<body>
<div id="meshcat-pane"></div>
<script>{viewer_js}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
{js}</script>
</body>
</html>
"""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html, encoding="utf-8")
    return path
