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
import functools
import io
import os
import re
import shutil
import struct
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path, PurePosixPath
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any, Final

import numpy as np

from walkit_data.contracts import MVNX_CONTACT_NAMES, NS_PER_S, XSENS_RATE_HZ
from walkit_data.lab_text import TextFormat, decode, number_tokens
from walkit_data.sync.errors import ExportError, MvnxError
from walkit_data.sync.mvnx import SEGMENT_CHANNELS, MvnxRecording, read_mvnx

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    "DEFAULT_LAYOUT",
    "XLSX_SHEETS",
    "ZIP_SEPARATOR",
    "DepthStream",
    "ExportLayout",
    "ExportTrial",
    "ExportVideo",
    "WalkitExport",
    "avi_frame_count",
    "depth_name_stamp",
    "find_exports",
    "parse_stamp_text",
    "read_export_frames",
    "read_mvn_xlsx",
    "read_stamp_file",
    "sync_name_stamp",
]

ZIP_SEPARATOR: Final = "!/"
EULER_SHEET: Final = "Segment Orientation - Euler"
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
# A workbook's header may sit below title rows ("Participant 1 - Trial 2", a blank line):
# it is looked for in this many first rows of a sheet.
HEADER_ROWS_SEARCHED: Final = 20
_AVI_HEADER_BYTES: Final = 1 << 16


