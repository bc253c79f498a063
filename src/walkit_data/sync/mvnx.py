"""Streaming reader of Xsens MVNX exports (v3 and v4), tolerant of the variants real files show.

`read_mvnx(path)` walks the file once with lxml's incremental parser (`XMLPullParser`, fed 64 KiB
at a time, the engine of `iterparse`), clearing every frame and its predecessors as soon as it is
read, so memory holds the header, the requested channels as float arrays and nothing of the XML
tree. Feeding by hand matters for broken files: `iterparse` drops the frames it parsed from the
block in which an error occurs, and at the end of a truncated file lxml closes the open elements
itself, which would pass a half-written frame off as complete; here every frame reported by
`feed()` is complete and nothing reported by a failing `close()` is used. Channels are chosen by
tag name, and the others are skipped in C (`iterchildren(*tags)`); `segments=` further keeps
only some segments' columns. What it copes with, each covered by a test that writes such a file:

- MVNX 3 (segment points as `pos_s`, no `footContacts`) and MVNX 4 (`pos_b`, `footContacts`);
- calibration frames (`identity`, `tpose`, `tpose-isb`, `npose`): recognised by `type`, or, when a
  file writes no `type`, by an `index` that is missing, empty or negative; they are listed in
  `calibration` and never mixed with the data;
- time from `index` and `frameRate` only: `ms` (all zero in some exports), `tc`, `time` and the
  subject's `recDateMSecsSinceEpoch` (absent in MVN 2019 exports) are kept as optional anchors;
- FullBody, LowerBody (no `<sensors>`) and UpperBody (contacts a constant `1 1 1 1`, reported as
  absent) configurations; channels that were not exported; any frame rate; CRLF line endings;
  the default namespace `http://www.xsens.com/mvn/mvnx` or none;
- foot contacts mapped to LeftFoot_Heel, LeftFoot_Toe, RightFoot_Heel, RightFoot_Toe through
  `footContactDefinition` (never by position; the standard order is assumed, with a warning, only
  when a file has contacts but no definition); a definition without a `footContacts` channel means
  no contacts;
- a truncated file (recorder killed): `MvnxTruncatedError` naming the last complete frame, or,
  with `allow_truncated=True`, the complete frames with `truncated=True` and a warning. NUL bytes
  or garbage after a complete `</frames>` are ignored with a warning.

Numbers are converted in bulk: the texts of up to `_CHUNK_FRAMES` frames of one channel are joined
into lines and parsed by pyarrow's CSV reader (about 4x faster than `np.fromstring`); a chunk that
does not parse as a clean rectangle falls back to a per-frame parse that names the bad frame.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Final

import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.csv as pacsv  # type: ignore[import-untyped]
from lxml import etree

from walkit_data.contracts import MVNX_CONTACT_NAMES
from walkit_data.sync.columns import to_numpy as arrow_to_numpy
from walkit_data.sync.errors import ContactsMissingError, MvnxError, MvnxTruncatedError

if TYPE_CHECKING:
    import pandas as pd
    from numpy.typing import NDArray

__all__ = [
    "CONTACTS_CHANNEL",
    "SYNC_CHANNELS",
    "SYNC_SEGMENTS",
    "MvnxRecording",
    "read_mvnx",
]

CONTACTS_CHANNEL: Final = "footContacts"
# What sync needs: contacts plus pelvis and feet kinematics.
SYNC_CHANNELS: Final[tuple[str, ...]] = (
    CONTACTS_CHANNEL,
    "position",
    "velocity",
    "orientation",
    "angularVelocity",
)
SYNC_SEGMENTS: Final[tuple[str, ...]] = ("Pelvis", "LeftFoot", "RightFoot")
SEGMENT_CHANNELS: Final = frozenset(
    {
        "orientation",
        "position",
        "velocity",
        "acceleration",
        "angularVelocity",
        "angularAcceleration",
    }
)
SENSOR_CHANNELS: Final = frozenset(
    {
        "sensorFreeAcceleration",
        "sensorMagneticField",
        "sensorOrientation",
        "sensorAcceleration",
        "sensorAngularVelocity",
    }
)
JOINT_CHANNELS: Final = frozenset({"jointAngle", "jointAngleXZY"})
ERGO_CHANNELS: Final = frozenset({"jointAngleErgo", "jointAngleErgoXZY"})
CALIBRATION_TYPES: Final = frozenset({"identity", "tpose", "tpose-isb", "npose"})

_CHUNK_FRAMES: Final = 2048
_TAIL_BYTES: Final = 4096
_READ_BYTES: Final = 1 << 16

Source = Path | str | IO[bytes]


@dataclass(frozen=True, eq=False)
class MvnxRecording:
    """One MVNX export: header, per-frame anchors and the channels read, as float64 arrays.

    Rows are the normal frames in file order; `time_s[k]` is `(index[k] - index[0]) / frame_rate`.
    Foot contacts are `contact_states` (n, 4) booleans in MVNX_CONTACT_NAMES order, or None;
    `contact_unknown` marks, in the same shape, the values that were not a number (`nan`,
    `inf`): their state is unknown, never "no contact" (None when every value was a number).
    `foot_contacts` gives them as a pandas DataFrame with those four labelled columns (nullable
    booleans, NA where unknown, when some are unknown). Other channels are as written: a value
    that is not a number stays NaN or infinite for the caller to judge.
    """

    source: str
    version: str | None
    mvn_version: str | None
    configuration: str | None
    frame_rate: float
    segments: tuple[str, ...]
    available_segments: tuple[str, ...]
    sensors: tuple[str, ...]
    joints: tuple[str, ...]
    index: NDArray[np.int64]
    time_s: NDArray[np.float64]
    channels: tuple[str, ...]
    available_channels: tuple[str, ...]
    contact_states: NDArray[np.bool_] | None
    contact_labels: tuple[str, ...] | None
    calibration: tuple[str, ...]
    ms: NDArray[np.int64] | None
    time_ms: NDArray[np.int64] | None
    tc: tuple[str, ...] | None
    rec_date: str | None
    rec_date_ms: int | None
    segment_points: Mapping[str, Mapping[str, tuple[float, float, float]]]
    truncated: bool
    warnings: tuple[str, ...]
    _data: Mapping[str, NDArray[np.float64]] = field(repr=False)
    trial: str | None = None
    contact_unknown: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        # Frozen means frozen: the arrays are shared with every caller, so make them read-only.
        arrays = (
            self.index,
            self.time_s,
            self.ms,
            self.time_ms,
            self.contact_states,
            self.contact_unknown,
        )
        for array in (*arrays, *self._data.values()):
            if array is not None:
                array.flags.writeable = False

    def _error(self, reason: str) -> MvnxError:
        return MvnxError(reason, path=self.source, trial=self.trial)

    @property
    def foot_contacts(self) -> pd.DataFrame | None:
        """The four labelled boolean contact columns (MVNX_CONTACT_NAMES), or None when absent.

        Where a value was not a number the columns are pandas' nullable booleans with NA there
        (unknown is never False). Built on demand: reading a file does not need pandas.
        """
        if self.contact_states is None:
            return None
        import pandas as pd

        frame = pd.DataFrame(
            {name: self.contact_states[:, j] for j, name in enumerate(MVNX_CONTACT_NAMES)}
        )
        if self.contact_unknown is None or not self.contact_unknown.any():
            return frame
        frame = frame.astype("boolean")
        for j, name in enumerate(MVNX_CONTACT_NAMES):
            frame.loc[self.contact_unknown[:, j], name] = pd.NA
        return frame

    def __len__(self) -> int:
        return int(self.index.shape[0])

    @property
    def n_frames(self) -> int:
        """Number of normal frames read."""
        return len(self)

    def has_channel(self, name: str) -> bool:
        """Whether channel `name` was read from this file."""
        return name in self._data

    def raw_channel(self, name: str) -> NDArray[np.float64]:
        """Channel `name` as written: (n_frames, values per frame).

        Raises:
            MvnxError: The channel was not exported or not requested.
        """
        try:
            return self._data[name]
        except KeyError:
            present = ", ".join(self.channels) or "none"
            why = "was not requested" if name in self.available_channels else "is not exported"
            raise self._error(f"channel {name!r} {why} (read: {present})") from None

    def channel(self, name: str) -> NDArray[np.float64]:
        """Channel `name` shaped by what it is per: segment, sensor or joint.

        Segment channels give (n, segments, 3|4), sensor channels (n, sensors, 3|4), joint
        channels (n, joints, 3); anything else (centerOfMass, footContacts, ergonomic angles)
        stays (n, values).

        Raises:
            MvnxError: The channel was not exported or not requested.
        """
        data = self.raw_channel(name)
        items = self._items_of(name)
        if items and data.shape[1] % len(items) == 0:
            return data.reshape(data.shape[0], len(items), data.shape[1] // len(items))
        return data

    def segment_channel(self, segment: str, name: str) -> NDArray[np.float64]:
        """One segment's values of a segment channel: (n, 3) or (n, 4) for orientation.

        Raises:
            MvnxError: Unknown segment, or a channel that is not per segment or not read.
        """
        if name not in SEGMENT_CHANNELS:
            raise self._error(f"{name!r} is not a segment channel")
        try:
            position = self.segments.index(segment)
        except ValueError:
            if segment in self.available_segments:
                raise self._error(
                    f"segment {segment!r} was not requested (read: {', '.join(self.segments)})"
                ) from None
            raise self._error(
                f"no segment {segment!r} in this {self.configuration or 'MVNX'} export "
                f"(segments: {', '.join(self.available_segments)})"
            ) from None
        return self.channel(name)[:, position, :]

    def _items_of(self, name: str) -> tuple[str, ...]:
        if name in SEGMENT_CHANNELS:
            return self.segments
        if name in SENSOR_CHANNELS:
            return self.sensors
        if name in JOINT_CHANNELS:
            return self.joints
        return ()


@dataclass
class _Header:
    version: str | None
    mvn_version: str | None
    configuration: str | None
    frame_rate: float
    segments: tuple[str, ...]
    sensors: tuple[str, ...]
    joints: tuple[str, ...]
    contact_definition: tuple[str, ...] | None
    rec_date: str | None
    rec_date_ms: int | None
    segment_points: dict[str, dict[str, tuple[float, float, float]]]


def _local(tag: object) -> str:
    text = tag if isinstance(tag, str) else str(tag)
    return text.rpartition("}")[2]


def _children(element: etree._Element, name: str) -> list[etree._Element]:
    return [child for child in element if isinstance(child.tag, str) and _local(child.tag) == name]


def _first_child(element: etree._Element, name: str) -> etree._Element | None:
    found = _children(element, name)
    return found[0] if found else None


def _parse_header(frame: etree._Element, source: str, trial: str | None) -> _Header:
    frames = frame.getparent()
    subject = frames.getparent() if frames is not None else None
    root = subject.getparent() if subject is not None else None
    if frames is None or subject is None or root is None or _local(root.tag) != "mvnx":
        raise MvnxError(
            "not an MVNX file: <frame> is not inside <mvnx><subject><frames>",
            path=source,
            trial=trial,
        )
    rate_text = subject.get("frameRate")
    try:
        frame_rate = float(rate_text) if rate_text is not None else float("nan")
    except ValueError:
        frame_rate = float("nan")
    if not np.isfinite(frame_rate) or frame_rate <= 0:
        raise MvnxError(
            f"<subject> has no valid frameRate (got {rate_text!r})", path=source, trial=trial
        )
    segments: list[tuple[int, str]] = []
    points: dict[str, dict[str, tuple[float, float, float]]] = {}
    seg_root = _first_child(subject, "segments")
    for order, segment in enumerate(_children(seg_root, "segment") if seg_root is not None else []):
        label = segment.get("label") or f"segment{order + 1}"
        try:
            seg_id = int(segment.get("id") or order + 1)
        except ValueError:
            seg_id = order + 1
        segments.append((seg_id, label))
        # MVNX 4 writes point positions as pos_b, MVNX 3 as pos_s; take whichever is there.
        seg_points: dict[str, tuple[float, float, float]] = {}
        for point_root in _children(segment, "points"):
            for point in _children(point_root, "point"):
                pos = _first_child(point, "pos_b")
                if pos is None:
                    pos = _first_child(point, "pos_s")
                values = (pos.text or "").split() if pos is not None else []
                if len(values) == 3:
                    try:
                        seg_points[point.get("label") or ""] = (
                            float(values[0]),
                            float(values[1]),
                            float(values[2]),
                        )
                    except ValueError:
                        continue
        points[label] = seg_points
    segments.sort()
    sensors_root = _first_child(subject, "sensors")
    sensors = tuple(
        s.get("label") or ""
        for s in (_children(sensors_root, "sensor") if sensors_root is not None else [])
    )
    joints_root = _first_child(subject, "joints")
    joints = tuple(
        j.get("label") or ""
        for j in (_children(joints_root, "joint") if joints_root is not None else [])
    )
    contact_root = _first_child(subject, "footContactDefinition")
    contact_definition: tuple[str, ...] | None = None
    if contact_root is not None:
        defs: list[tuple[int, str]] = []
        for order, item in enumerate(_children(contact_root, "contactDefinition")):
            try:
                position = int(item.get("index") or order)
            except ValueError:
                position = order
            defs.append((position, item.get("label") or ""))
        defs.sort()
        contact_definition = tuple(label for _, label in defs)
    mvn = _first_child(root, "mvn")
    rec_ms_text = subject.get("recDateMSecsSinceEpoch")
    try:
        rec_date_ms = int(rec_ms_text) if rec_ms_text else None
    except ValueError:
        rec_date_ms = None
    return _Header(
        version=root.get("version"),
        mvn_version=mvn.get("version") if mvn is not None else None,
        configuration=subject.get("configuration"),
        frame_rate=frame_rate,
        segments=tuple(label for _, label in segments),
        sensors=sensors,
        joints=joints,
        contact_definition=contact_definition,
        rec_date=subject.get("recDate"),
        rec_date_ms=rec_date_ms,
        segment_points=points,
    )


def _is_calibration(frame_type: str | None, index_text: str | None) -> bool:
    if frame_type is not None:
        return frame_type != "normal"
    # Without a type attribute, only the index tells: calibration frames have none or a negative.
    if index_text is None or not index_text.strip():
        return True
    return index_text.strip().startswith("-")


_CsvOptions = tuple[Any, Any, Any]
_CSV_OPTIONS: dict[tuple[int, tuple[int, ...] | None], _CsvOptions] = {}


def _csv_options(width: int, columns: tuple[int, ...] | None) -> _CsvOptions:
    options = _CSV_OPTIONS.get((width, columns))
    if options is None:
        names = [f"c{i}" for i in range(width)]
        kept = names if columns is None else [names[i] for i in columns]
        options = (
            pacsv.ReadOptions(column_names=names, use_threads=False, block_size=1 << 24),
            pacsv.ParseOptions(delimiter=" ", quote_char=False, double_quote=False),
            pacsv.ConvertOptions(
                column_types=dict.fromkeys(kept, pa.float64()),
                include_columns=kept,
                null_values=[],
                strings_can_be_null=False,
            ),
        )
        _CSV_OPTIONS[(width, columns)] = options
    return options


class _BadChannelTextError(Exception):
    def __init__(self, row: int, reason: str) -> None:
        super().__init__(reason)
        self.row = row
        self.reason = reason


def _parse_slow(
    texts: list[str | None], width: int, columns: tuple[int, ...] | None
) -> NDArray[np.float64]:
    out = np.empty((len(texts), width), dtype=np.float64)
    for row, text in enumerate(texts):
        values = (text or "").split()
        if len(values) != width:
            raise _BadChannelTextError(row, f"{len(values)} values instead of {width}")
        try:
            out[row] = np.array(values, dtype=np.float64)
        except ValueError as exc:
            raise _BadChannelTextError(row, f"not a number ({exc})") from None
    return out if columns is None else out[:, list(columns)]


def _parse_block(
    texts: list[str | None], width: int, columns: tuple[int, ...] | None
) -> NDArray[np.float64]:
    """Parse one channel's texts (one per frame) into a (len(texts), width) array.

    With `columns`, every row must still hold `width` values, but only those columns are
    converted and returned.
    """
    if width == 0 or not texts:
        return _parse_slow(texts, width, columns)
    try:
        payload = "\n".join(texts).encode("ascii")  # type: ignore[arg-type]
        read_options, parse_options, convert_options = _csv_options(width, columns)
        table = pacsv.read_csv(
            pa.BufferReader(payload),
            read_options=read_options,
            parse_options=parse_options,
            convert_options=convert_options,
        )
        if table.num_rows != len(texts):
            raise ValueError("row count")  # empty lines are skipped by the CSV reader
        out = np.empty((table.num_rows, table.num_columns), dtype=np.float64)
        for position, column in enumerate(table.columns):
            out[:, position] = arrow_to_numpy(column)  # Arrow's own imports pandas
        return out
    except (pa.ArrowInvalid, ValueError, TypeError, UnicodeEncodeError):
        # Ragged rows, stray whitespace, odd tokens: the per-frame path says which frame.
        return _parse_slow(texts, width, columns)


class _ChannelBuffer:
    """Collects one channel's texts and converts them a chunk at a time."""

    __slots__ = ("blocks", "columns", "first_row", "name", "texts", "width")

    def __init__(self, name: str, width: int, columns: tuple[int, ...] | None = None) -> None:
        self.name = name
        self.width = width
        self.columns = columns
        self.texts: list[str | None] = []
        self.blocks: list[NDArray[np.float64]] = []
        self.first_row = 0

    def flush(self) -> None:
        if self.texts:
            try:
                self.blocks.append(_parse_block(self.texts, self.width, self.columns))
            except _BadChannelTextError as bad:
                raise _BadChannelTextError(self.first_row + bad.row, bad.reason) from None
            self.first_row += len(self.texts)
            self.texts.clear()  # in place: the reader holds its bound append

    def result(self) -> NDArray[np.float64]:
        self.flush()
        if not self.blocks:
            kept = self.width if self.columns is None else len(self.columns)
            return np.empty((0, kept), dtype=np.float64)
        return self.blocks[0] if len(self.blocks) == 1 else np.concatenate(self.blocks)


