"""Reader of the WALKit folder export (a folder or the per-participant .zip, never unpacked).

Layout (the WALKit vision recorder's, as its ASBGO `TrialData` loader expects; the names are the
fields of `ExportLayout` and can be changed):

    S01.zip  or  S01/                     one participant: a folder, or a zip of that folder
      T01/                                one trial = any folder holding a `sync_*.stamp` file
        sync_<sec>_<nsec>.stamp           the trial start (walker clock), from the file NAME
        gait_rgb.avi                      the lower ("gait") camera, any codec OpenCV decodes
        gait_rgb_time_stamps.txt          one timestamp per video frame, whitespace-separated,
                                          decimal seconds (`1614163462.123456789`); values
                                          >= 1e14 are taken as integer nanoseconds
        gait_depth_registered/            depth frames, 16-bit PNG (mm), one file per frame:
          gait_depth_registered_<index>_<sec>_<nsec>.png   (`<index>_` is optional)
        *.mvnx                            the Xsens MVN export of the trial (read by read_mvnx)
        *.xlsx                            or its MVN Excel export (no foot contacts)
        posture_rgb.avi, posture_*, camera_info/, extrinsics.json   the upper camera: ignored

Trials are found at any depth below the root (a zip usually holds `S01/T01/...`); the trial id
is the folder's path relative to the root. Timestamps are parsed exactly into int64 ns (no
float rounding). When the video and its timestamp file disagree, the extra timestamps are
dropped (as the ASBGO `VideoLoader` does) or the frames without a timestamp are, with a warning.

Frame references follow docs/internals.md, relative to the trial folder: `avi:gait_rgb.avi#<n>`
(n-th video frame, 0-based) and `png:gait_depth_registered/<file>.png`. A trial's `location` is
the folder path, or `<archive.zip>!/<folder inside>` for a zip; `read_export_frames(location,
refs)` decodes references (RGB uint8 H×W×3, depth uint16 H×W) for sync's FrameReader. OpenCV
needs a file path for video, so an .avi inside a zip is copied to a temporary file for decoding
(deleted afterwards); PNGs, .mvnx and timestamp files are read straight from the zip stream, and
an .xlsx (a zip itself) is read into memory first because openpyxl seeks.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import struct
import tempfile
import zipfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path, PurePosixPath
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any, Final

import numpy as np

from walkit_data.contracts import NS_PER_S, XSENS_RATE_HZ
from walkit_data.sync.errors import ExportError, MvnxError
from walkit_data.sync.mvnx import SEGMENT_CHANNELS, MvnxRecording, read_mvnx

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    "DEFAULT_LAYOUT",
    "XLSX_SHEETS",
    "ZIP_SEPARATOR",
    "CameraStream",
    "DepthStream",
    "ExportLayout",
    "ExportTrial",
    "WalkitExport",
    "avi_frame_count",
    "depth_name_stamp",
    "find_exports",
    "parse_stamp_text",
    "read_export_frames",
    "read_mvn_xlsx",
    "sync_name_stamp",
]

ZIP_SEPARATOR: Final = "!/"
# MVN Excel sheets and the MVNX channel each one holds.
XLSX_SHEETS: Final[dict[str, str]] = {
    "Segment Orientation - Quat": "orientation",
    "Segment Position": "position",
    "Segment Velocity": "velocity",
    "Segment Acceleration": "acceleration",
    "Segment Angular Velocity": "angularVelocity",
    "Segment Angular Acceleration": "angularAcceleration",
    "Sensor Free Acceleration": "sensorFreeAcceleration",
    "Sensor Magnetic Field": "sensorMagneticField",
    "Sensor Orientation - Quat": "sensorOrientation",
    "Joint Angles ZXY": "jointAngle",
    "Joint Angles XZY": "jointAngleXZY",
    "Ergonomic Joint Angles ZXY": "jointAngleErgo",
    "Center of Mass": "centerOfMass",
}
_NS_THRESHOLD: Final = Decimal(10) ** 14
_AVI_HEADER_BYTES: Final = 1 << 16


@dataclass(frozen=True)
class ExportLayout:
    """File names of a WALKit trial folder (defaults: the WALKit recorder's)."""

    sync_prefix: str = "sync_"
    sync_suffix: str = ".stamp"
    rgb_video: str = "gait_rgb.avi"
    rgb_stamps: str = "gait_rgb_time_stamps.txt"
    depth_dir: str = "gait_depth_registered"
    depth_suffix: str = ".png"


DEFAULT_LAYOUT: Final = ExportLayout()


@dataclass(frozen=True)
class CameraStream:
    """The gait camera's frames: exact stamps and references, in video order."""

    stamps_ns: NDArray[np.int64]
    refs: tuple[str, ...]
    video_frames: int | None  # from the AVI header; None when it could not be read
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])


