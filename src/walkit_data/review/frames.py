"""Camera frames for the review page: decoded by sync's FrameReader, served as cached JPEGs.

The reader is the one build-balanced uses (no second decoder). A bag streams from its start, so
each trial keeps one pass of the reader open and reads on from where it is: stepping forward
(and playing) decodes each frame once, without reopening the bag or skipping to the frame again.
A frame behind the pass, or far ahead of it, opens a new pass there (skipping undecoded messages
costs less than decoding them). Decoded images are encoded by a small thread pool, kept in a
byte-bounded LRU cache, and the frames after the viewed one are decoded in the background, a few
at a time, so that a request for another frame waits for at most one such chunk.

Depth is shown as a colour map with the outline of the human mask, computed as build-balanced
computes it (`walkit_data.dataset.masks.human_mask` over the trial's fitted floor).
"""

from __future__ import annotations

import functools
import threading
from collections import OrderedDict
from collections.abc import Iterator
from concurrent.futures import Executor, Future, ThreadPoolExecutor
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

CHUNK_FRAMES: Final = 4  # frames the background worker decodes per hold of a trial's lock
REOPEN_AHEAD_FRAMES: Final = 60  # a frame farther ahead of the open pass opens a new one there
LOOKAHEAD_FRAMES: Final = 90  # keep this many frames after the viewed one decoded
ENCODE_WORKERS: Final = 2  # JPEG encoding (and the depth mask) in parallel with the reading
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


@functools.cache
def _depth_index() -> npt.NDArray[np.uint8]:
    # The colour map's index of every uint16 depth, computed once with the same float32
    # arithmetic a whole image would take: a lookup per pixel gives the same bytes, faster.
    near, far = DEPTH_RANGE_MM
    depth = np.arange(65536, dtype=np.uint16)
    scaled = (np.clip(depth.astype(np.float32), near, far) - near) * (255.0 / (far - near))
    index: npt.NDArray[np.uint8] = (255 - scaled).astype(np.uint8)
    return index


def depth_colour(
    depth: npt.NDArray[np.uint16], mask: npt.NDArray[np.bool_] | None
) -> npt.NDArray[Any]:
    """Depth (mm) as a BGR colour map (near warm, far cold; no return black), mask outlined."""
    depth = np.asarray(depth, dtype=np.uint16)
    colour = cv2.applyColorMap(np.take(_depth_index(), depth), cv2.COLORMAP_TURBO)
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


_Users = dict[str, list[tuple[int, FrameKind]]]  # reference -> the (frame, kind)s showing it


class _Pass:
    """One open pass of the reader over a trial's frames from `start` on, read on demand."""

    def __init__(self, frames: TrialFrames, start: int) -> None:
        self.start = start
        self.users: _Users = {}
        self._left: dict[int, int] = {}  # frame -> its images not read yet
        for index in range(start, frames.count):
            for kind, refs in (
                (FrameKind.RGB, frames.rgb_refs),
                (FrameKind.DEPTH, frames.depth_refs),
            ):
                ref = refs[index]
                if ref:
                    self.users.setdefault(ref, []).append((index, kind))
                    self._left[index] = self._left.get(index, 0) + 1
        self.frontier = start  # every frame before it has been read
        self._count = frames.count
        self._reader = FrameReader(frames.trial_dir)
        self._name = frames.name
        self._images: Iterator[tuple[str, npt.NDArray[Any]]] | None = None

    def next(self) -> tuple[list[tuple[int, FrameKind]], npt.NDArray[Any]] | None:
        """The next image in bag order and the frames showing it; None at the end.

        Raises:
            FrameError: the raw file cannot be read or decoded (the pass is then closed).
        """
        try:
            if self._images is None:
                self._reader.__enter__()
                self._images = self._reader.read(list(self.users))
            ref, image = next(self._images)
        except StopIteration:
            self.close()
            self.frontier = self._count
            return None
        except SyncError as exc:
            self.close()
            raise FrameError(exc.reason, path=exc.path, trial=self._name) from exc
        users = self.users.get(ref, [])
        for index, _ in users:
            self._left[index] -= 1
        while self.frontier < self._count and self._left.get(self.frontier, 0) <= 0:
            self.frontier += 1
        return users, image

    def close(self) -> None:
        if self._images is not None:
            images, self._images = self._images, None
            close = getattr(images, "close", None)
            if close is not None:
                close()  # the reader's generator leaves its bag first
            self._reader.__exit__(None, None, None)