def _path_tail(path: Path) -> Callable[[], bytes]:
    def tail() -> bytes:
        with path.open("rb") as handle:
            size = handle.seek(0, os.SEEK_END)
            handle.seek(max(0, size - _TAIL_BYTES))
            return handle.read()

    return tail


def _stream_tail(stream: IO[bytes], start: int) -> Callable[[], bytes]:
    def tail() -> bytes:
        # A zip member seeks by decompressing from its start: slow, but only on this error path.
        size = stream.seek(0, os.SEEK_END)
        stream.seek(max(start, size - _TAIL_BYTES))
        return stream.read()

    return tail


def _tail_is_complete(read_tail: Callable[[], bytes] | None) -> bool | None:
    """Whether the file ends with `</mvnx>` (NULs and whitespace aside); None if unknown."""
    if read_tail is None:
        return None
    try:
        tail = read_tail()
    except (OSError, ValueError):
        return None
    return tail.rstrip(b"\x00 \t\r\n").endswith(b"</mvnx>")


def read_mvnx(
    source: Source,
    *,
    channels: Iterable[str] | None = None,
    contacts_required: bool = False,
    segments: Iterable[str] | None = None,
    allow_truncated: bool = False,
    name: str | None = None,
    trial: str | None = None,
    anchors: bool = True,
) -> MvnxRecording:
    """Read an Xsens MVNX export in one streaming pass.

    Args:
        source: Path of the .mvnx file, or a binary file object (e.g. a member of a zip).
        channels: Channel tags to read (e.g. `("position", "velocity")`); None reads all.
            `footContacts` is always read when present. Requested channels the file lacks are
            not an error: they are missing from `channels` and `raw_channel` says so.
        contacts_required: Raise `ContactsMissingError` when the file has no foot contacts.
        segments: Keep only these segments in the segment channels (e.g. `("Pelvis",
            "LeftFoot", "RightFoot")`): the other values are checked for count but not
            converted. `segments` of the result lists those kept, in file order; a segment the
            file lacks is simply absent. None keeps all.
        allow_truncated: Return the complete frames of a truncated file instead of raising.
        name: How to name a file object in messages (defaults to its `name`).
        trial: Trial id for error messages.
        anchors: Keep the per-frame `ms`, `time` and `tc` anchors; False skips them (`ms`,
            `time_ms` and `tc` are then None), for readers that time frames by index alone.

    Returns:
        The recording; see `MvnxRecording`.

    Raises:
        MvnxError: Missing or malformed file, no normal frames, inconsistent frames.
        MvnxTruncatedError: The file ends early and `allow_truncated` is false.
        ContactsMissingError: `contacts_required` and the export carries no foot contacts.
    """
    read_tail: Callable[[], bytes] | None
    if isinstance(source, str | Path):
        path = Path(source)
        label = name or str(path)
        if not path.is_file():
            raise MvnxError("file not found", path=label, trial=trial)
        handle: IO[bytes] = path.open("rb")
        read_tail = _path_tail(path)
    else:
        handle = source
        label = name or str(getattr(source, "name", "<stream>"))
        read_tail = _stream_tail(source, source.tell()) if source.seekable() else None

    try:
        return _read(
            handle,
            label=label,
            trial=trial,
            channels=None if channels is None else frozenset(channels) | {CONTACTS_CHANNEL},
            segments=None if segments is None else frozenset(segments),
            contacts_required=contacts_required,
            allow_truncated=allow_truncated,
            read_tail=read_tail,
            anchors=anchors,
        )
    finally:
        if isinstance(source, str | Path):
            handle.close()