@dataclass(frozen=True)
class DepthStream:
    """The depth frames: stamps from the file names and references, sorted by stamp."""

    stamps_ns: NDArray[np.int64]
    refs: tuple[str, ...]
    indices: NDArray[np.int64]  # the recorder's frame index in the name, -1 when absent

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])


def parse_stamp_text(
    text: str, *, source: str = "<text>", trial: str | None = None
) -> NDArray[np.int64]:
    """Parse whitespace-separated timestamps (decimal seconds, or integer ns) into int64 ns.

    Args:
        text: The file's content.
        source: File name for messages.
        trial: Trial id for messages.

    Returns:
        An int64 numpy array of nanoseconds.

    Raises:
        ExportError: A token is not a number.
    """
    values: list[int] = []
    for line_number, line in enumerate(text.splitlines(), start=1):
        for token in line.split():
            values.append(_stamp_ns(token, source=source, trial=trial, line=line_number))
    return np.asarray(values, dtype=np.int64)


def _stamp_ns(token: str, *, source: str, trial: str | None, line: int) -> int:
    try:
        value = Decimal(token)
    except InvalidOperation:
        raise ExportError(
            f"line {line}: {token!r} is not a timestamp", path=source, trial=trial
        ) from None
    if not value.is_finite() or value < 0:
        raise ExportError(f"line {line}: {token!r} is not a timestamp", path=source, trial=trial)
    if value >= _NS_THRESHOLD:
        return int(value.to_integral_value(rounding=ROUND_HALF_EVEN))
    return int((value * NS_PER_S).to_integral_value(rounding=ROUND_HALF_EVEN))


def _sec_nsec(sec: str, nsec: str) -> int | None:
    if not (sec.isdigit() and nsec.isdigit()) or len(nsec) > 9:
        return None
    return int(sec) * NS_PER_S + int(nsec.ljust(9, "0") if len(nsec) < 9 else nsec)


def depth_name_stamp(name: str) -> tuple[int, int] | None:
    """(stamp_ns, index) from `…[_<index>]_<sec>_<nsec>.png` (index -1 if absent), else None."""
    stem = PurePosixPath(name).stem
    parts = stem.split("_")
    if len(parts) < 3:
        return None
    stamp = _sec_nsec(parts[-2], parts[-1])
    if stamp is None or len(parts[-1]) != 9:
        return None
    index = int(parts[-3]) if len(parts) >= 4 and parts[-3].isdigit() else -1
    return stamp, index


def sync_name_stamp(name: str, layout: ExportLayout = DEFAULT_LAYOUT) -> int | None:
    """The trial start in ns from `sync_<sec>_<nsec>.stamp`; None if the name does not match."""
    if not (name.startswith(layout.sync_prefix) and name.endswith(layout.sync_suffix)):
        return None
    middle = name[len(layout.sync_prefix) : len(name) - len(layout.sync_suffix)]
    sec, _, nsec = middle.partition("_")
    return _sec_nsec(sec, nsec) if nsec else None


def avi_frame_count(stream: IO[bytes]) -> int | None:
    """Frames in an AVI file from its RIFF header (OpenDML `dmlh` first, else `avih`), no decoding.

    Args:
        stream: The file, positioned at its start.

    Returns:
        The frame count, or None when the header cannot be read.
    """
    head = stream.read(_AVI_HEADER_BYTES)
    if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"AVI ":
        return None
    avih: int | None = None
    dmlh: int | None = None
    for chunk_id, offset, size in _riff_chunks(head, 12, len(head)):
        if chunk_id == b"LIST" and head[offset : offset + 4] in (b"hdrl", b"odml"):
            for sub_id, sub_offset, sub_size in _riff_chunks(head, offset + 4, offset + size):
                if sub_id == b"avih" and sub_size >= 20:
                    avih = struct.unpack_from("<I", head, sub_offset + 16)[0]
                elif sub_id == b"LIST" and head[sub_offset : sub_offset + 4] == b"odml":
                    for odml_id, odml_offset, _ in _riff_chunks(
                        head, sub_offset + 4, sub_offset + sub_size
                    ):
                        if odml_id == b"dmlh":
                            dmlh = struct.unpack_from("<I", head, odml_offset)[0]
            break
    return dmlh if dmlh else avih


