"""Human masks from depth, as the reference study computes them (dissertation 3.4.3).

A floor plane is fitted to a background depth image; a pixel is the person when it is nearer
than the floor by more than the floor depth tolerance (FDT, 0.05 of the floor depth), raised in
steps while the foreground exceeds 15 % of the image. The mask is then corrected: ROI, opening,
closing, hole filling, opening. Depth corrupted by sunlight (large zero or saturated regions) is
detected and its mask flagged, never silently kept.

For a flat floor seen by a pinhole camera, 1/depth is an affine function of the pixel (row,
column), whatever the camera's height, pitch or intrinsics: the floor is fitted in that form.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from walkit_data.dataset.inputs import scale_roi
from walkit_data.dataset.options import MaskOptions

DepthImage = npt.NDArray[np.uint16]
BoolImage = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class FloorModel:
    """The floor plane as 1/depth = a·row + b·col + c (depth in mm), and where it was fitted.

    Attributes:
        a, b, c: the plane's coefficients.
        shape: the image shape it was fitted on.
        inlier_fraction: share of the background's valid pixels within 2 % of the plane.
    """

    a: float
    b: float
    c: float
    shape: tuple[int, int]
    inlier_fraction: float

    def depth(self) -> npt.NDArray[np.float64]:
        """Floor depth (mm) at every pixel; +inf above the horizon (the floor is not there)."""
        rows = np.arange(self.shape[0], dtype=np.float64)[:, None]
        cols = np.arange(self.shape[1], dtype=np.float64)[None, :]
        inverse = self.a * rows + self.b * cols + self.c
        with np.errstate(divide="ignore"):
            return np.where(inverse > 0, 1.0 / np.maximum(inverse, 1e-12), np.inf)


def valid_depth(depth: DepthImage, saturation_mm: int) -> BoolImage:
    """Pixels with a real depth return: neither 0 (no return) nor saturated."""
    return (depth > 0) & (depth < saturation_mm)


def background_image(depths: Sequence[DepthImage], *, saturation_mm: int = 65_000) -> DepthImage:
    """A background (floor) depth image from frames in which the person moves.

    Each pixel takes the 80th percentile of its valid depths over the frames: the floor is the
    farthest surface, and the person covers a pixel only in part of the frames.

    Args:
        depths: uint16 depth frames (mm) of one camera setup.
        saturation_mm: depth at or above this is no return.

    Returns:
        uint16 depth; 0 where no frame had a valid depth.

    Raises:
        ValueError: no frames, or frames of different shapes.
    """
    if not depths:
        raise ValueError("a background needs at least one depth frame")
    stack = np.stack(depths).astype(np.float64)
    stack[(stack <= 0) | (stack >= saturation_mm)] = np.inf  # sorts after every valid depth
    stack.sort(axis=0)
    count = np.sum(np.isfinite(stack), axis=0)
    # The 80th percentile of each pixel's valid depths (linear interpolation, as numpy's).
    position = 0.8 * np.maximum(count - 1, 0)
    low = np.floor(position).astype(np.int64)
    high_index = np.minimum(low + 1, np.maximum(count - 1, 0))
    below = np.take_along_axis(stack, low[None], axis=0)[0]
    above = np.take_along_axis(stack, high_index[None], axis=0)[0]
    below[count == 0] = above[count == 0] = 0.0  # never valid: avoid inf - inf
    high = below + (position - low) * (above - below)
    high[count == 0] = 0.0
    background: DepthImage = np.round(high).astype(np.uint16)
    return background


def fit_floor(
    background: DepthImage, *, saturation_mm: int = 65_000, iterations: int = 200, seed: int = 0
) -> FloorModel:
    """Fit the floor plane to a background depth image (RANSAC, then least squares on inliers).

    Args:
        background: uint16 depth (mm).
        saturation_mm: depth at or above this is no return.
        iterations: RANSAC hypotheses (seeded: the same image gives the same plane).
        seed: RANSAC seed.

    Returns:
        The floor model.

    Raises:
        ValueError: fewer than 3 % of the pixels (or 30) have a valid depth.
    """
    valid = valid_depth(background, saturation_mm)
    rows, cols = np.nonzero(valid)
    if len(rows) < max(30, 0.03 * background.size):
        raise ValueError("background depth has too few valid pixels to fit a floor")
    inverse = 1.0 / background[rows, cols].astype(np.float64)
    design = np.column_stack((rows, cols, np.ones(len(rows)))).astype(np.float64)
    rng = np.random.default_rng(seed)
    # Subsample for the hypotheses' scoring: a plane needs few points to be judged.
    probe = rng.choice(len(rows), size=min(len(rows), 4000), replace=False)
    best: npt.NDArray[np.float64] = np.zeros(3)
    best_score = -1
    for _ in range(iterations):
        pick = rng.choice(len(rows), size=3, replace=False)
        try:
            coeffs = np.asarray(np.linalg.solve(design[pick], inverse[pick]), dtype=np.float64)
        except np.linalg.LinAlgError:
            continue
        predicted = design[probe] @ coeffs
        score = int(np.sum(np.abs(predicted - inverse[probe]) <= 0.02 * inverse[probe]))
        if score > best_score:
            best, best_score = coeffs, score
    for _ in range(3):
        inliers = np.abs(design @ best - inverse) <= 0.02 * inverse
        if inliers.sum() < 3:
            break
        best = np.asarray(
            np.linalg.lstsq(design[inliers], inverse[inliers], rcond=None)[0], dtype=np.float64
        )
    inliers = np.abs(design @ best - inverse) <= 0.02 * inverse
    return FloorModel(
        float(best[0]),
        float(best[1]),
        float(best[2]),
        (int(background.shape[0]), int(background.shape[1])),
        float(inliers.mean()),
    )


@dataclass(frozen=True)
class MaskResult:
    """A human mask and how it came out.

    Attributes:
        mask: bool H×W, True on the person.
        valid: False when the depth is corrupted (the mask must not be used).
        reason: why it is invalid ("" when valid).
        tolerance: the floor depth tolerance finally used.
        foreground: foreground fraction of the whole image before correction.
        invalid_fraction: zero/saturated share of the depth inside the ROI.
    """

    mask: BoolImage
    valid: bool
    reason: str
    tolerance: float
    foreground: float
    invalid_fraction: float


def _kernel(size: int) -> npt.NDArray[np.uint8]:
    return np.asarray(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)), dtype=np.uint8)


def _roi_box(shape: tuple[int, int], options: MaskOptions) -> tuple[int, int, int, int]:
    if options.roi is None:
        return (0, shape[0], 0, shape[1])
    return scale_roi(options.roi, shape)


def _fill_holes(mask: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """Binary hole filling: background not reachable from the border becomes foreground."""
    padded = np.zeros((mask.shape[0] + 2, mask.shape[1] + 2), dtype=np.uint8)
    padded[1:-1, 1:-1] = mask > 0
    flood = padded.copy()
    seed_mask = np.zeros((padded.shape[0] + 2, padded.shape[1] + 2), dtype=np.uint8)
    cv2.floodFill(flood, seed_mask, (0, 0), 1)
    holes = flood[1:-1, 1:-1] == 0
    return np.asarray((mask > 0) | holes, dtype=np.uint8)


def correct_mask(mask: BoolImage, options: MaskOptions) -> BoolImage:
    """The study's correction: ROI, opening, closing, hole filling, opening.

    Kernel sizes scale with the frame (3 and 5 px at 160 px wide).

    Args:
        mask: the raw foreground.
        options: mask options (the ROI).

    Returns:
        The corrected mask.
    """
    height, width = mask.shape
    row0, row1, col0, col1 = _roi_box((height, width), options)
    kept = np.zeros(mask.shape, dtype=np.uint8)
    kept[row0:row1, col0:col1] = mask[row0:row1, col0:col1]
    small = max(3, 2 * round(width / 160) + 1)
    large = small + 2
    opened = cv2.morphologyEx(kept, cv2.MORPH_OPEN, _kernel(small))
    closed = cv2.morphologyEx(opened, cv2.MORPH_CLOSE, _kernel(large))
    filled = _fill_holes(np.asarray(closed, dtype=np.uint8))
    final = cv2.morphologyEx(filled, cv2.MORPH_OPEN, _kernel(small))
    out: BoolImage = final.astype(bool)
    return out


def human_mask(
    depth: DepthImage,
    floor: FloorModel | npt.NDArray[np.float64],
    options: MaskOptions | None = None,
) -> MaskResult:
    """Compute and correct the human mask of one depth frame.

    Args:
        depth: uint16 depth (mm).
        floor: the floor model, or its depth image (`FloorModel.depth()`, for speed over many
            frames of one trial).
        options: mask options (defaults of the reference study).

    Returns:
        The mask and its verdict; a sun-corrupted frame is `valid=False` with the reason.
    """
    options = options or MaskOptions()
    floor_depth = floor.depth() if isinstance(floor, FloorModel) else floor
    if floor_depth.shape != depth.shape:
        raise ValueError(f"floor shape {floor_depth.shape} differs from depth {depth.shape}")
    valid = valid_depth(depth, options.saturation_mm)
    values = depth.astype(np.float64)
    finite = np.isfinite(floor_depth)
    relative = np.where(finite & valid, values / np.where(finite, floor_depth, 1.0), np.inf)
    tolerance = options.floor_tolerance
    raw = relative < 1.0 - tolerance
    while raw.mean() > options.max_foreground and tolerance + 1e-9 < options.max_tolerance:
        tolerance = min(options.max_tolerance, tolerance + options.tolerance_step)
        raw = relative < 1.0 - tolerance
    row0, row1, col0, col1 = _roi_box(depth.shape[:2], options)
    invalid_fraction = float(1.0 - valid[row0:row1, col0:col1].mean())
    mask = correct_mask(raw, options)
    reason = ""
    if invalid_fraction > options.sun_invalid_fraction:
        reason = (
            f"sun-corrupted depth: {100 * invalid_fraction:.1f} % of the ROI has no valid depth "
            f"(limit {100 * options.sun_invalid_fraction:.1f} %)"
        )
    return MaskResult(
        mask, not reason, reason, round(tolerance, 6), float(raw.mean()), invalid_fraction
    )


def dice(predicted: BoolImage, truth: BoolImage) -> tuple[float, float]:
    """Dice of a mask against the truth: (mean over background and foreground, foreground only).

    The mean follows docs/design.md (n = 2 classes); a class absent from both masks scores 1.
    """

    def one(p: BoolImage, t: BoolImage) -> float:
        total = int(p.sum()) + int(t.sum())
        return 1.0 if total == 0 else 2.0 * int(np.logical_and(p, t).sum()) / total

    foreground = one(predicted, truth)
    background = one(~predicted, ~truth)
    return (foreground + background) / 2.0, foreground