class _Collector:
    """Per-frame state of one pass: header, anchors and channel buffers."""

    def __init__(
        self,
        label: str,
        trial: str | None,
        channels: frozenset[str] | None,
        segments: frozenset[str] | None,
        anchors: bool = True,
    ) -> None:
        self.label = label
        self.trial = trial
        self.anchors = anchors
        self.channels = channels
        self.segments = segments
        self.wanted_tags: tuple[str, ...] = ()
        self.header: _Header | None = None
        self.buffers: dict[str, _ChannelBuffer] = {}
        self.available: list[str] = []
        self.local_names: dict[object, str] = {}
        self.indices: list[int] = []
        self.ms_texts: list[str | None] = []
        self.time_texts: list[str | None] = []
        self.tc_texts: list[str | None] = []
        self.calibration: list[str] = []
        self.frames_closed = False
        self.expected_children = 0
        self.appends: dict[object, Callable[[str | None], None]] = {}

    def _error(self, reason: str) -> MvnxError:
        return MvnxError(reason, path=self.label, trial=self.trial)

    def consume(self, events: Iterable[tuple[str, Any]]) -> None:
        local_names = self.local_names
        for _event, frame in events:
            tag = frame.tag
            local = local_names.get(tag)
            if local is None:
                local = local_names[tag] = _local(tag)
            if local == "frames":
                self.frames_closed = True
                continue
            frame_type = frame.get("type")
            index_text = frame.get("index")
            if frame_type != "normal" and (
                frame_type is not None or _is_calibration(frame_type, index_text)
            ):
                if self.header is None:
                    self.header = _parse_header(frame, self.label, self.trial)
                self.calibration.append(frame_type or "calibration")
            else:
                self._normal_frame(frame, index_text)
            # Free the frame and everything before it: memory stays flat however long the file.
            frame.clear(keep_tail=True)
            parent = frame.getparent()
            if parent is not None:
                while frame.getprevious() is not None:
                    del parent[0]

    def _normal_frame(self, frame: Any, index_text: str | None) -> None:
        """Keep a normal frame's index, anchors and the texts of its wanted channels."""
        indices = self.indices
        try:
            indices.append(int(index_text))  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise self._error(
                f"normal frame #{len(indices) + 1} has no valid index (index={index_text!r})"
            ) from None
        if self.anchors:
            get = frame.get
            self.ms_texts.append(get("ms"))
            self.time_texts.append(get("time"))
            self.tc_texts.append(get("tc"))
        if len(indices) == 1:
            if self.header is None:
                self.header = _parse_header(frame, self.label, self.trial)
            self._first_frame(frame)
        appends = self.appends
        matched = 0
        for child in frame.iterchildren(*self.wanted_tags):
            append = appends.get(child.tag)
            if append is not None:
                append(child.text)
                matched += 1
        if matched != self.expected_children:
            raise self._error(
                f"frame index {indices[-1]}: {_describe_mismatch(frame, self.buffers)}"
            )
        if len(indices) % _CHUNK_FRAMES == 0:
            _flush_all(self.buffers, indices, self.label, self.trial)

    def _first_frame(self, frame: etree._Element) -> None:
        """Open a buffer per wanted channel of the first normal frame, keyed by full tag."""
        assert self.header is not None
        buffers = self.buffers
        self.expected_children = _open_buffers(
            frame, self.header, self.channels, self.segments, buffers, self.available
        )
        appends: dict[object, Callable[[str | None], None]] = {}
        for child in frame:
            if isinstance(child.tag, str):
                buffer = buffers.get(_local(child.tag))
                if buffer is not None:
                    appends[child.tag] = buffer.texts.append
        self.appends = appends
        if self.channels is not None:
            # Let lxml skip the other channels in C: no proxies, no text copies.
            self.wanted_tags = tuple(f"{{*}}{name}" for name in buffers)


