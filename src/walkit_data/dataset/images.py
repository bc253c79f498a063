"""Per-trial image writing: decode the selected frames through sync's FrameReader, write PNGs.

One call handles one trial in one worker process: it streams every requested frame once and
writes its RGB, 16-bit depth and mask PNGs (each atomically, each encoded once and hard-linked
into the frame's other folders); the masks of the first frames wait until enough depth frames
are seen to fit the trial's floor. A record of what was written (with the sha256 of every file,
taken from the bytes written) is stored last; a rerun whose record matches (and whose files
are intact) skips the trial.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import struct
import zlib
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from walkit_data.atomic import process_temporary, raise_if_stopped, write_json
from walkit_data.contracts import SCHEMA_VERSION
from walkit_data.dataset.errors import DatasetError
from walkit_data.dataset.masks import (
    FloorModel,
    MaskResult,
    background_image,
    fit_floor,
    human_mask,
)
from walkit_data.dataset.options import MaskOptions
from walkit_data.sync.errors import FrameDecodeError

try:  # libdeflate: faster than zlib at every level, and smaller
    from deflate import zlib_compress as _libdeflate
except ImportError:  # pragma: no cover - a declared dependency; zlib gives the same pixels
    _libdeflate = None  # type: ignore[assignment]

RECORD_DIR = "meta/trials"
PENDING_SUFFIX = ".pending"  # meta/trials/.SXX_TYY.pending: files a trial's writer may leave
IMAGE_KINDS = ("rgb", "depth", "mask")


def image_path(folder: str, kind: str, frame_index: int) -> str:
    """Where a frame's image of `kind` goes, relative to dataset/."""
    return f"{folder}/{kind}/{frame_index:06d}.png"


def listed_files(path: Path) -> set[str]:
    """The files a trial record or a pending list names (empty when it is absent or unreadable)."""
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
        files = payload.get("files", {})
    except (OSError, ValueError, AttributeError):
        return set()
    return {str(name) for name in files} if isinstance(files, dict | list) else set()


class _Reader(Protocol):
    def read(self, refs: Sequence[str]) -> Iterator[tuple[str, npt.NDArray[Any]]]: ...


@dataclass(frozen=True)
class FrameJob:
    """One frame to write: its references and where its files go (relative to dataset/)."""

    frame_index: int
    rgb_ref: str
    depth_ref: str
    targets: tuple[str, ...]  # folders, e.g. "images/S01/T01" and "untrimmed/S08/T01"