class TrialFrames:
    """The camera of one synced trial: references from frames.parquet, floor for the masks."""

    def __init__(
        self,
        trial_dir: Path,
        name: str,
        masks: MaskOptions | None = None,
        encoder: Executor | None = None,
    ) -> None:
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
        self._pass: _Pass | None = None
        self._encoder = encoder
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

    def keys(self, first: int, last: int) -> list[tuple[int, FrameKind]]:
        """The images frames first..last-1 have (a frame may lack one kind)."""
        return [
            (index, kind)
            for index in range(max(0, first), min(self.count, last))
            for kind, refs in ((FrameKind.RGB, self.rgb_refs), (FrameKind.DEPTH, self.depth_refs))
            if refs[index]
        ]

    def decode(self, first: int, last: int, cache: JpegCache) -> None:
        """Put frames first..last-1 (both kinds) into `cache`, reading on from the open pass.

        Raises:
            FrameError: the raw file cannot be read or decoded.
        """
        with self.decode_lock:
            missing = [k for k in self.keys(first, last) if _Key(self.name, *k) not in cache]
            if not missing:
                return
            start = min(index for index, _ in missing)
            open_pass = self._pass
            if (
                open_pass is None
                or start < open_pass.frontier
                or start > open_pass.frontier + REOPEN_AHEAD_FRAMES
            ):
                if open_pass is not None:
                    open_pass.close()
                open_pass = self._pass = _Pass(self, start)
            end = min(self.count, last)
            batch: list[tuple[int, FrameKind, npt.NDArray[Any]]] = []
            try:
                while open_pass.frontier < end:
                    item = open_pass.next()
                    if item is None:
                        break
                    users, image = item
                    batch.extend(
                        (index, kind, image)
                        for index, kind in users
                        if _Key(self.name, index, kind) not in cache
                    )
            except FrameError:
                self._pass = None
                raise
            finally:
                self._encode_into(batch, cache)

    def close(self) -> None:
        """Close the open pass (its file)."""
        with self.decode_lock:
            if self._pass is not None:
                self._pass.close()
                self._pass = None

    def _encode_into(
        self, batch: list[tuple[int, FrameKind, npt.NDArray[Any]]], cache: JpegCache
    ) -> None:
        if not batch:
            return
        floor = self.floor_depth() if any(kind is FrameKind.DEPTH for _, kind, _ in batch) else None

        def encode(item: tuple[int, FrameKind, npt.NDArray[Any]]) -> None:
            index, kind, image = item
            cache.put(_Key(self.name, index, kind), self._encode(image, kind, floor))

        if self._encoder is None or len(batch) == 1:
            for item in batch:
                encode(item)
        else:
            for done in [self._encoder.submit(encode, item) for item in batch]:
                done.result()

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
    """Frames of every trial the server shows: cache, on-demand decoding, background prefetch."""

    def __init__(self, capacity_bytes: int = CACHE_BYTES) -> None:
        self.cache = JpegCache(capacity_bytes)
        self._trials: dict[str, TrialFrames] = {}
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="walkit-prefetch")
        self._encoder = ThreadPoolExecutor(ENCODE_WORKERS, thread_name_prefix="walkit-encode")
        self._inflight: dict[str, Future[None]] = {}
        self._viewed: dict[str, int] = {}

    def trial(self, trial_dir: Path, name: str) -> TrialFrames:
        """The (cached) frame source of a trial."""
        with self._lock:
            frames = self._trials.get(name)
            if frames is None:
                frames = self._trials[name] = TrialFrames(trial_dir, name, encoder=self._encoder)
            return frames

    def jpeg(self, trial_dir: Path, name: str, index: int, kind: FrameKind) -> bytes:
        """The JPEG of one frame, decoding up to it when it is not cached yet.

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
            # After the chunk being decoded (it may hold this frame), decode up to this one.
            frames.decode(index, index + 1, self.cache)
            data = self.cache.get(key)
        if data is None:
            raise FrameError(f"frame {index} has no {kind} image", trial=name)
        self.prefetch(frames, index)
        return data

    def prefetch(self, frames: TrialFrames, index: int) -> None:
        """Keep the frames after `index` decoded, in the background, a chunk at a time."""
        with self._lock:
            self._viewed[frames.name] = index
            running = self._inflight.get(frames.name)
            if running is not None and not running.done():
                return  # the running worker reads the new position before its next chunk
            if self._next_missing(frames) is not None:
                self._inflight[frames.name] = self._pool.submit(self._prefetch_ahead, frames)

    def _next_missing(self, frames: TrialFrames) -> int | None:
        index = self._viewed.get(frames.name, 0)
        for ahead in range(index + 1, min(frames.count, index + 1 + LOOKAHEAD_FRAMES)):
            if any(
                _Key(frames.name, i, kind) not in self.cache
                for i, kind in frames.keys(ahead, ahead + 1)
            ):
                return ahead
        return None

    def _prefetch_ahead(self, frames: TrialFrames) -> None:
        while (first := self._next_missing(frames)) is not None:
            try:
                frames.decode(first, first + CHUNK_FRAMES, self.cache)
            except FrameError:
                return  # the request for that frame decodes it again and reports the error

    def close(self) -> None:
        """Stop the prefetch worker and close the open passes."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._encoder.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            trials = list(self._trials.values())
        for frames in trials:
            frames.close()