def _read(
    handle: IO[bytes],
    *,
    label: str,
    trial: str | None,
    channels: frozenset[str] | None,
    segments: frozenset[str] | None,
    contacts_required: bool,
    allow_truncated: bool,
    read_tail: Callable[[], bytes] | None,
    anchors: bool = True,
) -> MvnxRecording:
    state = _Collector(label, trial, channels, segments, anchors)
    root, error = _parse(handle, state, label=label, trial=trial)
    warnings: list[str] = []
    truncated = False
    indices = state.indices
    if error is not None:
        truncated = _judge_error(
            error, state, warnings, label=label, trial=trial, allow_truncated=allow_truncated,
            read_tail=read_tail,
        )  # fmt: skip
    header = state.header
    if header is None:
        root_name = _local(root.tag) if root is not None else None
        if root_name is not None and root_name != "mvnx":
            raise MvnxError(
                f"not an MVNX file (root element <{root_name}>)", path=label, trial=trial
            )
        raise MvnxError("no frames in the file", path=label, trial=trial)
    if not indices:
        raise MvnxError(
            f"no normal frames (only calibration frames: {', '.join(state.calibration) or 'none'})",
            path=label,
            trial=trial,
        )
    _flush_all(state.buffers, indices, label, trial)
    return _assemble(
        header,
        label=label,
        trial=trial,
        buffers=state.buffers,
        available=state.available,
        indices=indices,
        ms_texts=state.ms_texts,
        time_texts=state.time_texts,
        tc_texts=state.tc_texts,
        calibration=state.calibration,
        warnings=warnings,
        truncated=truncated,
        contacts_required=contacts_required,
        segments=segments,
    )


