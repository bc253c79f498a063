"""DIF and ADD decoder inputs over a window of frames, and their preprocessing (docs/design.md).

The same code serves the dataset loaders and the decoder (offline training and online decoding),
so an input computed while training is exactly the input seen on the walker.
"""

from __future__ import annotations

from collections import deque
from typing import Final, Literal

import cv2
import numpy as np
import numpy.typing as npt

from walkit_data.contracts import WINDOW_LENGTH

Roi = tuple[int, int, int, int]
InputKind = Literal["dif", "add"]
FloatImage = npt.NDArray[np.float32]

#: The reference study's crop for 480×480 frames: rows 60–450, columns 85–365 (row0, row1, col0,
#: col1; end-exclusive, as numpy slices).
REFERENCE_ROI_480: Final[Roi] = (60, 450, 85, 365)
_REFERENCE_SIZE: Final = 480
INPUT_SIZE: Final = 224
INPUT_KINDS: Final[tuple[str, ...]] = ("dif", "add")


def scale_roi(roi: Roi, shape: tuple[int, ...], *, reference: int = _REFERENCE_SIZE) -> Roi:
    """Scale a region of interest given for `reference`×`reference` frames to a frame shape.

    Args:
        roi: (row0, row1, col0, col1) in the reference frame, end-exclusive.
        shape: the target frame's shape; its first two entries are height and width.
        reference: the side of the square frame `roi` was given for.

    Returns:
        The region (row0, row1, col0, col1) in the target frame, clipped to it, never empty.

    Raises:
        ValueError: the region is empty or outside the reference frame.
    """
    row0, row1, col0, col1 = roi
    if not (0 <= row0 < row1 <= reference and 0 <= col0 < col1 <= reference):
        raise ValueError(f"region of interest {roi} is empty or outside a {reference}² frame")
    height, width = int(shape[0]), int(shape[1])
    r0 = min(round(row0 * height / reference), height - 1)
    r1 = max(min(round(row1 * height / reference), height), r0 + 1)
    c0 = min(round(col0 * width / reference), width - 1)
    c1 = max(min(round(col1 * width / reference), width), c0 + 1)
    return (r0, r1, c0, c1)


def _check_window(window: npt.NDArray[np.generic]) -> None:
    if window.ndim not in (3, 4):
        raise ValueError(f"a window is T×H×W or T×H×W×C, got shape {window.shape}")
    if window.shape[0] < 2:
        raise ValueError(f"a window needs at least 2 frames, got {window.shape[0]}")


def dif_input(window: npt.NDArray[np.uint8]) -> FloatImage:
    """DIF input: the last frame of the window minus its first, in [-255, 255].

    Args:
        window: T×H×W×C (or T×H×W) uint8 frames, oldest first.

    Returns:
        float32 H×W×C (or H×W).

    Raises:
        ValueError: the window has fewer than 2 frames or the wrong number of axes.
    """
    _check_window(window)
    dif: FloatImage = window[-1].astype(np.float32) - window[0].astype(np.float32)
    return dif


def add_input(window: npt.NDArray[np.uint8]) -> FloatImage:
    """ADD input: the sum of the window's frames, in [0, 255 T].

    Args:
        window: T×H×W×C (or T×H×W) uint8 frames, oldest first.

    Returns:
        float32 H×W×C (or H×W).

    Raises:
        ValueError: the window has fewer than 2 frames or the wrong number of axes.
    """
    _check_window(window)
    # float32 holds the exact sum of up to 65 793 uint8 values, far beyond any window.
    total: FloatImage = window.sum(axis=0, dtype=np.float32)
    return total


