"""Synthetic table-top images with a target mask, for tests, benchmarks and when no demos are rendered yet.

A textured "table", a few distractor shapes and one target object made of 1-3 coloured primitives (boxes,
discs, rings) -- a 2-D cartoon of a Cézanne toy. Deterministic in the seed.
"""

from __future__ import annotations

import cv2
import numpy as np

PALETTE = np.array([[220, 40, 40], [40, 160, 60], [40, 80, 220], [240, 200, 30], [240, 120, 20],
                    [150, 60, 200], [30, 190, 200], [230, 230, 230]], dtype=np.int32)


def _draw_primitive(canvas: np.ndarray, rng: np.random.Generator, centre, scale: float, color) -> None:
    kind = rng.integers(3)
    cx, cy = (int(v) for v in centre)
    color = tuple(int(c) for c in color)
    if kind == 0:  # rotated box
        size = (float(rng.uniform(0.3, 1.0) * scale), float(rng.uniform(0.3, 1.0) * scale))
        corners = cv2.boxPoints(((cx, cy), size, float(rng.uniform(0, 180)))).astype(np.int32)
        cv2.fillPoly(canvas, [corners], color)
    elif kind == 1:  # disc
        cv2.circle(canvas, (cx, cy), max(2, int(rng.uniform(0.2, 0.5) * scale)), color, -1)
    else:  # ring
        radius = max(4, int(rng.uniform(0.3, 0.55) * scale))
        cv2.circle(canvas, (cx, cy), radius, color, max(2, radius // 3))


def synthetic_scene(seed: int, size: int = 128, n_distractors: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """-> rgb uint8 (size, size, 3), target mask bool (size, size)."""
    rng = np.random.default_rng(seed)
    base = rng.integers(90, 170, size=3)
    yy, xx = np.mgrid[0:size, 0:size] / size
    table = base[None, None] + 30 * (yy[..., None] - 0.5) + rng.normal(0, 6, (size, size, 3))
    rgb = np.clip(table, 0, 255).astype(np.uint8)
    for _ in range(n_distractors):
        _draw_primitive(rgb, rng, rng.uniform(0.1, 0.9, 2) * size, size * 0.18, PALETTE[rng.integers(len(PALETTE))])
    target = np.zeros((size, size), np.uint8)
    color = PALETTE[rng.integers(len(PALETTE))]
    centre = rng.uniform(0.3, 0.7, 2) * size
    for _ in range(rng.integers(1, 4)):
        _draw_primitive(target, rng, centre + rng.normal(0, size * 0.06, 2), size * 0.28, (1, 1, 1))
    mask = target.astype(bool)
    shade = rng.uniform(0.75, 1.1, size=(size, size, 1)) * (0.85 + 0.15 * (1 - yy[..., None]))
    rgb[mask] = np.clip(color[None] * shade[mask], 0, 255).astype(np.uint8)
    return rgb, mask


def synthetic_batch(n: int, size: int = 128, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n scenes stacked: rgb (n, size, size, 3), masks (n, size, size)."""
    scenes = [synthetic_scene(seed * 100_003 + i, size) for i in range(n)]
    return np.stack([s[0] for s in scenes]), np.stack([s[1] for s in scenes])