def _riff_chunks(data: bytes, start: int, end: int) -> Iterator[tuple[bytes, int, int]]:
    position = start
    end = min(end, len(data))
    while position + 8 <= end:
        chunk_id = data[position : position + 4]
        (size,) = struct.unpack_from("<I", data, position + 4)
        yield chunk_id, position + 8, size
        position += 8 + size + (size & 1)


class _Storage:
    """A folder or a zip file, seen as relative POSIX paths."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.zip: zipfile.ZipFile | None = None
        self._names: list[str] | None = None

    @property
    def is_zip(self) -> bool:
        return self.zip is not None

    def open_storage(self) -> None:
        if self.root.is_file():
            try:
                self.zip = zipfile.ZipFile(self.root)
            except (zipfile.BadZipFile, OSError) as exc:
                raise ExportError(f"not a readable zip: {exc}", path=self.root) from exc
        elif not self.root.is_dir():
            raise ExportError("export not found (neither a folder nor a .zip)", path=self.root)

    def close(self) -> None:
        if self.zip is not None:
            self.zip.close()
            self.zip = None

    def names(self) -> list[str]:
        """Every file, as a relative POSIX path, sorted."""
        if self._names is None:
            if self.zip is not None:
                self._names = sorted(
                    info.filename for info in self.zip.infolist() if not info.is_dir()
                )
            else:
                self._names = sorted(
                    path.relative_to(self.root).as_posix()
                    for path in self.root.rglob("*")
                    if path.is_file()
                )
        return self._names

    def display(self, name: str) -> str:
        return (
            f"{self.root}{ZIP_SEPARATOR}{name}" if self.zip is not None else str(self.root / name)
        )

    def open(self, name: str) -> IO[bytes]:
        try:
            if self.zip is not None:
                return self.zip.open(name)
            return (self.root / name).open("rb")
        except (KeyError, OSError) as exc:
            raise ExportError(f"cannot open: {exc}", path=self.display(name)) from exc

    def read_bytes(self, name: str) -> bytes:
        with self.open(name) as handle:
            return handle.read()

    @contextlib.contextmanager
    def local_path(self, name: str) -> Iterator[Path]:
        """A real file path for `name` (a temporary copy when it lives in a zip)."""
        if self.zip is None:
            yield self.root / name
            return
        suffix = PurePosixPath(name).suffix
        fd, tmp_name = tempfile.mkstemp(prefix="walkit_export_", suffix=suffix)
        tmp = Path(tmp_name)
        try:
            with os.fdopen(fd, "wb") as out, self.open(name) as member:
                shutil.copyfileobj(member, out, length=1 << 20)
            yield tmp
        finally:
            tmp.unlink(missing_ok=True)


@dataclass
class ExportTrial:
    """One trial of a WALKit export; its files are read on demand, never all at once."""

    id: str
    folder: str  # relative POSIX path of the trial folder inside the export ("" for the root)
    start_ns: int
    location: str
    _storage: _Storage = field(repr=False)
    _files: tuple[str, ...] = field(repr=False)
    layout: ExportLayout = DEFAULT_LAYOUT

    def _rel(self, name: str) -> str:
        return name[len(self.folder) + 1 :] if self.folder else name

    def _full(self, rel: str) -> str:
        return f"{self.folder}/{rel}" if self.folder else rel

    def _error(self, reason: str, rel: str | None = None) -> ExportError:
        path = self._storage.display(self._full(rel)) if rel else self.location
        return ExportError(reason, path=path, trial=self.id)

    @property
    def files(self) -> tuple[str, ...]:
        """The trial's files, relative to its folder."""
        return tuple(self._rel(name) for name in self._files)

    @property
    def xsens_file(self) -> str | None:
        """The Xsens export (relative path, any depth): the .mvnx if there is one, else the .xlsx.

        Raises:
            ExportError: Several files of the chosen kind.
        """
        for suffix in (".mvnx", ".xlsx"):
            found = [rel for rel in self.files if rel.lower().endswith(suffix)]
            if len(found) > 1:
                raise self._error(f"several {suffix} files: {', '.join(found)}")
            if found:
                return found[0]
        return None

    def camera(self) -> CameraStream:
        """The gait camera frames: stamps (int64 ns) and `avi:` references.

        Raises:
            ExportError: The video or its timestamp file is missing or unreadable.
        """
        video, stamps_file = self.layout.rgb_video, self.layout.rgb_stamps
        for rel in (video, stamps_file):
            if rel not in self.files:
                raise self._error(f"missing {rel}")
        text = self._storage.read_bytes(self._full(stamps_file)).decode("utf-8", "replace")
        stamps = parse_stamp_text(
            text, source=self._storage.display(self._full(stamps_file)), trial=self.id
        )
        with self._storage.open(self._full(video)) as handle:
            frames = avi_frame_count(handle)
        warnings: list[str] = []
        if frames is None:
            warnings.append(
                f"{video}: frame count unreadable from the AVI header; trusted the stamps"
            )
        elif frames < stamps.size:
            warnings.append(
                f"{stamps_file} has {stamps.size} stamps for {frames} video frames: "
                f"dropped the last {stamps.size - frames}"
            )
            stamps = stamps[:frames]
        elif frames > stamps.size:
            warnings.append(
                f"{video} has {frames} frames for {stamps.size} stamps: "
                f"the last {frames - stamps.size} frames have no time and are left out"
            )
        refs = tuple(f"avi:{video}#{n}" for n in range(stamps.size))
        return CameraStream(stamps, refs, frames, tuple(warnings))

    def depth(self) -> DepthStream:
        """The depth frames in the depth folder: stamps from their names, sorted by stamp.

        Raises:
            ExportError: A PNG in the depth folder is not named `…_<sec>_<nsec>.png`.
        """
        prefix = f"{self.layout.depth_dir}/"
        found: list[tuple[int, int, str]] = []
        for rel in self.files:
            if not (rel.startswith(prefix) and rel.lower().endswith(self.layout.depth_suffix)):
                continue
            parsed = depth_name_stamp(rel)
            if parsed is None:
                raise self._error("depth file name is not …_<sec>_<nsec>.png", rel)
            found.append((parsed[0], parsed[1], rel))
        found.sort()
        return DepthStream(
            np.asarray([stamp for stamp, _, _ in found], dtype=np.int64),
            tuple(f"png:{rel}" for _, _, rel in found),
            np.asarray([index for _, index, _ in found], dtype=np.int64),
        )

    def read_xsens(
        self,
        *,
        channels: Iterable[str] | None = None,
        segments: Iterable[str] | None = None,
        contacts_required: bool = False,
        allow_truncated: bool = False,
        frame_rate: float | None = None,
    ) -> MvnxRecording:
        """Read the trial's Xsens export (.mvnx via read_mvnx, else .xlsx via read_mvn_xlsx).

        Args:
            channels: MVNX channel names to read; None reads all.
            segments: Segments to keep in segment channels; None keeps all.
            contacts_required: Raise when the export has no foot contacts (always, for .xlsx).
            allow_truncated: Keep the complete frames of a truncated .mvnx.
            frame_rate: For an .xlsx without a "Frame Rate" in its General Information sheet.

        Returns:
            The recording (an .xlsx gives `foot_contacts=None`).

        Raises:
            ExportError: The trial has no Xsens export.
            MvnxError: The export is unreadable (or has no contacts when they are required).
        """
        rel = self.xsens_file
        if rel is None:
            raise self._error("no Xsens export (.mvnx or .xlsx) in the trial folder")
        name = self._storage.display(self._full(rel))
        if rel.lower().endswith(".mvnx"):
            with self._storage.open(self._full(rel)) as handle:
                return read_mvnx(
                    handle,
                    channels=channels,
                    segments=segments,
                    contacts_required=contacts_required,
                    allow_truncated=allow_truncated,
                    name=name,
                    trial=self.id,
                )
        data = self._storage.read_bytes(self._full(rel))
        return read_mvn_xlsx(
            io.BytesIO(data),
            channels=channels,
            segments=segments,
            contacts_required=contacts_required,
            frame_rate=frame_rate,
            name=name,
            trial=self.id,
        )


