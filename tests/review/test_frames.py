"""The review server's frame source: one open reader pass read on, reopened behind or far
ahead, always the same JPEG bytes; the depth colour map's lookup equals its arithmetic."""

from __future__ import annotations

import cv2
import numpy as np

from shared_acquisition import Acquisition
from walkit_data.review.frames import (
    DEPTH_RANGE_MM,
    REOPEN_AHEAD_FRAMES,
    FrameKind,
    JpegCache,
    TrialFrames,
    depth_colour,
)


def test_depth_colour_lookup_equals_the_colour_map_arithmetic() -> None:
    near, far = DEPTH_RANGE_MM
    depth = np.random.default_rng(1).integers(0, 65536, (48, 64)).astype(np.uint16)
    depth[:4] = 0
    depth[4:8] = near
    depth[8:12] = far
    scaled = (np.clip(depth.astype(np.float32), near, far) - near) * (255.0 / (far - near))
    expected = cv2.applyColorMap((255 - scaled).astype(np.uint8), cv2.COLORMAP_TURBO)
    expected[depth == 0] = 0
    assert np.array_equal(depth_colour(depth, None), expected)


def test_any_order_of_requests_gives_the_same_frames(one_trial_labelled: Acquisition) -> None:
    synced = one_trial_labelled.synced
    trial_dir = synced / "S01" / "T01"
    fresh = TrialFrames(trial_dir, "S01/T01")
    count = fresh.count
    assert count > REOPEN_AHEAD_FRAMES + 20
    reference = JpegCache()
    fresh.decode(0, count, reference)  # one pass over the whole trial
    assert len(reference._items) == len(fresh.keys(0, count))

    frames = TrialFrames(trial_dir, "S01/T01")
    cache = JpegCache()
    wanted = [10, 11, 12, 3, 4, 5 + REOPEN_AHEAD_FRAMES + 10, 20, count - 1, 0]
    for index in wanted:  # on, behind, far ahead, back, the end, the start
        frames.decode(index, index + 1, cache)
        for kind in (FrameKind.RGB, FrameKind.DEPTH):
            key = next(k for k in reference._items if (k.index, k.kind) == (index, kind))
            assert cache.get(key) == reference.get(key), (index, kind)
    frames.close()
    fresh.close()