def _parse(
    handle: IO[bytes], state: _Collector, *, label: str, trial: str | None
) -> tuple[etree._Element | None, etree.XMLSyntaxError | None]:
    """Stream the file into `state`: the root (when the XML closed) and the error it ended on.

    Raises:
        MvnxError: the file cannot be read.
    """
    # Blank text between elements is dropped by libxml2 itself (no text nodes to build).
    parser = etree.XMLPullParser(
        events=("end",), tag=("{*}frame", "{*}frames"), huge_tree=True, remove_blank_text=True
    )
    error: etree.XMLSyntaxError | None = None
    root: etree._Element | None = None
    try:
        while True:
            chunk = handle.read(_READ_BYTES)
            if not chunk:
                try:
                    root = parser.close()
                except etree.XMLSyntaxError as exc:
                    # close() auto-closes open elements and reports them: a half-written last
                    # frame would look complete, so its events are dropped. Every complete
                    # element was already reported by feed().
                    error = exc
                else:
                    state.consume(parser.read_events())
                break
            try:
                parser.feed(chunk)
            except etree.XMLSyntaxError as exc:
                error = exc
            # Events parsed before an error are sound; take them before judging the error.
            state.consume(parser.read_events())
            if error is not None:
                break
    except OSError as exc:
        raise MvnxError(f"cannot read: {exc}", path=label, trial=trial) from exc
    return root, error


