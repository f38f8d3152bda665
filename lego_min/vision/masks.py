"""Object masks: from pixels to patches, and where masks come from when the simulator cannot give them.

Patch rule. A patch belongs to the object when at least a fraction `threshold` of its pixels do. The paper
(appendix "DetPooling") selects the "patches overlapping with the object" and gives no number. We default to
DEFAULT_PATCH_THRESHOLD = 0.1, i.e. 26 of a 16x16 patch's 256 pixels:
  * small, so it stays close to "overlapping": every patch where the object is a visible part is kept;
  * not zero, because with any-pixel overlap one stray mask pixel (anti-aliased edges, SAM 2 / box noise)
    adds a patch that is >99% background, and background leaking into the object tokens is what DetPool
    exists to stop. A higher threshold would instead drop thin parts (a mug handle, a ring's wall).
  * an object that reaches the threshold nowhere (tiny, far, mostly occluded) still gets the one patch with
    the largest mask fraction (`object_patches`), so only an object with no mask pixel at all is "not
    visible". `threshold=0` gives the paper's literal any-pixel rule.

Mask sources (`MaskSource`): the simulator's ground truth; a box prompt (the box itself, or the box refined
by OpenCV GrabCut); the paper's mask-noise study (ground-truth box perturbed to an exact IoU with the
original, then the mask derived from the perturbed box); SAM 2 when the `sam2` package and a checkpoint exist.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from lego_min.errors import UserError

DEFAULT_PATCH_THRESHOLD = 0.1


def patch_fractions(masks, patch_size: int) -> torch.Tensor:
    """bool (B,H,W) pixel masks -> (B, N) fraction of each patch's pixels on the object (row-major patches)."""
    m = torch.as_tensor(masks)
    if m.ndim == 2:
        m = m[None]
    if m.ndim != 3:
        raise UserError(f"masks must be bool (B,H,W), got shape {tuple(m.shape)}.")
    H, W = m.shape[-2:]
    if H % patch_size or W % patch_size:
        raise UserError(f"mask size {H}x{W} is not a multiple of patch_size {patch_size}.")
    return F.avg_pool2d(m.float()[:, None], patch_size).flatten(1)


def patch_mask_from_pixels(masks, patch_size: int = 16, threshold: float = DEFAULT_PATCH_THRESHOLD) -> torch.Tensor:
    """bool (B,H,W) -> bool (B, N): patches with at least `threshold` of their pixels on the object.

    threshold=0 means any pixel. No fallback here: see `object_patches` for objects that cover no patch.
    """
    if not 0.0 <= threshold <= 1.0:
        raise UserError(f"threshold must be a fraction in [0, 1], got {threshold}.")
    counts = patch_fractions(masks, patch_size) * patch_size**2
    needed = max(1, math.ceil(threshold * patch_size**2 - 1e-6))  # count pixels: no float ties at the edge
    return counts >= needed - 1e-3


def object_patches(masks, patch_size: int = 16, threshold: float = DEFAULT_PATCH_THRESHOLD):
    """The patch rule plus the fallback -> (patch_mask (B,N) bool, visible (B,) bool).

    Where no patch reaches `threshold` but some pixel is set, the patch with the largest mask fraction is used.
    Where no pixel is set, the patch mask is empty and `visible` is False (DetPool then returns zeros).
    """
    fractions = patch_fractions(masks, patch_size)
    patch_mask = patch_mask_from_pixels(masks, patch_size, threshold)
    visible = fractions.amax(dim=1) > 0
    needs_fallback = visible & ~patch_mask.any(dim=1)
    if needs_fallback.any():
        best = fractions.argmax(dim=1)
        rows = needs_fallback.nonzero(as_tuple=True)[0]
        patch_mask[rows, best[rows]] = True
    return patch_mask, visible


# ----------------------------------------------------------------------------------------------- boxes
def box_from_mask(mask: np.ndarray) -> np.ndarray | None:
    """bool (H,W) -> float box (x0, y0, x1, y1) in pixel-edge coordinates, or None for an empty mask."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.float64)


def box_iou(a, b) -> float:
    """IoU of two (x0, y0, x1, y1) boxes."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def box_to_mask(box, height: int, width: int) -> np.ndarray:
    """Pixels whose centres lie inside the box."""
    x0, y0, x1, y1 = box
    xs, ys = np.arange(width) + 0.5, np.arange(height) + 0.5
    return ((ys >= y0) & (ys < y1))[:, None] & ((xs >= x0) & (xs < x1))[None, :]


def _clip_box(box, height, width):
    return np.array([np.clip(box[0], 0, width), np.clip(box[1], 0, height),
                     np.clip(box[2], 0, width), np.clip(box[3], 0, height)])