@dataclass(frozen=True)
class ExportLayout:
    """Where a WALKit trial folder keeps each file: glob patterns relative to the trial folder.

    The defaults read both the WALKit recorder's names (`gait_rgb.avi`, `sync_<sec>_<nsec>.stamp`)
    and the lab's per-trial names (`gait_rgb_T1_P1.avi`): files are picked by substring and
    extension at any depth below the trial folder, as the lab's own scripts pick them. Patterns
    match case-insensitively (`*gait*.avi` is `Gait RGB T1 P1.AVI` too); `*` is any characters
    inside one path part, `?` one character, `[...]` one of the characters listed (`[Gg]`,
    `[0-9]`, `[!._]` for any but), `**/` any folders (none included). A role with several
    patterns takes the first pattern that matches anything; two files that match it are refused
    with both named. `start_stamp_name` and `depth_name` are file-name
    patterns with `<sec>`, `<nsec>` (up to 9 digits, the nanosecond count: `_5_123` is 5 s +
    123 ns) and optionally `<index>`; they are set in the `[export]` table of
    raw/acquisition.toml or in a file given to `sync --export-layout`.
    """

    start_stamp: tuple[str, ...] = ("*.stamp",)
    start_stamp_name: str = "*_<sec>_<nsec>.stamp"
    video: tuple[str, ...] = ("**/*gait*.avi",)
    video_stamps: tuple[str, ...] = ("**/*gait*.txt",)
    depth: tuple[str, ...] = ("**/*gait*/**/*.png",)
    depth_name: str = "*_<sec>_<nsec>.png"
    xsens: tuple[str, ...] = ("**/*.mvnx", "**/*.xlsx")
    contacts: tuple[str, ...] = ("**/*FC*.xlsx",)
    walker: tuple[str, ...] = ("**/*.bag", "**/*.mcap")  # the walker's recording, when beside

    @classmethod
    def from_table(
        cls, table: Mapping[str, Any], *, where: str, base: ExportLayout | None = None
    ) -> ExportLayout:
        """The layout of an `[export]` table: its keys replace those of `base` (the defaults).

        Raises:
            ConfigKeyError: A key that is not a field (the nearest field is named).
            ExportError: A value that is not a pattern (or a list of them).
        """
        from walkit_data.config_keys import check_keys

        names = [f.name for f in fields(cls)]
        check_keys(table, names, "[export]", path=where)
        values: dict[str, Any] = {}
        for key, value in table.items():
            items = [value] if isinstance(value, str) else value
            if (
                not isinstance(items, list)
                or not items
                or not all(isinstance(v, str) and v.strip() for v in items)
            ):
                raise ExportError(f"[export] {key} must be a pattern or a list of them", path=where)
            if key in _NAME_PATTERNS:
                if len(items) != 1 or "<sec>" not in items[0] or "<nsec>" not in items[0]:
                    raise ExportError(
                        f"[export] {key} must be one file-name pattern holding <sec> and <nsec>",
                        path=where,
                    )
                values[key] = items[0]
            else:
                if key == "start_stamp" and any("/" in v for v in items):
                    raise ExportError(
                        "[export] start_stamp matches file names (the trial folder is the one "
                        "holding the file): no '/'",
                        path=where,
                    )
                values[key] = tuple(items)
        return replace(base or cls(), **values)

    def to_json(self) -> dict[str, Any]:
        """The layout as plain JSON values (it travels to workers and into sync's input stamp)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ExportLayout:
        """Inverse of `to_json`."""
        values: dict[str, Any] = {
            key: value if isinstance(value, str) else tuple(value) for key, value in data.items()
        }
        return cls(**values)


_NAME_PATTERNS: Final = frozenset({"start_stamp_name", "depth_name"})


def _part_regex(part: str, *, star: str = "[^/]*", one: str = "[^/]") -> str:
    """One path part of a glob (`*`, `?`, `[...]`; anything else literal) as regex text."""
    out: list[str] = []
    position = 0
    while position < len(part):
        ch = part[position]
        position += 1
        if ch == "*":
            out.append(star)
        elif ch == "?":
            out.append(one)
        elif ch == "[":
            # fnmatch's class: `[!...]` negates, `]` first is literal; unclosed `[` is literal
            end = position + (1 if part[position : position + 1] in ("!", "^") else 0)
            end = part.find("]", end + 1 if part[end : end + 1] == "]" else end)
            if end < 0:
                out.append(re.escape(ch))
                continue
            body = part[position:end]
            position = end + 1
            negate = body[:1] in ("!", "^")
            body = body[1:] if negate else body
            text = body.replace("\\", "\\\\").replace("^", "\\^")
            out.append(f"[^/{text}]" if negate else f"[{text}]")
        else:
            out.append(re.escape(ch))
    return "".join(out)


@functools.lru_cache(maxsize=256)
def _glob_regex(pattern: str) -> re.Pattern[str]:
    """A relative-path glob (`*`, `?`, `[...]`, `**/`) as a compiled regex matching whole paths,
    case-insensitively (exports made on Windows name the same file `Gait_RGB.AVI`)."""
    parts = pattern.strip("/").split("/")
    out: list[str] = []
    for number, part in enumerate(parts):
        last = number == len(parts) - 1
        if part == "**":
            out.append(".*" if last else "(?:[^/]+/)*")
            continue
        text = _part_regex(part)
        out.append(text if last else f"{text}/")
    return re.compile("".join(out) + r"\Z", re.IGNORECASE)


@functools.lru_cache(maxsize=64)
def _name_regex(pattern: str) -> re.Pattern[str]:
    """A file-name pattern with `<sec>`, `<nsec>`, `<index>`, `*`, `?` and `[...]` as a compiled
    regex (case-insensitive)."""
    groups = {"<sec>": r"(?P<sec>\d+)", "<nsec>": r"(?P<nsec>\d+)", "<index>": r"(?P<index>\d+)"}
    out: list[str] = []
    for token in re.split(r"(<sec>|<nsec>|<index>)", pattern):
        out.append(groups[token] if token in groups else _part_regex(token, star=".*", one="."))
    return re.compile("".join(out) + r"\Z", re.IGNORECASE)


def _matches(patterns: Sequence[str], rel: str) -> bool:
    return any(_glob_regex(pattern).match(rel) for pattern in patterns)


DEFAULT_LAYOUT: Final = ExportLayout()


@dataclass(frozen=True)
class ExportVideo:
    """The gait camera's video in an export: exact stamps and `avi:` references, in video order."""

    stamps_ns: NDArray[np.int64]
    refs: tuple[str, ...]
    video_frames: int | None  # from the AVI header; None when it could not be read
    warnings: tuple[str, ...] = ()
    stamps_file: str | None = None  # the timestamp file, relative to the trial folder
    stamps_format: TextFormat | None = None  # how its text was read

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])