def _judge_error(
    error: etree.XMLSyntaxError,
    state: _Collector,
    warnings: list[str],
    *,
    label: str,
    trial: str | None,
    allow_truncated: bool,
    read_tail: Callable[[], bytes] | None,
) -> bool:
    """What the XML error the file ended on means; True when it is a kept truncation.

    Raises:
        MvnxError: malformed XML inside a complete file.
        MvnxTruncatedError: a cut file, unless allow_truncated keeps its complete frames.
    """
    indices = state.indices
    if state.frames_closed:
        warnings.append(f"ignored what follows </frames>: {error.msg}")
        return False
    complete = _tail_is_complete(read_tail)
    if complete is None:
        complete = "premature end" not in str(error).lower()
    if complete:
        raise MvnxError(
            f"malformed XML at line {error.lineno}: {error.msg}", path=label, trial=trial
        ) from error
    last = f"index {indices[-1]}" if indices else "none"
    if not allow_truncated or not indices:
        raise MvnxTruncatedError(
            f"truncated (recorder stopped?): file ends inside the frames after "
            f"{len(indices)} complete normal frames, last complete frame {last}"
            + ("; allow_truncated=True keeps them" if indices else ""),
            path=label,
            trial=trial,
        ) from error
    warnings.append(
        f"truncated file: kept {len(indices)} complete frames (last index {indices[-1]})"
    )
    return True