def perturb_box_to_iou(box, target_iou: float, rng: np.random.Generator, image_size=None, tries: int = 32):
    """A box with IoU exactly `target_iou` (to 1e-6) with `box`, moved in a random direction.

    The direction is random in (shift x, shift y, log-scale x, log-scale y), normalised by the box size; the
    distance along it is solved by bisection (IoU is 1 at distance 0 and falls to 0, so a root exists).
    With `image_size=(H, W)` the perturbed box is clipped to the image and the IoU is that of the clipped box;
    a direction whose clipped IoU cannot fall to the target is redrawn.
    """
    box = np.asarray(box, dtype=np.float64)
    if not 0.0 < target_iou <= 1.0:
        raise UserError(f"target_iou must be in (0, 1], got {target_iou}.")
    if target_iou == 1.0:
        return box.copy()
    w, h = box[2] - box[0], box[3] - box[1]
    centre = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])

    for _ in range(tries):
        direction = rng.normal(size=4)
        direction /= np.linalg.norm(direction)

        def moved(t):
            cx, cy = centre + t * direction[:2] * (w, h)
            nw, nh = w * math.exp(t * direction[2]), h * math.exp(t * direction[3])
            out = np.array([cx - nw / 2, cy - nh / 2, cx + nw / 2, cy + nh / 2])
            return out if image_size is None else _clip_box(out, *image_size)

        lo, hi = 0.0, 0.25
        while box_iou(box, moved(hi)) > target_iou and hi < 64:
            lo, hi = hi, hi * 2
        if box_iou(box, moved(hi)) > target_iou:
            continue  # clipping keeps this direction above the target: draw another
        for _ in range(80):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if box_iou(box, moved(mid)) > target_iou else (lo, mid)
        return moved(hi)
    raise UserError(f"could not perturb box {box.tolist()} to IoU {target_iou} inside the image {image_size}.")


# ----------------------------------------------------------------------------------------------- sources
class MaskSource:
    """rgb uint8 (H,W,3) -> bool (H,W) mask of the target object.

    `gt_mask` is the simulator's mask when there is one (the box prompt is derived from it when `box` is None);
    `frame_key` seeds per-frame randomness so that a cache rebuild gives the same masks.
    `name` identifies the source and its settings in feature-cache keys.
    """

    name = "mask-source"

    def __call__(self, rgb: np.ndarray, *, gt_mask: np.ndarray | None = None, box=None, frame_key: int = 0):
        raise NotImplementedError

    def _box(self, gt_mask, box):
        if box is not None:
            return np.asarray(box, dtype=np.float64)
        if gt_mask is None:
            raise UserError(f"{type(self).__name__} needs a box prompt or a ground-truth mask to derive one from.")
        return box_from_mask(gt_mask)


class GroundTruthMask(MaskSource):
    """The simulator's segmentation mask, unchanged."""

    name = "gt"

    def __call__(self, rgb, *, gt_mask=None, box=None, frame_key=0):
        if gt_mask is None:
            raise UserError("GroundTruthMask needs gt_mask (the simulator's mask); use BoxPromptMask or Sam2Mask.")
        return np.asarray(gt_mask, dtype=bool)


@dataclass
class BoxPromptMask(MaskSource):
    """Mask from a box prompt: the box region itself, or the box refined with OpenCV GrabCut (`refine="grabcut"`)."""

    refine: str = "box"
    grabcut_iterations: int = 3

    def __post_init__(self):
        if self.refine not in ("box", "grabcut"):
            raise UserError(f"refine must be 'box' or 'grabcut', got {self.refine!r}.")

    @property
    def name(self):
        return f"box-{self.refine}"

    def __call__(self, rgb, *, gt_mask=None, box=None, frame_key=0):
        H, W = rgb.shape[:2]
        box = self._box(gt_mask, box)
        if box is None:
            return np.zeros((H, W), dtype=bool)
        return self.mask_from_box(rgb, box)

    def mask_from_box(self, rgb, box):
        H, W = rgb.shape[:2]
        region = box_to_mask(box, H, W)
        if self.refine == "box" or region.sum() < 16:
            return region
        return region & grabcut(rgb, box, self.grabcut_iterations)


def grabcut(rgb: np.ndarray, box, iterations: int = 3) -> np.ndarray:
    """Foreground pixels by OpenCV GrabCut initialised with `box`; falls back to the box if GrabCut finds none."""
    import cv2

    H, W = rgb.shape[:2]
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    x0, y0 = max(0, x0), max(0, y0)
    rect = (x0, y0, max(1, min(W, x1) - x0), max(1, min(H, y1) - y0))
    labels = np.zeros((H, W), np.uint8)
    bg, fg = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        cv2.grabCut(np.ascontiguousarray(rgb[..., ::-1]), labels, rect, bg, fg, iterations, cv2.GC_INIT_WITH_RECT)
    except cv2.error:
        return box_to_mask(box, H, W)
    mask = (labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD)
    return mask if mask.any() else box_to_mask(box, H, W)