class WalkitExport:
    """One participant's WALKit export, a folder or a .zip, as a context manager.

    Example:
        >>> with WalkitExport(Path("raw/S01.zip")) as export:  # doctest: +SKIP
        ...     for trial in export.trials:
        ...         camera = trial.camera()
    """

    def __init__(self, path: Path | str, *, layout: ExportLayout = DEFAULT_LAYOUT) -> None:
        self.path = Path(path)
        self.layout = layout
        self._storage = _Storage(self.path)
        self._trials: tuple[ExportTrial, ...] | None = None
        self._open = False

    def __enter__(self) -> WalkitExport:
        self._storage.open_storage()
        self._open = True
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._storage.close()
        self._open = False

    @property
    def is_zip(self) -> bool:
        """Whether the export is a zip archive."""
        return self._storage.is_zip

    @property
    def trials(self) -> tuple[ExportTrial, ...]:
        """The trials, sorted by id.

        Raises:
            ExportError: Used outside `with`, or a folder with two sync files.
        """
        if not self._open:
            raise ExportError("WalkitExport used outside its `with` block", path=self.path)
        if self._trials is None:
            self._trials = tuple(self._find_trials())
        return self._trials

    def trial(self, trial_id: str) -> ExportTrial:
        """The trial with id `trial_id` (its folder path relative to the export root).

        Raises:
            ExportError: No such trial.
        """
        for trial in self.trials:
            if trial.id == trial_id:
                return trial
        known = ", ".join(t.id for t in self.trials) or "none"
        raise ExportError(f"no trial {trial_id!r} (trials: {known})", path=self.path)

    def _find_trials(self) -> Iterator[ExportTrial]:
        names = self._storage.names()
        by_folder: dict[str, list[str]] = {}
        for name in names:
            folder, _, base = name.rpartition("/")
            if sync_name_stamp(base, self.layout) is not None:
                by_folder.setdefault(folder, []).append(base)
            elif base.endswith(self.layout.sync_suffix):
                raise ExportError(
                    f"sync file name is not {self.layout.sync_prefix}<sec>_<nsec>"
                    f"{self.layout.sync_suffix}",
                    path=self._storage.display(name),
                )
        # A zip made of the participant folder holds everything under one top folder: trial ids
        # are relative to it, so that the folder and the zip of one export name trials alike.
        base = ""
        if self._storage.is_zip:
            tops = {name.split("/", 1)[0] for name in names}
            if len(tops) == 1 and all("/" in name for name in names):
                base = f"{tops.pop()}/"
        # Each file belongs to the deepest trial folder above it (one pass, however many trials).
        owned: dict[str, list[str]] = {}
        for name in names:
            parts = name.split("/")
            for depth in range(len(parts) - 1, -1, -1):
                parent = "/".join(parts[:depth])
                if parent in by_folder:
                    owned.setdefault(parent, []).append(name)
                    break
        for folder in sorted(by_folder):
            stamps = by_folder[folder]
            relative = folder[len(base) :] if base and folder.startswith(base) else folder
            trial_id = relative or self.path.stem
            if len(stamps) > 1:
                raise ExportError(
                    f"several sync files: {', '.join(sorted(stamps))}",
                    path=self._storage.display(folder or "."),
                    trial=trial_id,
                )
            start = sync_name_stamp(stamps[0], self.layout)
            assert start is not None
            files = tuple(owned.get(folder, ()))
            if self._storage.is_zip:
                location = f"{self.path}{ZIP_SEPARATOR}{folder}"
            else:
                location = str(self.path / folder) if folder else str(self.path)
            yield ExportTrial(
                id=trial_id,
                folder=folder,
                start_ns=start,
                location=location,
                _storage=self._storage,
                _files=files,
                layout=self.layout,
            )