@dataclass(frozen=True)
class DepthStream:
    """The depth frames: stamps from the file names and references, sorted by stamp."""

    stamps_ns: NDArray[np.int64]
    refs: tuple[str, ...]
    indices: NDArray[np.int64]  # the recorder's frame index in the name, -1 when absent
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])


def parse_stamp_text(
    text: str, *, source: str = "<text>", trial: str | None = None
) -> NDArray[np.int64]:
    """Parse timestamps (decimal seconds, or integer ns) into int64 ns.

    Numbers are separated by white space, `;` or `,`; a file without `.` whose commas sit in
    numbers of seconds has decimal commas (`1614163462,123456789`, lab_text.number_tokens).

    Args:
        text: The file's content (a leading byte order mark is dropped).
        source: File name for messages.
        trial: Trial id for messages.

    Returns:
        An int64 numpy array of nanoseconds.

    Raises:
        ExportError: A token is not a number.
    """
    lines, _, _ = number_tokens(text.removeprefix("\ufeff"))
    values: list[int] = []
    for line_number, tokens in enumerate(lines, start=1):
        for token in tokens:
            values.append(_stamp_ns(token, source=source, trial=trial, line=line_number))
    return np.asarray(values, dtype=np.int64)


def read_stamp_file(
    data: bytes, *, source: str = "<bytes>", trial: str | None = None
) -> tuple[NDArray[np.int64], TextFormat]:
    """A timestamp file's bytes as int64 ns, and how its text was read (encoding, BOM, line
    ends, separator, decimal mark: lab_text).

    Raises:
        ExportError: A token is not a number.
    """
    text, encoding, line_ends = decode(data)
    _, separator, decimal = number_tokens(text)
    stamps = parse_stamp_text(text, source=source, trial=trial)
    return stamps, TextFormat(encoding, line_ends, separator, decimal)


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
    # nsec is the nanosecond count as ROS writes it (`stamp.nsec`), zero-padded to 9 digits by
    # the WALKit recorder (ASBGO TrialDataParameters nsec_length = 9) but not by every writer:
    # `_5_123` is 5 s + 123 ns, as `_5_000000123`. A 10th digit cannot be a nanosecond count.
    if not (sec.isdigit() and nsec.isdigit()) or len(nsec) > 9:
        return None
    return int(sec) * NS_PER_S + int(nsec)


def _name_stamp(name: str, pattern: str) -> tuple[int, int] | None:
    match = _name_regex(pattern).match(PurePosixPath(name).name)
    if match is None:
        return None
    stamp = _sec_nsec(match["sec"], match["nsec"])
    if stamp is None:
        return None
    if "index" in match.re.groupindex:
        return stamp, int(match["index"])
    # Without <index> in the pattern, the recorder's frame index is the part before <sec>.
    head = PurePosixPath(name).name[: match.start("sec")].rstrip("_")
    last = head.rpartition("_")[2]
    return stamp, int(last) if last.isdigit() and head != last else -1


def depth_name_stamp(name: str, layout: ExportLayout | None = None) -> tuple[int, int] | None:
    """(stamp_ns, index) from `…[_<index>]_<sec>_<nsec>.png` (index -1 if absent), else None."""
    return _name_stamp(name, (layout or DEFAULT_LAYOUT).depth_name)