@dataclass
class NoisyBoxMask(MaskSource):
    """The paper's mask-noise study: the ground-truth box perturbed to IoU `iou`, mask derived from that box."""

    iou: float = 0.8
    seed: int = 0
    refine: str = "box"

    @property
    def name(self):
        return f"noisy-box-iou{self.iou:g}-seed{self.seed}-{self.refine}"

    def __call__(self, rgb, *, gt_mask=None, box=None, frame_key=0):
        H, W = rgb.shape[:2]
        box = self._box(gt_mask, box)
        if box is None:
            return np.zeros((H, W), dtype=bool)
        rng = np.random.default_rng([self.seed, int(frame_key)])
        noisy = perturb_box_to_iou(box, self.iou, rng, image_size=(H, W))
        return BoxPromptMask(self.refine).mask_from_box(rgb, noisy)


class Sam2Mask(MaskSource):
    """SAM 2 prompted with a box (as in the paper's real-robot setting). Needs the `sam2` package and a checkpoint."""

    def __init__(self, checkpoint: str, model_cfg: str = "configs/sam2.1/sam2.1_hiera_t.yaml", device: str = "cpu"):
        try:
            from sam2.build_sam import build_sam2
            from sam2.sam2_image_predictor import SAM2ImagePredictor
        except ImportError as error:
            raise ImportError(
                "Sam2Mask needs the optional `sam2` package (pip install sam2) and a SAM 2 checkpoint; "
                "without them use GroundTruthMask (simulation) or BoxPromptMask."
            ) from error
        self.predictor = SAM2ImagePredictor(build_sam2(model_cfg, checkpoint, device=device))
        self.name = f"sam2-{model_cfg.rsplit('/', 1)[-1]}"

    def __call__(self, rgb, *, gt_mask=None, box=None, frame_key=0):
        box = self._box(gt_mask, box)
        if box is None:
            return np.zeros(rgb.shape[:2], dtype=bool)
        self.predictor.set_image(rgb)
        masks, _, _ = self.predictor.predict(box=np.asarray(box)[None], multimask_output=False)
        return np.asarray(masks[0], dtype=bool)


@dataclass
class ColorThresholdMask(MaskSource):
    """The single-colour toys on a real table: pixels whose hue lies near the toy colour's, saturated and
    bright enough not to be table or shadow. No model, no prompt; a first segmenter for a real camera.

    `color` is a toy colour name (lego_min.toys TOY_COLORS) or an RGB triple in 0-1.
    """

    color: str | tuple = "blue"
    hue_tolerance_deg: float = 18.0
    min_saturation: float = 0.35
    min_value: float = 0.2

    def __post_init__(self):
        from lego_min.toys.primitives import TOY_COLORS

        if isinstance(self.color, str):
            if self.color not in TOY_COLORS:
                raise UserError(f"unknown toy colour {self.color!r}; choose one of {sorted(TOY_COLORS)} or give an RGB triple")
            rgb = TOY_COLORS[self.color][:3]
        else:
            rgb = tuple(float(v) for v in self.color)
            if len(rgb) != 3 or not all(0 <= v <= 1 for v in rgb):
                raise UserError(f"ColorThresholdMask.color: expected a toy colour name or 3 values in 0-1, got {self.color!r}")
        self._hue = _hue_deg(np.asarray(rgb, float)[None])[0]

    @property
    def name(self):
        return f"color-{self.color}" if isinstance(self.color, str) else "color-" + "-".join(f"{v:g}" for v in self.color)

    def __call__(self, rgb, *, gt_mask=None, box=None, frame_key=0):
        pixels = np.asarray(rgb, float) / 255.0
        value = pixels.max(axis=-1)
        saturation = np.where(value > 0, (value - pixels.min(axis=-1)) / np.maximum(value, 1e-9), 0.0)
        distance = np.abs((_hue_deg(pixels) - self._hue + 180.0) % 360.0 - 180.0)
        return (distance <= self.hue_tolerance_deg) & (saturation >= self.min_saturation) & (value >= self.min_value)


def _hue_deg(rgb: np.ndarray) -> np.ndarray:
    """Hue in degrees (0-360) of RGB values in 0-1, any leading shape."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return np.degrees(np.arctan2(np.sqrt(3.0) * (g - b), 2.0 * r - g - b)) % 360.0


def mask_source_from_name(name: str) -> MaskSource:
    """Parse a CLI spelling: "gt", "box", "grabcut", "noisy-box:0.8", "noisy-box:0.6:seed=3" or "color:blue"."""
    if name.startswith("color:"):
        return ColorThresholdMask(name.split(":", 1)[1])
    if name == "gt":
        return GroundTruthMask()
    if name == "box":
        return BoxPromptMask("box")
    if name == "grabcut":
        return BoxPromptMask("grabcut")
    if name.startswith("noisy-box:"):
        parts = name.split(":")[1:]
        seed = 0
        for part in parts[1:]:
            if not part.startswith("seed="):
                raise UserError(f"bad mask source {name!r}: expected noisy-box:IOU[:seed=N].")
            seed = int(part[5:])
        return NoisyBoxMask(iou=float(parts[0]), seed=seed)
    raise UserError(f"unknown mask source {name!r}; use gt, box, grabcut, noisy-box:IOU[:seed=N] or color:<toy colour>.")