def find_exports(raw: Path) -> list[Path]:
    """Participant exports directly under `raw`: `*.zip` files and folders with a sync file.

    Args:
        raw: The acquisition folder.

    Returns:
        Sorted paths (folders that hold a `walker.bag`-style layout are not exports).
    """
    found: list[Path] = []
    for entry in sorted(raw.iterdir()):
        is_zip = entry.is_file() and entry.suffix.lower() == ".zip"
        if is_zip or (entry.is_dir() and any(entry.rglob(f"{DEFAULT_LAYOUT.sync_prefix}*.stamp"))):
            found.append(entry)
    return found


def _split_location(location: str | Path) -> tuple[Path, str | None]:
    text = str(location)
    if ZIP_SEPARATOR in text:
        archive, inner = text.split(ZIP_SEPARATOR, 1)
        return Path(archive), inner.strip("/")
    return Path(text), None


def read_export_frames(
    location: str | Path, refs: Sequence[str]
) -> Iterator[tuple[str, NDArray[Any]]]:
    """Decode `avi:`/`png:` references of one trial, reading each file once in file order.

    Args:
        location: The trial's `location` (a folder, or `archive.zip!/folder`).
        refs: References relative to the trial folder; duplicates are decoded once.

    Yields:
        (ref, image): RGB uint8 H×W×3 for `avi:`, depth uint16 H×W for `png:`; videos first,
        frames in video order, then PNGs by name.

    Raises:
        ExportError: Unknown reference kind, missing file, frame beyond the video's end,
            or a depth PNG that is not 16-bit single channel.
    """
    import cv2

    root, inner = _split_location(location)
    storage = _Storage(root)
    storage.open_storage()
    try:
        videos: dict[str, dict[int, str]] = {}
        pngs: dict[str, str] = {}
        for ref in dict.fromkeys(refs):
            kind, _, rest = ref.partition(":")
            if kind == "avi":
                file, hash_, frame_text = rest.rpartition("#")
                if not hash_ or not frame_text.isdigit():
                    raise ExportError(f"bad reference {ref!r}: expected avi:<file>#<n>", path=root)
                videos.setdefault(file, {})[int(frame_text)] = ref
            elif kind == "png":
                pngs[rest] = ref
            else:
                raise ExportError(
                    f"reference {ref!r} is not of a folder export (avi: or png:)", path=root
                )

        def full(rel: str) -> str:
            return f"{inner}/{rel}" if inner else rel

        for file in sorted(videos):
            wanted = videos[file]
            last = max(wanted)
            with storage.local_path(full(file)) as path:
                capture = cv2.VideoCapture(str(path))
                try:
                    if not capture.isOpened():
                        raise ExportError(
                            "OpenCV cannot open the video", path=storage.display(full(file))
                        )
                    for number in range(last + 1):
                        if number in wanted:
                            ok, frame = capture.read()
                            if not ok:
                                raise ExportError(
                                    f"video ends before frame {number}",
                                    path=storage.display(full(file)),
                                )
                            yield wanted[number], cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                        elif not capture.grab():
                            raise ExportError(
                                f"video ends before frame {number}",
                                path=storage.display(full(file)),
                            )
                finally:
                    capture.release()
        for rel in sorted(pngs):
            data = np.frombuffer(storage.read_bytes(full(rel)), dtype=np.uint8)
            image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
            if image is None or image.dtype != np.uint16 or image.ndim != 2:
                what = "undecodable" if image is None else f"{image.dtype} with shape {image.shape}"
                raise ExportError(
                    f"depth PNG must be 16-bit single channel, got {what}",
                    path=storage.display(full(rel)),
                )
            yield pngs[rel], image
    finally:
        storage.close()


