"""The gait camera's video and depth frames of a WALKit export: exact timestamps (text files and
file names), the AVI header's frame count, and the decoding of `avi:`/`png:` references.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Final

import numpy as np

from walkit_data.contracts import NS_PER_S
from walkit_data.lab_text import TextFormat, decode, number_tokens
from walkit_data.sync.errors import ExportError
from walkit_data.sync.folder_export.storage import _split_location, _Storage

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    "DepthStream",
    "ExportVideo",
    "avi_frame_count",
    "parse_stamp_text",
    "read_export_frames",
    "read_stamp_file",
]


_NS_THRESHOLD: Final = Decimal(10) ** 14
_AVI_HEADER_BYTES: Final = 1 << 16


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
