"""Faults in real recordings for the failure tests: bytes flipped inside one frame of a bag."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from walkit_data.sync.bags import BagReader

SIGNATURES = (
    b"\xff\xd8\xff",
    b"\x89PNG\r\n\x1a\n",
)  # JPEG, PNG (also after compressedDepth's header)


def corrupt_bag_frame(raw_trial: Path, ref: str, flipped: int = 16) -> int:
    """Invert `flipped` consecutive bytes of the image of one bag message so cv2 cannot decode it.

    libjpeg decodes many damaged JPEGs (with a warning) into a wrong image; the first run of
    bytes, from the middle of the image onwards and then from its start, whose flipping makes
    `cv2.imdecode` return None is the one flipped.

    Args:
        raw_trial: the raw trial folder the reference is relative to.
        ref: a frame reference `bag:walker.bag:<topic>#<n>` (docs/internals.md).
        flipped: how many bytes to invert.

    Returns:
        The offset of the flipped bytes in the bag file.
    """
    kind, _, rest = ref.partition(":")
    file, _, locator = rest.partition(":")
    topic, _, number = locator.rpartition("#")
    assert kind == "bag", ref
    path = raw_trial / file
    with BagReader(path) as bag:
        data = next(m.data for m in bag.messages({topic}) if m.index == int(number))
    blob = bytearray(path.read_bytes())
    at = blob.find(data)
    assert at >= 0 and blob.find(data, at + 1) < 0, "the message bytes are not unique in the bag"
    start = min(i for i in (data.find(s) for s in SIGNATURES) if i >= 0)
    image = bytearray(data[start:])
    middle = len(image) // 2
    for offset in [*range(middle, len(image) - flipped, flipped), *range(2, middle, flipped)]:
        damaged = bytearray(image)
        damaged[offset : offset + flipped] = bytes(
            b ^ 0xFF for b in image[offset : offset + flipped]
        )
        if cv2.imdecode(np.frombuffer(bytes(damaged), np.uint8), cv2.IMREAD_UNCHANGED) is None:
            blob[at + start : at + len(data)] = damaged
            path.write_bytes(bytes(blob))
            return at + start + offset
    raise AssertionError(f"no {flipped} flipped bytes make {ref} undecodable")