def _segment_label(header: str) -> tuple[str, str]:
    """'Right Upper Leg q0' -> ('RightUpperLeg', 'q0')."""
    label, _, component = header.strip().rpartition(" ")
    return label.replace(" ", ""), component


def read_mvn_xlsx(
    source: Path | str | IO[bytes],
    *,
    channels: Iterable[str] | None = None,
    segments: Iterable[str] | None = None,
    contacts_required: bool = False,
    frame_rate: float | None = None,
    name: str | None = None,
    trial: str | None = None,
) -> MvnxRecording:
    """Read an MVN Excel export into the same `MvnxRecording` that read_mvnx gives.

    Sheets (see `XLSX_SHEETS`) map to MVNX channels; each has a `Frame` column and then one
    column per segment component (`Pelvis x`, `Right Upper Leg q0`, …). The frame rate comes
    from the "General Information" sheet ("Frame Rate") or from `frame_rate`; failing both it
    is the WALKit default (60 Hz) with a warning. Excel exports carry no foot contacts.

    Args:
        source: The .xlsx path or a seekable binary file object.
        channels: MVNX channel names to read; None reads every known sheet.
        segments: Segments to keep in segment channels; None keeps all.
        contacts_required: Always raises for an .xlsx when true (no contacts).
        frame_rate: Rate to use when the workbook does not state it.
        name: How to name the source in messages.
        trial: Trial id for messages.

    Returns:
        The recording, `foot_contacts=None`.

    Raises:
        MvnxError: Unreadable workbook, no known sheet, sheets that disagree on frames.
    """
    import openpyxl

    label = name or str(getattr(source, "name", source))
    if contacts_required:
        from walkit_data.sync.errors import ContactsMissingError

        raise ContactsMissingError(
            "foot contacts required but absent: MVN Excel exports carry no foot contacts "
            "(export MVNX 4 with foot contacts instead)",
            path=label,
            trial=trial,
        )
    wanted = None if channels is None else frozenset(channels)
    keep = None if segments is None else frozenset(segments)
    try:
        workbook = openpyxl.load_workbook(source, read_only=True, data_only=True)
    except Exception as exc:  # openpyxl raises many types for a bad file
        raise MvnxError(f"not a readable MVN Excel export: {exc}", path=label, trial=trial) from exc
    warnings: list[str] = []
    data: dict[str, NDArray[np.float64]] = {}
    frames: NDArray[np.int64] | None = None
    all_segments: tuple[str, ...] = ()
    configuration: str | None = None
    try:
        rate = frame_rate
        if "General Information" in workbook.sheetnames:
            for row in workbook["General Information"].iter_rows(values_only=True):
                if not row or row[0] is None:
                    continue
                key = str(row[0]).strip().lower()
                value = row[1] if len(row) > 1 else None
                if key == "frame rate" and value is not None and rate is None:
                    try:
                        rate = float(str(value).split()[0])
                    except ValueError:
                        warnings.append(f"General Information: unreadable frame rate {value!r}")
                elif key == "configuration" and value is not None:
                    configuration = str(value)
        if rate is None:
            rate = XSENS_RATE_HZ
            warnings.append(f"no frame rate in the workbook: assumed {rate:g} Hz")
        for sheet, channel in XLSX_SHEETS.items():
            if sheet not in workbook.sheetnames or (wanted is not None and channel not in wanted):
                continue
            rows = workbook[sheet].iter_rows(values_only=True)
            header = next(rows, None)
            if not header or str(header[0]).strip().lower() != "frame":
                raise MvnxError(
                    f"sheet {sheet!r} does not start with a Frame column", path=label, trial=trial
                )
            columns = [str(h) for h in header[1:] if h is not None]
            body = np.array(
                [[np.nan if v is None else v for v in row[: len(columns) + 1]] for row in rows],
                dtype=np.float64,
            )
            if body.size == 0:
                body = body.reshape(0, len(columns) + 1)
            sheet_frames = body[:, 0].astype(np.int64)
            if frames is None:
                frames = sheet_frames
            elif not np.array_equal(frames, sheet_frames):
                raise MvnxError(
                    f"sheet {sheet!r} has other frames than the first sheet read",
                    path=label,
                    trial=trial,
                )
            values = body[:, 1:]
            if channel in SEGMENT_CHANNELS:
                labels = [_segment_label(c)[0] for c in columns]
                seg_order = tuple(dict.fromkeys(labels))
                if not all_segments:
                    all_segments = seg_order
                elif seg_order != all_segments:
                    raise MvnxError(
                        f"sheet {sheet!r} lists other segments than the first segment sheet",
                        path=label,
                        trial=trial,
                    )
                if keep is not None:
                    mask = np.array([lab in keep for lab in labels], dtype=bool)
                    values = values[:, mask]
            data[channel] = np.ascontiguousarray(values)
    finally:
        workbook.close()
    if frames is None:
        raise MvnxError("no MVN data sheet in the workbook", path=label, trial=trial)
    if frames.size and np.any(np.diff(frames) <= 0):
        raise MvnxError("Frame column is not increasing", path=label, trial=trial)
    kept = all_segments if keep is None else tuple(s for s in all_segments if s in keep)
    return MvnxRecording(
        source=label,
        version=None,
        mvn_version=None,
        configuration=configuration,
        frame_rate=float(rate),
        segments=kept,
        available_segments=all_segments,
        sensors=(),
        joints=(),
        index=frames,
        time_s=(frames - (frames[0] if frames.size else 0)).astype(np.float64) / float(rate),
        channels=tuple(data),
        available_channels=tuple(data),
        contact_states=None,
        contact_labels=None,
        calibration=(),
        ms=None,
        time_ms=None,
        tc=None,
        rec_date=None,
        rec_date_ms=None,
        segment_points={},
        truncated=False,
        warnings=(*warnings, "MVN Excel export: no foot contacts"),
        _data=data,
        trial=trial,
    )