class RunningAdd:
    """ADD over a sliding window for online decoding: one add and one subtract per frame.

    Args:
        window_length: frames per window (4 in the reference study).
    """

    def __init__(self, window_length: int = WINDOW_LENGTH) -> None:
        if window_length < 2:
            raise ValueError(f"window_length must be at least 2, got {window_length}")
        self.window_length = window_length
        self._frames: deque[npt.NDArray[np.uint8]] = deque()
        self._sum: FloatImage | None = None

    def __repr__(self) -> str:
        return f"RunningAdd(window_length={self.window_length})"

    def reset(self) -> None:
        """Forget every frame seen so far."""
        self._frames.clear()
        self._sum = None

    def push(self, frame: npt.NDArray[np.uint8]) -> FloatImage | None:
        """Add the newest frame.

        Args:
            frame: H×W×C (or H×W) uint8, the same shape every time.

        Returns:
            A copy of the sum of the last `window_length` frames once that many were seen, else
            None.

        Raises:
            ValueError: the frame's shape differs from the previous frames'.
        """
        if self._sum is None:
            self._sum = np.zeros(frame.shape, dtype=np.float32)
        elif frame.shape != self._sum.shape:
            raise ValueError(f"frame shape {frame.shape} differs from {self._sum.shape}")
        self._sum += frame
        self._frames.append(frame.copy())
        if len(self._frames) > self.window_length:
            self._sum -= self._frames.popleft()
        if len(self._frames) < self.window_length:
            return None
        # Integers below 2^24 are exact in float32, so adding and subtracting never drifts.
        return self._sum.copy()


def _resize_pad(image: FloatImage, size: int) -> FloatImage:
    height, width = image.shape[:2]
    scale = size / max(height, width)
    new_h = max(1, min(size, round(height * scale)))
    new_w = max(1, min(size, round(width * scale)))
    shrinking = new_h < height or new_w < width
    resized = cv2.resize(
        image,
        (new_w, new_h),
        interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR,
    )
    if resized.ndim < image.ndim:  # cv2 drops a trailing single channel
        resized = resized[..., np.newaxis]
    out = np.zeros((size, size, *image.shape[2:]), dtype=np.float32)
    top = (size - new_h) // 2
    left = (size - new_w) // 2
    out[top : top + new_h, left : left + new_w] = resized
    return out


def preprocess(
    image: FloatImage,
    *,
    kind: InputKind,
    window_length: int = WINDOW_LENGTH,
    roi: Roi | None = None,
    size: int = INPUT_SIZE,
) -> FloatImage:
    """Crop, resize with preserved aspect ratio and zero padding, and scale a DIF/ADD input.

    The padding is added before scaling, as in the reference study (pixels set to 0, image
    centred): a padded pixel of ADD is 0, of DIF 0.5 ("no change").

    Args:
        image: a DIF or ADD input, float32 H×W×C (or H×W).
        kind: "dif" (scaled as (x + 255) / 510) or "add" (scaled as x / (255 T)).
        window_length: T, the frames summed by ADD (1 scales a single frame by 1/255).
        roi: (row0, row1, col0, col1) in the image's pixels, end-exclusive; None keeps all. For
            the reference crop use `scale_roi(REFERENCE_ROI_480, image.shape)`.
        size: the side of the square output.

    Returns:
        float32 size×size×C (or size×size) in [0, 1].

    Raises:
        ValueError: unknown kind, bad window length or size, or a region outside the image.
    """
    if kind not in INPUT_KINDS:
        raise ValueError(f"kind must be one of {INPUT_KINDS}, got {kind!r}")
    if window_length < 1:
        raise ValueError(f"window_length must be positive, got {window_length}")
    if size < 1:
        raise ValueError(f"size must be positive, got {size}")
    if image.ndim not in (2, 3):
        raise ValueError(f"an input is H×W or H×W×C, got shape {image.shape}")
    data = np.asarray(image, dtype=np.float32)
    if roi is not None:
        row0, row1, col0, col1 = roi
        height, width = data.shape[:2]
        if not (0 <= row0 < row1 <= height and 0 <= col0 < col1 <= width):
            raise ValueError(
                f"region of interest {roi} is empty or outside a {height}×{width} image"
            )
        data = data[row0:row1, col0:col1]
    resized = _resize_pad(np.ascontiguousarray(data), size)
    if kind == "add":
        scaled = resized / np.float32(255 * window_length)
    else:
        scaled = (resized + np.float32(255)) / np.float32(510)
    return np.clip(scaled, 0.0, 1.0, out=scaled).astype(np.float32, copy=False)