def sync_name_stamp(name: str, layout: ExportLayout | None = None) -> int | None:
    """The trial start in ns from `…_<sec>_<nsec>.stamp`; None if the name does not match."""
    parsed = _name_stamp(name, (layout or DEFAULT_LAYOUT).start_stamp_name)
    return None if parsed is None else parsed[0]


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

    def pick(self, role: str) -> str | None:
        """The one file playing `role` (a pattern field of ExportLayout), or None.

        Raises:
            ExportError: Two files match the role's first matching pattern (both named).
        """
        patterns: tuple[str, ...] = getattr(self.layout, role)
        exclude = self.layout.contacts if role == "xsens" else ()
        for pattern in patterns:
            regex = _glob_regex(pattern)
            found = [rel for rel in self.files if regex.match(rel) and not _matches(exclude, rel)]
            if len(found) > 1:
                raise self._error(
                    f"{len(found)} files match the {role} pattern {pattern!r}: "
                    f"{', '.join(found)} (set `{role}` in [export] of acquisition.toml "
                    "or with --export-layout)"
                )
            if found:
                return found[0]
        return None

    @contextlib.contextmanager
    def local_path(self, rel: str) -> Iterator[Path]:
        """A real file path for one of the trial's files (a temporary copy inside a zip)."""
        with self._storage.local_path(self._full(rel)) as path:
            yield path

    @property
    def xsens_file(self) -> str | None:
        """The Xsens export (relative path): the .mvnx if there is one, else the MVN .xlsx.

        Raises:
            ExportError: Several files match the chosen pattern.
        """
        return self.pick("xsens")

    @property
    def contacts_file(self) -> str | None:
        """The foot-contact workbook (the lab's "FC" .xlsx), or None.

        Raises:
            ExportError: Several files match.
        """
        return self.pick("contacts")

    def camera(self) -> ExportVideo:
        """The gait camera frames: stamps (int64 ns) and `avi:` references.

        Raises:
            ExportError: The video or its timestamp file is missing, doubled or unreadable.
        """
        video = self.pick("video")
        stamps_file = self.pick("video_stamps")
        for rel, role in ((video, "video"), (stamps_file, "video_stamps")):
            if rel is None:
                wanted = " or ".join(getattr(self.layout, role))
                raise self._error(f"missing {role}: no file matches {wanted}")
        assert video is not None and stamps_file is not None
        stamps, stamps_format = read_stamp_file(
            self._storage.read_bytes(self._full(stamps_file)),
            source=self._storage.display(self._full(stamps_file)),
            trial=self.id,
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
        return ExportVideo(stamps, refs, frames, tuple(warnings), stamps_file, stamps_format)

    def depth(self) -> DepthStream:
        """The depth frames (files matching `depth`): stamps from their names, sorted by stamp.

        Raises:
            ExportError: A depth PNG whose name does not match `depth_name`, or names whose
                stamps run against their frame indices (a writer that did not mean `<nsec>`
                as the nanosecond count).
        """
        found: list[tuple[int, int, str]] = []
        for rel in self.files:
            if not _matches(self.layout.depth, rel):
                continue
            parsed = depth_name_stamp(rel, self.layout)
            if parsed is None:
                raise self._error(
                    f"depth file name does not match {self.layout.depth_name} "
                    "(<nsec>: at most 9 digits)",
                    rel,
                )
            found.append((parsed[0], parsed[1], rel))
        found.sort()
        indices = np.asarray([index for _, index, _ in found], dtype=np.int64)
        if indices.size > 1 and (indices >= 0).all() and np.any(np.diff(indices) <= 0):
            first = int(np.flatnonzero(np.diff(indices) <= 0)[0])
            raise self._error(
                f"depth frames sorted by the stamp in their names run against their frame "
                f"index ({found[first][2]} before {found[first + 1][2]}): <nsec> is read as "
                "the nanosecond count",
                found[first + 1][2],
            )
        warnings: tuple[str, ...] = ()
        others = [rel for rel in self.files if rel.lower().endswith(".png")]
        if not found and others:
            # PNGs under another name are most likely the depth frames: say why none was read.
            warnings = (
                f"no depth frame: no file matches {' or '.join(self.layout.depth)} "
                f"({len(others)} other .png files, e.g. {others[0]}; set `depth` in [export])",
            )
        return DepthStream(
            np.asarray([stamp for stamp, _, _ in found], dtype=np.int64),
            tuple(f"png:{rel}" for _, _, rel in found),
            indices,
            warnings,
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
        contacts_rel = self.contacts_file
        if rel is None:
            wanted = " or ".join(self.layout.xsens)
            only = f"; {contacts_rel} holds foot contacts only" if contacts_rel else ""
            raise self._error(
                f"no Xsens export in the trial folder (no file matches {wanted}{only})"
            )
        name = self._storage.display(self._full(rel))
        unread = [
            other
            for other in self.files
            if other != rel
            and _matches(self.layout.xsens, other)
            and not _matches(self.layout.contacts, other)
        ]
        if rel.lower().endswith(".mvnx"):
            with self._storage.open(self._full(rel)) as handle:
                recording = read_mvnx(
                    handle,
                    channels=channels,
                    segments=segments,
                    contacts_required=contacts_required,
                    allow_truncated=allow_truncated,
                    name=name,
                    trial=self.id,
                )
            ignored = [f"{other} not read: {rel} is" for other in unread]
            if contacts_rel is not None:
                ignored.append(f"{contacts_rel} ignored: the MVNX carries the foot contacts")
            if not ignored:
                return recording
            return replace(recording, warnings=(*recording.warnings, *ignored))
        contacts = None
        if contacts_rel is not None:
            contacts = io.BytesIO(self._storage.read_bytes(self._full(contacts_rel)))
        return read_mvn_xlsx(
            io.BytesIO(self._storage.read_bytes(self._full(rel))),
            channels=channels,
            segments=segments,
            contacts_required=contacts_required,
            frame_rate=frame_rate,
            name=name,
            trial=self.id,
            contacts=contacts,
            contacts_name=(
                None if contacts_rel is None else self._storage.display(self._full(contacts_rel))
            ),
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
            if not _matches(self.layout.start_stamp, base):
                continue
            if sync_name_stamp(base, self.layout) is None:
                raise ExportError(
                    f"start stamp file name does not match {self.layout.start_stamp_name} "
                    "(<nsec>: at most 9 digits)",
                    path=self._storage.display(name),
                )
            by_folder.setdefault(folder, []).append(base)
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
                    f"several start stamp files: {', '.join(sorted(stamps))}",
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


def find_exports(raw: Path, layout: ExportLayout | None = None) -> list[Path]:
    """Participant exports directly under `raw`: `*.zip` files and folders with a start stamp.

    Args:
        raw: The acquisition folder.
        layout: Names the start stamp files (`start_stamp`); the defaults when None.

    Returns:
        Sorted paths (folders that hold a `walker.bag`-style layout are not exports).
    """
    patterns = (layout or DEFAULT_LAYOUT).start_stamp
    found: list[Path] = []
    for entry in sorted(raw.iterdir()):
        is_zip = entry.is_file() and entry.suffix.lower() == ".zip"
        # matched as the trials' files are (case-insensitively): not Path.rglob's own matching
        if is_zip or (
            entry.is_dir()
            and any(_matches(patterns, path.name) and path.is_file() for path in entry.rglob("*"))
        ):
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
    contacts: Path | str | IO[bytes] | None = None,
    contacts_name: str | None = None,
) -> MvnxRecording:
    """Read an MVN Excel export into the same `MvnxRecording` that read_mvnx gives.

    Sheets (see `XLSX_SHEETS`) map to MVNX channels; each has a `Frame` column and then one
    column per segment component (`Pelvis x`, `Right Upper Leg q0`, …). The frame rate comes
    from the "General Information" sheet ("Frame Rate") or from `frame_rate`; failing both it
    is the WALKit default (60 Hz) with a warning. A workbook without the quaternion sheet gives
    its orientation from "Segment Orientation - Euler" (see `euler_to_quaternion`). MVN's Excel
    export carries no foot contacts: they come from the lab's second ("FC") workbook, read by
    `read_contacts_workbook`, whose frames must be the MVN workbook's.

    Args:
        source: The .xlsx path or a seekable binary file object.
        channels: MVNX channel names to read; None reads every known sheet.
        segments: Segments to keep in segment channels; None keeps all.
        contacts_required: Always raises for an .xlsx when true (no contacts).
        frame_rate: Rate to use when the workbook does not state it.
        name: How to name the source in messages.
        trial: Trial id for messages.
        contacts: The foot-contact workbook paired with this one, if any.
        contacts_name: How to name it in messages.

    Returns:
        The recording; `foot_contacts` from `contacts`, None without it.

    Raises:
        MvnxError: Unreadable workbook, no known sheet, sheets that disagree on frames, a
            contact workbook that is unreadable or covers other frames.
    """
    import openpyxl

    label = name or str(getattr(source, "name", source))
    if contacts_required and contacts is None:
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
    try:
        rate, configuration = _general_information(workbook, frame_rate, warnings)
        sheets = _XlsxSheets(label, trial, keep)
        for sheet, channel in (*XLSX_SHEETS.items(), (EULER_SHEET, "orientation")):
            if sheet not in workbook.sheetnames or (wanted is not None and channel not in wanted):
                continue
            if sheet == EULER_SHEET and channel in sheets.data:
                continue  # the quaternion sheet was read: the Euler angles add nothing
            sheets.add(sheet, channel, workbook[sheet].iter_rows(values_only=True), warnings)
    finally:
        workbook.close()
    frames = sheets.frames
    if frames is None:
        raise MvnxError("no MVN data sheet in the workbook", path=label, trial=trial)
    if frames.size and np.any(np.diff(frames) <= 0):
        raise MvnxError("Frame column is not increasing", path=label, trial=trial)
    states: NDArray[np.bool_] | None = None
    if contacts is not None:
        states = _paired_contacts(
            contacts, frames, name=contacts_name or "contacts workbook", mvn=label, trial=trial
        )
    else:
        warnings.append("MVN Excel export: no foot contacts")
    return _xlsx_recording(sheets, frames, rate, configuration, states, warnings)


def _xlsx_recording(
    sheets: _XlsxSheets,
    frames: NDArray[np.int64],
    rate: float,
    configuration: str | None,
    states: NDArray[np.bool_] | None,
    warnings: list[str],
) -> MvnxRecording:
    """The workbook's sheets as the recording read_mvnx would give (no MVNX-only fields)."""
    data, all_segments, keep = sheets.data, sheets.all_segments, sheets.keep
    kept = all_segments if keep is None else tuple(s for s in all_segments if s in keep)
    return MvnxRecording(
        source=sheets.label,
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
        contact_states=states,
        contact_labels=None if states is None else MVNX_CONTACT_NAMES,
        calibration=(),
        ms=None,
        time_ms=None,
        tc=None,
        rec_date=None,
        rec_date_ms=None,
        segment_points={},
        truncated=False,
        warnings=tuple(warnings),
        _data=data,
        trial=sheets.trial,
    )


def _general_information(
    workbook: Any, frame_rate: float | None, warnings: list[str]
) -> tuple[float, str | None]:
    """The frame rate (`frame_rate` first, else the sheet's, else the default) and the suit
    configuration of the "General Information" sheet."""
    rate = frame_rate
    configuration: str | None = None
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
    return rate, configuration


class _XlsxSheets:
    """The data sheets of an MVN workbook as MVNX channels, checked to agree on frames."""

    def __init__(self, label: str, trial: str | None, keep: frozenset[str] | None) -> None:
        self.label, self.trial, self.keep = label, trial, keep
        self.data: dict[str, NDArray[np.float64]] = {}
        self.frames: NDArray[np.int64] | None = None
        self.all_segments: tuple[str, ...] = ()

    def _error(self, reason: str) -> MvnxError:
        return MvnxError(reason, path=self.label, trial=self.trial)

    def add(
        self, sheet: str, channel: str, rows: Iterator[tuple[Any, ...]], warnings: list[str]
    ) -> None:
        """Read one sheet (a Frame column, then one column per segment component).

        Raises:
            MvnxError: no Frame column, or other frames or segments than the sheets before.
        """
        found = _header_row(rows, lambda row: bool(row) and _header_key(row[0]) == "frame")
        header = None if found is None else found[1]
        if header is None:
            raise self._error(
                f"sheet {sheet!r} has no header row starting with a Frame column in its first "
                f"{HEADER_ROWS_SEARCHED} rows"
            )
        columns = [str(h) for h in header[1:] if h is not None]
        body = np.array(
            [[np.nan if v is None else v for v in row[: len(columns) + 1]] for row in rows],
            dtype=np.float64,
        )
        if body.size == 0:
            body = body.reshape(0, len(columns) + 1)
        sheet_frames = body[:, 0].astype(np.int64)
        if self.frames is None:
            self.frames = sheet_frames
        elif not np.array_equal(self.frames, sheet_frames):
            raise self._error(f"sheet {sheet!r} has other frames than the first sheet read")
        values = body[:, 1:]
        if sheet == EULER_SHEET:
            values, columns = euler_to_quaternion(values, columns)
            warnings.append(
                f"orientation from the {EULER_SHEET!r} sheet (no quaternion sheet), "
                "taken as MVN's x roll, y pitch, z yaw applied z-y-x"
            )
        if channel in SEGMENT_CHANNELS:
            values = self._segment_columns(sheet, values, columns)
        self.data[channel] = np.ascontiguousarray(values)

    def _segment_columns(
        self, sheet: str, values: NDArray[np.float64], columns: Sequence[str]
    ) -> NDArray[np.float64]:
        labels = [_segment_label(c)[0] for c in columns]
        seg_order = tuple(dict.fromkeys(labels))
        if not self.all_segments:
            self.all_segments = seg_order
        elif seg_order != self.all_segments:
            raise self._error(f"sheet {sheet!r} lists other segments than the first segment sheet")
        if self.keep is not None:
            mask = np.array([lab in self.keep for lab in labels], dtype=bool)
            values = values[:, mask]
        return values


def euler_to_quaternion(
    degrees: NDArray[np.float64], columns: Sequence[str]
) -> tuple[NDArray[np.float64], list[str]]:
    """MVN segment Euler angles (`Pelvis x|y|z`, degrees) as quaternions (`Pelvis q0..q3`).

    MVN states segment orientation as x roll, y pitch, z yaw; they are composed as yaw about
    z, then pitch about y, then roll about x (the Xsens convention), so the heading (z) of the
    quaternion is the sheet's z exactly. q0 is the scalar part, as in MVNX.

    Raises:
        MvnxError: A segment without its three x, y, z columns.
    """
    by_segment: dict[str, dict[str, int]] = {}
    for position, column in enumerate(columns):
        segment, axis = _segment_label(column)
        by_segment.setdefault(segment, {})[axis.lower()] = position
    out: list[NDArray[np.float64]] = []
    names: list[str] = []
    for segment, axes in by_segment.items():
        if set(axes) != {"x", "y", "z"}:
            raise MvnxError(
                f"sheet {EULER_SHEET!r}: segment {segment} has columns {sorted(axes)}, not x, y, z"
            )
        half = np.deg2rad(degrees[:, [axes["x"], axes["y"], axes["z"]]]) / 2.0
        cr, cp, cy = np.cos(half).T
        sr, sp, sy = np.sin(half).T
        out.append(
            np.column_stack(
                [
                    cr * cp * cy + sr * sp * sy,
                    sr * cp * cy - cr * sp * sy,
                    cr * sp * cy + sr * cp * sy,
                    cr * cp * sy - sr * sp * cy,
                ]
            )
        )
        names.extend(f"{segment} q{k}" for k in range(4))
    values = np.hstack(out) if out else np.empty((degrees.shape[0], 0))
    return values, names


_CONTACT_HEADERS: Final[dict[str, int]] = {
    "leftfootheel": 0,
    "leftheel": 0,
    "leftfoottoe": 1,
    "lefttoe": 1,
    "rightfootheel": 2,
    "rightheel": 2,
    "rightfoottoe": 3,
    "righttoe": 3,
}


def _header_key(value: object) -> str:
    return re.sub(r"[\s_\-]", "", str(value)).lower()


def read_contacts_workbook(
    source: Path | str | IO[bytes], *, name: str | None = None, trial: str | None = None
) -> tuple[NDArray[np.int64] | None, NDArray[np.bool_]]:
    """The foot contacts of the lab's "FC" workbook: (frames or None, (n, 4) booleans).

    The sheet read is the first whose name holds "contact" and then the first of the others
    with the four columns `LeftFoot_Heel`, `LeftFoot_Toe`, `RightFoot_Heel`, `RightFoot_Toe`
    (MVNX's contact names; spaces, underscores, case and "Foot" optional: `Left Heel`), its
    header row found below any title rows (within the first `HEADER_ROWS_SEARCHED`). An
    optional `Frame` column gives MVN frame numbers. Values are 0/1 (or TRUE/FALSE).

    Raises:
        MvnxError: Unreadable workbook, no sheet with the four columns, a value not 0/1.
    """
    import openpyxl

    label = name or str(getattr(source, "name", source))
    try:
        workbook = openpyxl.load_workbook(source, read_only=True, data_only=True)
    except Exception as exc:  # openpyxl raises many types for a bad file
        raise MvnxError(f"not a readable workbook: {exc}", path=label, trial=trial) from exc
    try:
        order = sorted(workbook.sheetnames, key=lambda sheet: "contact" not in sheet.lower())
        for sheet in order:
            rows = workbook[sheet].iter_rows(values_only=True)
            found = _header_row(rows, lambda row: len(_contact_columns(row)) == 4)
            if found is None:
                continue
            header_line, header = found
            keys = [_header_key(h) for h in header]
            where = _contact_columns(header)
            frame_column = keys.index("frame") if "frame" in keys else None
            frames: list[int] = []
            states: list[list[bool]] = []
            for number, row in enumerate(rows, start=header_line + 1):
                if all(v is None for v in row):
                    continue
                try:
                    if frame_column is not None:
                        frame: Any = row[frame_column]
                        frames.append(int(frame))
                    states.append([_contact_value(row[where[j]]) for j in range(4)])
                except (TypeError, ValueError, IndexError):
                    raise MvnxError(
                        f"sheet {sheet!r} row {number}: foot contacts must be 0 or 1 "
                        f"(and Frame an integer), got {row!r}",
                        path=label,
                        trial=trial,
                    ) from None
            array = np.asarray(states, dtype=np.bool_).reshape(-1, 4)
            return (np.asarray(frames, dtype=np.int64) if frame_column is not None else None,
                    array)  # fmt: skip
    finally:
        workbook.close()
    raise MvnxError(
        "no sheet with the four foot-contact columns LeftFoot_Heel, LeftFoot_Toe, "
        f"RightFoot_Heel, RightFoot_Toe in its first {HEADER_ROWS_SEARCHED} rows "
        f"(sheets: {', '.join(workbook.sheetnames)})",
        path=label,
        trial=trial,
    )


def _contact_columns(row: Sequence[object]) -> dict[int, int]:
    """contact (0 lh, 1 lt, 2 rh, 3 rt) -> the column of a header row holding it."""
    keys = [_header_key(h) for h in row]
    return {
        _CONTACT_HEADERS[key]: column for column, key in enumerate(keys) if key in _CONTACT_HEADERS
    }


def _header_row(
    rows: Iterator[tuple[Any, ...]], is_header: Callable[[tuple[Any, ...]], bool]
) -> tuple[int, tuple[Any, ...]] | None:
    """(its row number, the row): the first of a sheet's first rows that `is_header` accepts
    (title rows above it are skipped; `rows` then continues with the data); None if none does."""
    for number in range(1, HEADER_ROWS_SEARCHED + 1):
        row = next(rows, None)
        if row is None:
            return None
        if is_header(row):
            return number, row
    return None


def _contact_value(value: object) -> bool:
    if isinstance(value, bool):
        return value
    number = float(value)  # type: ignore[arg-type]
    if number not in (0.0, 1.0):
        raise ValueError(value)
    return number == 1.0


def _paired_contacts(
    source: Path | str | IO[bytes],
    frames: NDArray[np.int64],
    *,
    name: str,
    mvn: str,
    trial: str | None,
) -> NDArray[np.bool_]:
    contact_frames, states = read_contacts_workbook(source, name=name, trial=trial)
    if contact_frames is None:
        if states.shape[0] != frames.size:
            raise MvnxError(
                f"{states.shape[0]} rows of foot contacts for {frames.size} frames in {mvn}: "
                "not the same recording?",
                path=name,
                trial=trial,
            )
        return states
    if not np.array_equal(contact_frames, frames):
        span = f"{contact_frames[0]}..{contact_frames[-1]}" if contact_frames.size else "none"
        mvn_span = f"{frames[0]}..{frames[-1]}" if frames.size else "none"
        raise MvnxError(
            f"foot contacts for frames {span} ({contact_frames.size}) but {mvn} has frames "
            f"{mvn_span} ({frames.size}): not the same recording?",
            path=name,
            trial=trial,
        )
    return states