def _open_buffers(
    frame: etree._Element,
    header: _Header,
    channels: frozenset[str] | None,
    segments: frozenset[str] | None,
    buffers: dict[str, _ChannelBuffer],
    available: list[str],
) -> int:
    """Create a buffer per wanted channel of the first normal frame; return how many."""
    for child in frame:
        if not isinstance(child.tag, str):
            continue
        name = _local(child.tag)
        if name in available:
            continue
        available.append(name)
        if channels is None or name in channels:
            width = len((child.text or "").split())
            columns: tuple[int, ...] | None = None
            n_segments = len(header.segments)
            if (
                segments is not None
                and name in SEGMENT_CHANNELS
                and n_segments
                and width % n_segments == 0
            ):
                per = width // n_segments
                columns = tuple(
                    position * per + j
                    for position, segment in enumerate(header.segments)
                    if segment in segments
                    for j in range(per)
                )
            buffers[name] = _ChannelBuffer(name, width, columns)
    return len(buffers)


def _describe_mismatch(frame: etree._Element, buffers: Mapping[str, _ChannelBuffer]) -> str:
    names = [_local(child.tag) for child in frame if isinstance(child.tag, str)]
    missing = [name for name in buffers if name not in names]
    doubled = sorted({name for name in names if name in buffers and names.count(name) > 1})
    parts = []
    if missing:
        parts.append(f"channel(s) {', '.join(missing)} missing")
    if doubled:
        parts.append(f"channel(s) {', '.join(doubled)} repeated")
    return "; ".join(parts) + " (the first normal frame has them once)"


def _flush_all(
    buffers: Mapping[str, _ChannelBuffer], indices: list[int], label: str, trial: str | None
) -> None:
    for buffer in buffers.values():
        try:
            buffer.flush()
        except _BadChannelTextError as bad:
            raise MvnxError(
                f"frame index {indices[bad.row]}: channel {buffer.name} has {bad.reason}",
                path=label,
                trial=trial,
            ) from None


