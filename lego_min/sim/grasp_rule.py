"""A grasp chosen by a rule a policy can predict from the cameras: top-down, near the footprint's centre.

The `best` demos take the argmax of a score over randomly sampled surface points. Where many grasps score
alike (every point of a ring's wall, two parts of a branched toy) the choice jumps with the generator's seed,
and a policy regressing such labels lands between the answers (issue 39: on ring toys the chosen centre
moves a median 3.6 cm between seeds). This rule has no generator in it. Its candidates are computed, not
sampled: every cell of a 5 mm grid laid on the object's footprint (in the footprint's own principal frame, so
the grid turns with the object) and eight closing directions a half-turn apart, each closed top-down a fixed
depth below the top of the material between the fingers. A candidate whose fingers meet an antipodal pair,
fit the jaw and clear the table is feasible; the feasible ones are ranked by one cost, in metres:

    distance of the grasp centre from the footprint's centre
    - `toward_weight` x its offset along a fixed table direction (toward the robot, then a little to -y)
    + `yaw_weight` x the closing axis' angle from the preferred axis (the footprint's short axis when the
      footprint is elongated, the rest pose's closing axis when it is round: spheres and upright cylinders
      keep one wrist angle)

The tilt toward the robot breaks the ties a rule alone cannot (which part of a ring's wall, which of two
symmetric parts) by something the cameras see. Where no top-down candidate is feasible the sampler's
candidates (`sample_grasps`, tilted approaches included) are ranked by the same cost: `terms["fallback"]`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from lego_min.sim.grasps import (
    GraspConfig,
    Grasp,
    PAD_HALF_WIDTH,
    _tcp_frame,
    first_hits,
    grasp_depth,
    is_antipodal,
    outer_surface,
    sample_grasps,
)
from lego_min.sim.panda import PANDA_MAX_OPENING


@dataclass
class RuleConfig:
    """How the rule lays out and ranks its top-down candidates."""

    spacing: float = 0.005  # m: the candidate grid on the footprint
    n_yaws: int = 8  # closing directions over a half-turn, the preferred axis first
    depth_below_top: float = 0.015  # m: the contacts sit this far below the top of the material in the jaw
    round_anisotropy: float = 0.2  # footprints less elongated than this keep the rest pose's closing axis
    toward: tuple[float, float] = (-1.0, -0.25)  # table direction whose side wins a tie: the robot's (base at -x)
    toward_weight: float = 0.3
    yaw_weight: float = 0.002  # m of cost per radian the closing axis turns from the preferred one: a tie-break
    cloud_points: int = 2048  # surface points (fixed seed) the fingers and palm must clear
    max_grasps: int = 12  # feasible grasps returned (the planner tries them in order)


@dataclass
class Footprint:
    """The object seen from above: its centre, principal axes and how elongated it is."""

    center: np.ndarray  # (2,) world x, y of the silhouette's area centroid
    short_axis: np.ndarray  # (2,) unit
    long_axis: np.ndarray  # (2,) unit
    anisotropy: float  # 1 - minor / major spread: 0 round, 1 a line
    cells: np.ndarray  # (N, 2) world x, y of the occupied grid cells, centred on `center` in the principal frame


def footprint(points: np.ndarray, spacing: float) -> Footprint:
    """The silhouette of `points` (N, 3) from above: occupied cells of a `spacing` grid, their centroid and axes.

    The axes come from the cells (an area), not from the points (whose density follows the mesh), and the final
    grid is laid in the principal frame around the centroid, so it turns and moves with the object.
    """
    xy = points[:, :2]
    coarse = np.unique(np.floor(xy / spacing).astype(int), axis=0)
    area = (coarse + 0.5) * spacing
    center = area.mean(axis=0)
    spread = (area - center).T @ (area - center) / len(area)
    eigenvalues, eigenvectors = np.linalg.eigh(spread)  # ascending: column 0 is the short axis
    short, long_ = eigenvectors[:, 0], eigenvectors[:, 1]
    anisotropy = 1.0 - np.sqrt(max(eigenvalues[0], 0.0) / max(eigenvalues[1], 1e-12))
    local = (xy - center) @ np.stack([short, long_], axis=1)
    occupied = np.unique(np.round(local / spacing).astype(int), axis=0) * spacing
    cells = center + occupied @ np.stack([short, long_])
    return Footprint(center, short, long_, float(anisotropy), cells)


def preferred_axis(print_: Footprint, config: GraspConfig, rule: RuleConfig) -> np.ndarray:
    """The closing direction (2,) the wrist would rather take: across an elongated footprint, else the rest pose's."""
    reference = np.asarray(config.closing_reference or GraspConfig.closing_reference, float)[:2]
    axis = print_.short_axis if print_.anisotropy >= rule.round_anisotropy else reference
    return axis if np.dot(axis, reference) >= 0 else -axis


def grasp_cost(center_xy, closing_xy, print_: Footprint, preferred: np.ndarray, rule: RuleConfig) -> np.ndarray:
    """The rule's cost (m) of grasps centred at center_xy (..., 2) closing along closing_xy (..., 2): lower first."""
    offset = np.asarray(center_xy, float) - print_.center
    toward = np.asarray(rule.toward, float) / np.linalg.norm(rule.toward)
    closing = np.asarray(closing_xy, float)
    closing = closing / np.maximum(np.linalg.norm(closing, axis=-1, keepdims=True), 1e-9)
    turn = np.arccos(np.clip(np.abs(closing @ preferred), 0.0, 1.0))  # the jaw is symmetric: modulo pi
    return np.linalg.norm(offset, axis=-1) - rule.toward_weight * (offset @ toward) + rule.yaw_weight * turn