@dataclass(frozen=True)
class TrialJob:
    """What one worker writes for one trial."""

    synced_trial: str  # path of the synced trial folder
    out: str  # the dataset folder
    subject: str
    trial: str
    frames: tuple[FrameJob, ...]
    png_compression: int
    masks: MaskOptions
    source_key: str  # hash of the synced inputs this trial is built from

    @property
    def name(self) -> str:
        return f"{self.subject}/{self.trial}"

    def key(self) -> str:
        """Hash of everything that decides the trial's files: a rerun with the same key skips."""
        payload = {
            "source": self.source_key,
            "frames": [asdict(frame) for frame in self.frames],
            "png_compression": self.png_compression,
            "masks": asdict(self.masks),
            "version": 2,  # 2: images written by encode_png, links
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()

    def record_path(self) -> Path:
        return record_path(Path(self.out), self.subject, self.trial)

    def pending_path(self) -> Path:
        """The list of files this trial may write, stored before the first one is written."""
        return Path(self.out) / RECORD_DIR / f".{self.subject}_{self.trial}{PENDING_SUFFIX}"

    def planned_files(self) -> set[str]:
        """Every file (relative to dataset/) this job writes."""
        return {
            image_path(folder, kind, frame.frame_index)
            for frame in self.frames
            for folder in frame.targets
            for kind in IMAGE_KINDS
        }


@dataclass
class TrialRecord:
    """What was written for one trial (stored as meta/trials/SXX_TYY.json)."""

    key: str
    files: dict[str, str]  # relative path -> sha256
    frames: dict[str, dict[str, Any]]  # frame_index -> mask verdict and image shapes
    floor: dict[str, Any]
    reused: bool = field(default=False)

    def payload(self) -> dict[str, Any]:
        return {
            "schema_version": SCHEMA_VERSION,
            "key": self.key,
            "floor": self.floor,
            "frames": self.frames,
            "files": dict(sorted(self.files.items())),
        }


def sha256_file(path: Path) -> str:
    """The sha256 hex digest of a file, read in blocks."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _write_file(target: Path, data: bytes, made: set[Path]) -> None:
    """Write one image atomically: a temporary name beside it, then a rename.

    The temporary name carries the run's id and the process id (`atomic.process_temporary`), so
    two processes never share one (a run's rename cannot take another's file); unlike
    `atomic.write_bytes` it neither makes the folder again nor draws a random name per file
    (thousands of files per trial: that was a third of the writing time).
    """
    raise_if_stopped()
    folder = target.parent
    if folder not in made:
        folder.mkdir(parents=True, exist_ok=True)
        made.add(folder)
    tmp = process_temporary(target)
    try:
        with open(tmp, "wb") as handle:
            handle.write(data)
        os.replace(tmp, target)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename is None:  # ENOSPC from write(): name it
            exc.filename = str(target)
        raise


# A hard link that fails for one of these reasons will fail for every file: copy from then on.
_NO_LINKS = {errno.EXDEV, errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.ENOSYS}
_STORAGE = {errno.ENOSPC, errno.EDQUOT, errno.EROFS}


class _ImageFiles:
    """Writes a trial's images: each frame's PNG once, hard-linked into its other folders.

    A frame in the balanced set, transitions/ and untrimmed/ is one file with three names, so
    every path of the frame tables stays as it was and the bytes are written once. Where the
    file system refuses links, the bytes are written again under each name (the same files).
    """

    def __init__(self) -> None:
        self.made: set[Path] = set()
        self.linking = True

    def write(self, targets: Sequence[Path], data: bytes) -> None:
        _write_file(targets[0], data, self.made)
        for target in targets[1:]:
            if not (self.linking and self._link(targets[0], target)):
                _write_file(target, data, self.made)

    def _link(self, source: Path, target: Path) -> bool:
        folder = target.parent
        if folder not in self.made:
            folder.mkdir(parents=True, exist_ok=True)
            self.made.add(folder)
        raise_if_stopped()
        tmp = process_temporary(target)
        try:
            tmp.unlink(missing_ok=True)  # a killed task's, rerun in this process
            os.link(source, tmp)
            os.replace(tmp, target)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            if exc.errno in _STORAGE:
                raise
            if exc.errno in _NO_LINKS:
                self.linking = False
            return False  # EMLINK and the like: this file is written as a copy
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return True


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _compress(data: bytes, level: int) -> bytes | bytearray:
    """zlib-format deflate of `data` at `level` (0-9)."""
    if _libdeflate is None:
        return zlib.compress(data, level)
    return _libdeflate(data, level)


def _png_chunk(kind: bytes, data: bytes | bytearray) -> bytes:
    return (
        struct.pack(">I", len(data))
        + kind
        + data
        + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))
    )


def _sub_filtered(image: npt.NDArray[Any]) -> bytes:
    """The PNG scanlines of an image with the Sub filter on every row (filter byte 1).

    Sub (each byte minus the byte one pixel to its left) costs one vectorised subtraction and
    compresses these frames as well as libpng's adaptive choice; the 16-bit samples are written
    big-endian, as PNG stores them.
    """
    height = image.shape[0]
    if image.dtype == np.uint16:
        rows = image.astype(">u2").view(np.uint8).reshape(height, -1)
        step = 2
    else:
        rows = np.ascontiguousarray(image).reshape(height, -1)
        step = image.shape[2] if image.ndim == 3 else 1
    lines = np.empty((height, rows.shape[1] + 1), dtype=np.uint8)
    lines[:, 0] = 1
    lines[:, 1 : step + 1] = rows[:, :step]
    np.subtract(rows[:, step:], rows[:, :-step], out=lines[:, step + 1 :])
    return lines.tobytes()


def encode_png(image: npt.NDArray[Any], compression: int) -> bytes:
    """Standard PNG bytes of an RGB (H×W×3, RGB order), 16-bit or 8-bit single-channel image.

    Written here rather than by cv2: one filter for every row and libdeflate (the `deflate`
    package; zlib when it is missing) at `compression` give the same pixels 3-4 times faster
    than cv2's libpng at level 1, and smaller (bench/build.py measures both).
    """
    if image.ndim == 3 and (image.shape[2] != 3 or image.dtype != np.uint8):
        raise DatasetError(f"PNG encoding failed: {image.dtype} {image.shape} is not RGB")
    if image.dtype not in (np.uint8, np.uint16) or image.ndim not in (2, 3) or 0 in image.shape:
        raise DatasetError(f"PNG encoding failed: cannot write {image.dtype} {image.shape}")
    height, width = image.shape[:2]
    bit_depth = 16 if image.dtype == np.uint16 else 8
    colour = 2 if image.ndim == 3 else 0  # truecolour or greyscale
    header = struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0)
    return b"".join(
        (
            _PNG_SIGNATURE,
            _png_chunk(b"IHDR", header),
            _png_chunk(b"IDAT", _compress(_sub_filtered(image), compression)),
            _png_chunk(b"IEND", b""),
        )
    )


def _open_reader(synced_trial: Path) -> AbstractContextManager[_Reader]:
    from walkit_data.sync.frames import FrameReader

    reader: AbstractContextManager[_Reader] = FrameReader(synced_trial)
    return reader


def record_path(out: Path, subject: str, trial: str) -> Path:
    """meta/trials/SXX_TYY.json of a dataset folder."""
    return out / RECORD_DIR / f"{subject}_{trial}.json"


def read_record(path: Path) -> TrialRecord:
    """A trial record as this build stored it (its files are not checked: `load_record` is).

    Raises:
        DatasetError: the record is missing or malformed.
    """
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
        return TrialRecord(payload["key"], payload["files"], payload["frames"], payload["floor"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DatasetError(f"trial record unreadable: {exc}", path=path) from exc


def load_record(job: TrialJob) -> TrialRecord | None:
    """The trial's record when it matches the job and every file it lists is intact.

    Each file is hashed once per inode: a frame's hard-linked names are read once.
    """
    path = job.record_path()
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(payload, dict) or payload.get("key") != job.key():
        return None  # not a record of this job (a damaged one is rewritten with the trial)
    out = Path(job.out)
    files, frames, floor = (payload.get(name) for name in ("files", "frames", "floor"))
    if not (isinstance(files, dict) and isinstance(frames, dict) and isinstance(floor, dict)):
        return None
    checked: dict[tuple[int, int], str] = {}
    for relative, digest in files.items():
        target = out / relative
        try:
            info = target.stat()
            inode = (info.st_dev, info.st_ino)
            if inode not in checked:
                checked[inode] = sha256_file(target) if target.is_file() else ""
        except OSError:
            return None
        if checked[inode] != digest:
            return None
    return TrialRecord(payload["key"], files, frames, floor, reused=True)


class _Masker:
    """Masks of one trial in stream order: the first frames are held until the floor is fitted.

    The background (floor) image is made of the trial's first `background_frames` depth frames
    (the floor fit is robust to the person standing in them); until then their masks wait, so
    the trial is read once and at most that many depth frames are held in memory.
    """

    def __init__(self, options: MaskOptions, trial: str) -> None:
        self.options = options
        self.trial = trial
        self.pending: list[tuple[FrameJob, npt.NDArray[np.uint16]]] = []
        self.floor: FloorModel | None = None
        self.floor_depth: npt.NDArray[np.float64] | None = None
        self.failure = ""
        self.used = 0

    def push(
        self, frame: FrameJob, depth: npt.NDArray[np.uint16]
    ) -> list[tuple[FrameJob, MaskResult]]:
        if self.floor_depth is not None:
            return [(frame, self._mask(depth))]
        self.pending.append((frame, depth))
        if len(self.pending) % max(1, self.options.background_frames) == 0:
            self._fit()
        return self._flush() if self.floor_depth is not None else []

    def finish(self) -> list[tuple[FrameJob, MaskResult]]:
        if self.floor_depth is None and self.pending:
            self._fit()
        return self._flush()

    def _fit(self) -> None:
        depths = [depth for _, depth in self.pending]
        try:
            background = background_image(depths, saturation_mm=self.options.saturation_mm)
            self.floor = fit_floor(background, saturation_mm=self.options.saturation_mm)
        except ValueError as exc:
            self.failure = f"no floor plane: {exc}"
            return
        self.floor_depth = self.floor.depth()
        self.used = len(depths)

    def _mask(self, depth: npt.NDArray[np.uint16]) -> MaskResult:
        assert self.floor_depth is not None
        if depth.shape != self.floor_depth.shape:
            raise DatasetError(
                f"depth frame of {depth.shape} in a trial of {self.floor_depth.shape}",
                trial=self.trial,
            )
        return human_mask(depth, self.floor_depth, self.options)

    def _flush(self) -> list[tuple[FrameJob, MaskResult]]:
        out = []
        for frame, depth in self.pending:
            if self.floor_depth is not None:
                out.append((frame, self._mask(depth)))
            else:  # never fitted: every mask is flagged, the frames are kept
                empty = np.zeros(depth.shape, dtype=bool)
                out.append((frame, MaskResult(empty, False, self.failure, 0.0, 0.0, 1.0)))
        self.pending = []
        return out


def write_trial(job: TrialJob) -> TrialRecord:
    """Write one trial's PNGs (or reuse them) and its record, reading the recording once.

    Args:
        job: the trial, its frames and the options.

    Returns:
        The record, `reused` when nothing had to be written.

    Raises:
        DatasetError: a frame cannot be decoded or a reference is missing.
    """
    existing = load_record(job)
    if existing is not None:
        return existing
    synced_trial = Path(job.synced_trial)
    out = Path(job.out)
    if not job.frames:
        raise DatasetError("no frames to write", trial=job.name)
    # Before the first image: every file this trial may leave, and those of the record it
    # replaces, so that a later build can remove them (and nothing else) when they are stale.
    owned = job.planned_files() | listed_files(job.record_path()) | listed_files(job.pending_path())
    write_json(job.pending_path(), {"schema_version": SCHEMA_VERSION, "files": sorted(owned)})

    by_ref: dict[str, list[tuple[FrameJob, str]]] = {}
    for frame in job.frames:
        by_ref.setdefault(frame.rgb_ref, []).append((frame, "rgb"))
        by_ref.setdefault(frame.depth_ref, []).append((frame, "depth"))
    files: dict[str, str] = {}
    verdicts: dict[str, dict[str, Any]] = {}
    seen: set[str] = set()
    masker = _Masker(job.masks, job.name)

    images = _ImageFiles()

    def emit(frame: FrameJob, kind: str, data: bytes) -> None:
        digest = hashlib.sha256(data).hexdigest()
        relatives = [image_path(folder, kind, frame.frame_index) for folder in frame.targets]
        images.write([out / relative for relative in relatives], data)
        files.update(dict.fromkeys(relatives, digest))

    def emit_masks(results: list[tuple[FrameJob, MaskResult]]) -> None:
        for frame, result in results:
            verdicts.setdefault(str(frame.frame_index), {}).update(
                mask_valid=result.valid,
                mask_reason=result.reason,
                mask_tolerance=result.tolerance,
                foreground=round(result.foreground, 6),
                invalid_fraction=round(result.invalid_fraction, 6),
            )
            mask = result.mask.astype(np.uint8) * np.uint8(255)
            emit(frame, "mask", encode_png(mask, job.png_compression))

    with _open_reader(synced_trial) as reader:
        for ref, image in _decoded(reader, by_ref, job.name):
            seen.add(ref)
            for frame, kind in by_ref.get(ref, []):
                entry = verdicts.setdefault(str(frame.frame_index), {})
                what = f"frame {frame.frame_index} ({ref})"
                if kind == "rgb":
                    rgb = _as_rgb(image, job.name, what)
                    entry["rgb_shape"] = list(rgb.shape)
                    emit(frame, "rgb", encode_png(rgb, job.png_compression))
                else:
                    depth = _as_depth(image, job.name, what)
                    entry["depth_shape"] = list(depth.shape)
                    emit(frame, "depth", encode_png(depth, job.png_compression))
                    emit_masks(masker.push(frame, depth))
    emit_masks(masker.finish())
    missing = [ref for ref in by_ref if ref not in seen]
    if missing:
        raise DatasetError(
            f"{len(missing)} frame reference(s) not found, first {missing[0]}", trial=job.name
        )
    floor = masker.floor
    record = TrialRecord(
        job.key(),
        files,
        dict(sorted(verdicts.items(), key=lambda item: int(item[0]))),
        {
            "a": floor.a if floor else None,
            "b": floor.b if floor else None,
            "c": floor.c if floor else None,
            "inlier_fraction": round(floor.inlier_fraction, 6) if floor else None,
            "background_frames": masker.used,
            "failure": masker.failure if floor is None else "",
        },
    )
    write_json(job.record_path(), record.payload())
    return record


def _decoded(
    reader: _Reader, by_ref: dict[str, list[tuple[FrameJob, str]]], trial: str
) -> Iterator[tuple[str, npt.NDArray[Any]]]:
    """The reader's images; one that cannot be decoded fails the trial, named by frame and ref."""
    try:
        yield from reader.read(list(by_ref))
    except FrameDecodeError as exc:
        users = by_ref.get(exc.ref, [])
        kind = users[0][1] if users else "camera"
        index = users[0][0].frame_index if users else "?"
        raise DatasetError(
            f"{kind} frame {index} ({exc.ref}) cannot be decoded: {exc.reason}",
            path=exc.path,
            trial=trial,
        ) from exc


def _as_rgb(image: npt.NDArray[Any], trial: str, what: str) -> npt.NDArray[np.uint8]:
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise DatasetError(
            f"RGB {what} decodes to {image.dtype} {image.shape}, not H×W×3 uint8", trial=trial
        )
    return image


def _as_depth(image: npt.NDArray[Any], trial: str, what: str) -> npt.NDArray[np.uint16]:
    if image.dtype != np.uint16 or image.ndim != 2:
        raise DatasetError(
            f"depth {what} decodes to {image.dtype} {image.shape}, not H×W uint16", trial=trial
        )
    return image