def _anchor(texts: list[str | None]) -> NDArray[np.int64] | None:
    # a missing (None) or blank text fails the conversion: no anchor
    try:
        values = np.array(texts, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if not np.all(np.isfinite(values)) or not np.any(values):
        return None  # all zero: an export that writes ms="0" everywhere carries no anchor
    return values.astype(np.int64)


def _assemble(
    header: _Header,
    *,
    label: str,
    trial: str | None,
    buffers: Mapping[str, _ChannelBuffer],
    available: list[str],
    indices: list[int],
    ms_texts: list[str | None],
    time_texts: list[str | None],
    tc_texts: list[str | None],
    calibration: list[str],
    warnings: list[str],
    truncated: bool,
    contacts_required: bool,
    segments: frozenset[str] | None,
) -> MvnxRecording:
    kept = (
        header.segments
        if segments is None
        else tuple(segment for segment in header.segments if segment in segments)
    )
    index = np.asarray(indices, dtype=np.int64)
    steps = np.diff(index)
    if steps.size and np.any(steps <= 0):
        bad = int(np.argmax(steps <= 0))
        raise MvnxError(
            f"frame index goes from {index[bad]} to {index[bad + 1]} (not increasing)",
            path=label,
            trial=trial,
        )
    missing = int(np.sum(steps - 1)) if steps.size else 0
    if missing:
        warnings.append(f"{missing} frame index(es) missing between normal frames")
    data = {name: buffer.result() for name, buffer in buffers.items()}
    for name in data:
        if name in SEGMENT_CHANNELS and (
            not header.segments or buffers[name].width % len(header.segments) != 0
        ):
            raise MvnxError(
                f"channel {name} has {buffers[name].width} values per frame, not a multiple of "
                f"the {len(header.segments)} segments",
                path=label,
                trial=trial,
            )
    contact_states, contact_labels, contact_unknown = _contacts(
        header, data, available, label, trial, warnings
    )
    if contact_states is None and contacts_required:
        raise ContactsMissingError(_why_no_contacts(header, available), path=label, trial=trial)
    tc = tuple(text or "" for text in tc_texts)
    return MvnxRecording(
        source=label,
        version=header.version,
        mvn_version=header.mvn_version,
        configuration=header.configuration,
        frame_rate=header.frame_rate,
        segments=kept,
        available_segments=header.segments,
        sensors=header.sensors,
        joints=header.joints,
        index=index,
        time_s=(index - index[0]).astype(np.float64) / header.frame_rate,
        channels=tuple(data),
        available_channels=tuple(available),
        contact_states=contact_states,
        contact_labels=contact_labels,
        calibration=tuple(calibration),
        ms=_anchor(ms_texts),
        time_ms=_anchor(time_texts),
        tc=tc if any(tc) else None,
        rec_date=header.rec_date,
        rec_date_ms=header.rec_date_ms,
        segment_points=header.segment_points,
        truncated=truncated,
        warnings=tuple(warnings),
        _data=data,
        trial=trial,
        contact_unknown=contact_unknown,
    )


def _why_no_contacts(header: _Header, available: list[str]) -> str:
    if header.configuration == "UpperBody":
        return (
            "foot contacts required but absent: the UpperBody configuration tracks no feet "
            "(its footContacts are a constant 1 1 1 1)"
        )
    if CONTACTS_CHANNEL in available:
        return "foot contacts required but absent: the footContacts channel could not be mapped"
    if header.contact_definition is not None:
        return (
            "foot contacts required but absent: footContactDefinition is declared but no frame "
            "carries a footContacts channel"
        )
    version = f"MVNX {header.version} " if header.version else ""
    return (
        f"foot contacts required but absent: this {version}export has no footContacts channel "
        "(MVNX 3 exports carry none; in MVN, enable foot contacts when exporting MVNX 4)"
    )


def _contacts(
    header: _Header,
    data: Mapping[str, NDArray[np.float64]],
    available: list[str],
    label: str,
    trial: str | None,
    warnings: list[str],
) -> tuple[NDArray[np.bool_] | None, tuple[str, ...] | None, NDArray[np.bool_] | None]:
    """The contact states, the definition, and where a value was not a number (or None)."""
    raw = data.get(CONTACTS_CHANNEL)
    if raw is None:
        if header.contact_definition is not None:
            warnings.append("footContactDefinition declared but no footContacts channel")
        return None, header.contact_definition, None
    if header.configuration == "UpperBody":
        warnings.append("UpperBody configuration: footContacts ignored (no feet are tracked)")
        return None, header.contact_definition, None
    definition = header.contact_definition
    if definition is None:
        if raw.shape[1] != len(MVNX_CONTACT_NAMES):
            raise MvnxError(
                f"footContacts has {raw.shape[1]} values per frame and no footContactDefinition "
                "says what they are",
                path=label,
                trial=trial,
            )
        warnings.append(
            "no footContactDefinition: assumed the standard order " + ", ".join(MVNX_CONTACT_NAMES)
        )
        definition = MVNX_CONTACT_NAMES
    if raw.shape[1] != len(definition):
        raise MvnxError(
            f"footContacts has {raw.shape[1]} values per frame but footContactDefinition "
            f"declares {len(definition)}",
            path=label,
            trial=trial,
        )
    lacking = [name for name in MVNX_CONTACT_NAMES if name not in definition]
    if lacking:
        raise MvnxError(
            f"footContactDefinition lacks {', '.join(lacking)} (declares {', '.join(definition)})",
            path=label,
            trial=trial,
        )
    columns = [definition.index(name) for name in MVNX_CONTACT_NAMES]
    states = np.column_stack([raw[:, j] > 0.5 for j in columns])
    # `nan > 0.5` is False: a contact that is not a number would read as "no contact".
    unknown = np.column_stack([~np.isfinite(raw[:, j]) for j in columns])
    return states & ~unknown, definition, unknown if unknown.any() else None
