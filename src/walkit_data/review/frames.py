"""Camera frames for the review page: decoded by sync's FrameReader, served as cached JPEGs.

The reader is the one build-balanced uses (no second decoder). A bag streams from its start, so
frames are decoded a window at a time (one pass yields the window's RGB and depth), kept in a
byte-bounded LRU cache, and the next window is decoded in the background while the person looks
at the current one: stepping forward finds the next frame already encoded.

Depth is shown as a colour map with the outline of the human mask, computed as build-balanced
computes it (`walkit_data.dataset.masks.human_mask` over the trial's fitted floor).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import numpy.typing as npt

from walkit_data.contracts import FRAMES_FILE
from walkit_data.dataset.masks import background_image, fit_floor, human_mask
from walkit_data.dataset.options import MaskOptions
from walkit_data.errors import WalkitError
from walkit_data.sync.errors import SyncError
from walkit_data.sync.files import SyncedFileError, read_checked_parquet
from walkit_data.sync.frames import FrameReader

WINDOW_FRAMES: Final = 30  # frames per background pass (one bag open per second of video)
FIRST_WINDOW_FRAMES: Final = 10  # frames decoded while a request waits (the browser asks 8 ahead)
LOOKAHEAD_FRAMES: Final = 90  # keep this many frames after the viewed one decoded
CACHE_BYTES: Final = 512 * 1024 * 1024
JPEG_QUALITY: Final = 85
OUTLINE_BGR: Final = (255, 255, 255)
DEPTH_RANGE_MM: Final = (300, 4000)  # colour map span; nearer or farther is clipped


class FrameKind(StrEnum):
    """Which camera image of a frame."""

    RGB = "rgb"
    DEPTH = "depth"


class FrameError(WalkitError):
    """A frame the review page asked for cannot be served (unknown index, undecodable file)."""


@dataclass(frozen=True)
class _Key:
    trial: str
    index: int
    kind: FrameKind


class JpegCache:
    """A thread-safe LRU cache of encoded frames, bounded by the bytes it holds."""

    def __init__(self, capacity_bytes: int = CACHE_BYTES) -> None:
        self.capacity_bytes = capacity_bytes
        self._items: OrderedDict[_Key, bytes] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: _Key) -> bytes | None:
        with self._lock:
            data = self._items.get(key)
            if data is None:
                self.misses += 1
                return None
            self.hits += 1
            self._items.move_to_end(key)
            return data

    def __contains__(self, key: _Key) -> bool:
        with self._lock:
            return key in self._items

    def put(self, key: _Key, data: bytes) -> None:
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self._bytes -= len(old)
            self._items[key] = data
            self._bytes += len(data)
            while self._bytes > self.capacity_bytes and len(self._items) > 1:
                _, evicted = self._items.popitem(last=False)
                self._bytes -= len(evicted)


def depth_colour(
    depth: npt.NDArray[np.uint16], mask: npt.NDArray[np.bool_] | None
) -> npt.NDArray[Any]:
    """Depth (mm) as a BGR colour map (near warm, far cold; no return black), mask outlined."""
    near, far = DEPTH_RANGE_MM
    scaled = (np.clip(depth.astype(np.float32), near, far) - near) * (255.0 / (far - near))
    colour = cv2.applyColorMap((255 - scaled).astype(np.uint8), cv2.COLORMAP_TURBO)
    colour[depth == 0] = 0
    if mask is not None and mask.any():
        contours, _ = cv2.findContours(
            mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
        )
        thickness = max(1, round(depth.shape[1] / 240))
        cv2.drawContours(colour, contours, -1, OUTLINE_BGR, thickness)
    return colour


def _jpeg(bgr: npt.NDArray[Any]) -> bytes:
    ok, buffer = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise FrameError("JPEG encoding failed")
    return bytes(buffer)


class TrialFrames:
    """The camera of one synced trial: references from frames.parquet, floor for the masks."""

    def __init__(self, trial_dir: Path, name: str, masks: MaskOptions | None = None) -> None:
        self.trial_dir = trial_dir
        self.name = name
        self.masks = masks or MaskOptions()
        columns = ["frame_index", "rgb_ref", "depth_ref"]
        try:
            table = read_checked_parquet(trial_dir / FRAMES_FILE, (), name, columns=columns)
        except SyncedFileError as exc:
            raise FrameError(exc.reason, path=exc.path, trial=exc.trial) from exc
        self.rgb_refs: list[str | None] = [_ref(value) for value in table["rgb_ref"]]
        self.depth_refs: list[str | None] = [_ref(value) for value in table["depth_ref"]]
        self.count = len(table)
        self._floor: npt.NDArray[np.float64] | None = None
        self._floor_failed = False
        self.decode_lock = threading.RLock()  # one reader pass at a time per trial

    def floor_depth(self) -> npt.NDArray[np.float64] | None:
        """The floor's depth image, fitted on the trial's first depth frames as build-balanced
        does; None when no floor plane fits (the depth is then shown without an outline)."""
        if self._floor is None and not self._floor_failed:
            refs = [ref for ref in self.depth_refs if ref][: max(1, self.masks.background_frames)]
            depths = [image for _, image in self._read(refs)]
            try:
                background = background_image(depths, saturation_mm=self.masks.saturation_mm)
                self._floor = fit_floor(background, saturation_mm=self.masks.saturation_mm).depth()
            except ValueError:
                self._floor_failed = True
        return self._floor

    def decode_window(self, first: int, last: int) -> dict[tuple[int, FrameKind], bytes]:
        """Encode frames first..last-1 (both kinds) in one pass of the reader."""
        with self.decode_lock:
            wanted: dict[str, list[tuple[int, FrameKind]]] = {}
            for index in range(max(0, first), min(self.count, last)):
                for kind, refs in (
                    (FrameKind.RGB, self.rgb_refs),
                    (FrameKind.DEPTH, self.depth_refs),
                ):
                    ref = refs[index]
                    if ref:
                        wanted.setdefault(ref, []).append((index, kind))
            floor = (
                self.floor_depth()
                if any(kind is FrameKind.DEPTH for users in wanted.values() for _, kind in users)
                else None
            )
            out: dict[tuple[int, FrameKind], bytes] = {}
            for ref, image in self._read(list(wanted)):
                for index, kind in wanted.get(ref, []):
                    out[(index, kind)] = self._encode(image, kind, floor)
            return out

    def _encode(
        self, image: npt.NDArray[Any], kind: FrameKind, floor: npt.NDArray[np.float64] | None
    ) -> bytes:
        if kind is FrameKind.RGB:
            rgb = image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
            return _jpeg(cv2.cvtColor(rgb.astype(np.uint8), cv2.COLOR_RGB2BGR))
        depth = np.asarray(image, dtype=np.uint16)
        mask = None
        if floor is not None and floor.shape == depth.shape:
            mask = human_mask(depth, floor, self.masks).mask
        return _jpeg(depth_colour(depth, mask))

    def _read(self, refs: list[str]) -> list[tuple[str, npt.NDArray[Any]]]:
        try:
            with FrameReader(self.trial_dir) as reader:
                return list(reader.read(refs))
        except SyncError as exc:
            raise FrameError(exc.reason, path=exc.path, trial=self.name) from exc


def _ref(value: object) -> str | None:
    return value if isinstance(value, str) and value else None


class FrameStore:
    """Frames of every trial the server shows: cache, on-demand windows, background prefetch."""

    def __init__(self, capacity_bytes: int = CACHE_BYTES) -> None:
        self.cache = JpegCache(capacity_bytes)
        self._trials: dict[str, TrialFrames] = {}
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="walkit-prefetch")
        self._inflight: dict[str, Future[None]] = {}
        self._viewed: dict[str, int] = {}

    def trial(self, trial_dir: Path, name: str) -> TrialFrames:
        """The (cached) frame source of a trial."""
        with self._lock:
            frames = self._trials.get(name)
            if frames is None:
                frames = self._trials[name] = TrialFrames(trial_dir, name)
            return frames

    def jpeg(self, trial_dir: Path, name: str, index: int, kind: FrameKind) -> bytes:
        """The JPEG of one frame, decoding its window when it is not cached yet.

        Raises:
            FrameError: the index is outside the trial, the frame has no image of that kind, or
                the raw file cannot be decoded.
        """
        frames = self.trial(trial_dir, name)
        if not 0 <= index < frames.count:
            raise FrameError(
                f"frame {index} is outside the trial (0..{frames.count - 1})", trial=name
            )
        key = _Key(name, index, kind)
        with self._lock:
            self._viewed[name] = index  # a running prefetch follows the viewer from here
        data = self.cache.get(key)
        if data is None:
            # After the window being decoded (it may hold this frame), decode this one's window.
            with frames.decode_lock:
                data = self.cache.get(key)
                if data is None:
                    self._store(frames, frames.decode_window(index, index + FIRST_WINDOW_FRAMES))
                    data = self.cache.get(key)
        if data is None:
            raise FrameError(f"frame {index} has no {kind} image", trial=name)
        self.prefetch(frames, index)
        return data

    def prefetch(self, frames: TrialFrames, index: int) -> None:
        """Keep the frames after `index` decoded, in the background, one window at a time."""
        with self._lock:
            self._viewed[frames.name] = index
            running = self._inflight.get(frames.name)
            if running is not None and not running.done():
                return  # the running worker reads the new position before its next window
            if self._next_missing(frames) is not None:
                self._inflight[frames.name] = self._pool.submit(self._prefetch_ahead, frames)

    def _next_missing(self, frames: TrialFrames) -> int | None:
        index = self._viewed.get(frames.name, 0)
        for ahead in range(index + 1, min(frames.count, index + 1 + LOOKAHEAD_FRAMES)):
            if _Key(frames.name, ahead, FrameKind.RGB) not in self.cache:
                return ahead
        return None

    def _prefetch_ahead(self, frames: TrialFrames) -> None:
        while (first := self._next_missing(frames)) is not None:
            try:
                self._store(frames, frames.decode_window(first, first + WINDOW_FRAMES))
            except FrameError:
                return  # the request for that frame decodes it again and reports the error

    def _store(self, frames: TrialFrames, encoded: dict[tuple[int, FrameKind], bytes]) -> None:
        for (index, kind), data in encoded.items():
            self.cache.put(_Key(frames.name, index, kind), data)

    def close(self) -> None:
        """Stop the prefetch worker."""
        self._pool.shutdown(wait=False, cancel_futures=True)