def _closing_directions(preferred: np.ndarray, n: int, reference: np.ndarray) -> np.ndarray:
    """n horizontal unit closing axes (n, 3) a half-turn apart from `preferred`, each signed toward `reference`."""
    base = np.arctan2(preferred[1], preferred[0])
    angles = base + np.pi * np.arange(n) / n
    axes = np.stack([np.cos(angles), np.sin(angles), np.zeros(n)], axis=1)
    flip = axes[:, :2] @ reference[:2] < 0
    axes[flip] *= -1
    return axes


def rule_grasps(mesh: trimesh.Trimesh, center_of_mass, table_z: float = 0.0, config: GraspConfig = GraspConfig(),
                rule: RuleConfig = RuleConfig()) -> list[Grasp]:
    """The rule's feasible grasps on a world-frame mesh, cheapest first (at most rule.max_grasps)."""
    surface = outer_surface(mesh)
    points, _ = trimesh.sample.sample_surface(surface, rule.cloud_points, seed=0)
    cloud = np.concatenate([points, surface.vertices])
    print_ = footprint(cloud, rule.spacing)
    preferred = preferred_axis(print_, config, rule)
    reference = np.asarray(config.closing_reference or GraspConfig.closing_reference, float)
    closings = _closing_directions(preferred, rule.n_yaws, reference)
    # every (cell, closing) pair, in the order of the cost its cell centre would have: the cheap ones are tried first
    cell_of = np.repeat(np.arange(len(print_.cells)), len(closings))
    closing_of = np.tile(np.arange(len(closings)), len(print_.cells))
    pre_cost = grasp_cost(print_.cells[cell_of], closings[closing_of, :2], print_, preferred, rule)
    order = np.argsort(pre_cost, kind="stable")
    found: list[Grasp] = []
    seen: set[tuple] = set()
    for start in range(0, len(order), 128):
        batch = order[start:start + 128]
        for grasp in _top_down(print_.cells[cell_of[batch]], closings[closing_of[batch]], cloud, surface, table_z, config, rule):
            key = (tuple(np.round(grasp.center / 0.002).astype(int)), tuple(np.round(grasp.closing, 3)))
            if key in seen:
                continue
            seen.add(key)
            cost = float(grasp_cost(grasp.center[:2], grasp.closing[:2], print_, preferred, rule))
            grasp.score, grasp.terms["cost"], grasp.terms["fallback"] = -cost, cost, False
            found.append(grasp)
        if len(found) >= rule.max_grasps:
            break
    if not found:  # nothing top-down: the sampler's tilted candidates, ranked by the same cost
        sampled = sample_grasps(mesh, center_of_mass, table_z, config, np.random.default_rng(0))
        for grasp in sampled:
            cost = float(grasp_cost(grasp.center[:2], grasp.closing[:2], print_, preferred, rule))
            grasp.score, grasp.terms["cost"], grasp.terms["fallback"] = -cost, cost, True
        found = sampled
    found.sort(key=lambda g: g.terms["cost"])
    return found[: rule.max_grasps]


def _top_down(cells_xy: np.ndarray, closings: np.ndarray, cloud: np.ndarray, surface: trimesh.Trimesh, table_z: float,
              config: GraspConfig, rule: RuleConfig) -> list[Grasp]:
    """The feasible top-down grasps through cells (B, 2), each closing along its axis (B, 3), in the batch's order."""
    half_open = PANDA_MAX_OPENING / 2
    inner = half_open - 0.003
    orthos = np.stack([-closings[:, 1], closings[:, 0]], axis=1)  # the TCP's x: across the finger pads
    flat = cloud[None, :, :2] - cells_xy[:, None, :]  # (B, P, 2)
    in_jaw = ((np.abs(np.einsum("bpk,bk->bp", flat, orthos)) < PAD_HALF_WIDTH)
              & (np.abs(np.einsum("bpk,bk->bp", flat, closings[:, :2])) < inner))
    has = in_jaw.any(axis=1)
    top = np.where(in_jaw, cloud[None, :, 2], -np.inf).max(axis=1)
    contact_z = top - np.minimum(rule.depth_below_top, 0.5 * (top - table_z))
    mids = np.concatenate([cells_xy, contact_z[:, None]], axis=1)[has]
    closings = closings[has]
    if not len(mids):
        return []
    origins = np.concatenate([mids - half_open * closings, mids + half_open * closings])
    dist, faces = first_hits(origins, np.concatenate([closings, -closings]), surface, half_open)
    n = len(mids)
    out = []
    approach = np.array([0.0, 0.0, -1.0])
    for i in range(n):
        if faces[i] < 0 or faces[n + i] < 0:
            continue
        closing = closings[i]
        c1, c2 = origins[i] + dist[i] * closing, origins[n + i] - dist[n + i] * closing
        m1, m2 = surface.face_normals[faces[i]], surface.face_normals[faces[n + i]]
        if np.dot(m1, closing) > 0 or np.dot(m2, closing) < 0:  # a finger would start inside material
            continue
        width = float(np.linalg.norm(c2 - c1))
        if not config.min_width <= width <= config.max_width or not is_antipodal(c1, m1, c2, m2, config.friction):
            continue
        frame = _tcp_frame(0.5 * (c1 + c2), closing, approach)
        depth = grasp_depth(frame, cloud, table_z, config)
        if depth is None:
            continue
        out.append(Grasp(center=frame[:3, 3] + depth * approach, closing=closing.copy(), approach=approach, width=width,
                         contacts=np.stack([c1, c2]), terms=dict(n1=m1, n2=m2)))
    return out
